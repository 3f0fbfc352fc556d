"""Pseudo-planes: Felzenszwalb superpixels of a frame, kept where large enough to be a plane.

The authors run `felzenszwalb(img_as_float(img), scale=100, sigma=0.5, min_size=50)` on the
undistorted 608×448 crop resized to 384×288 and keep segments over 1000 px. We segment at the
network resolution (320×256) by default with the area threshold scaled by the pixel ratio
(1000 · 320·256 / (384·288) ≈ 741 px): on the real NYU fixture frame this keeps 22 segments
covering 59.4 % of the image against 25 covering 59.7 % at 384×288, in 100 ms instead of 152 ms,
and the superpixels dominate the prep time. `resolution="384x288"` reproduces the authors exactly.
Their code also always drops Felzenszwalb's label-0 segment whatever its size; here every segment
over the threshold is kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from skimage.segmentation import felzenszwalb

from indoordepth.camera import TRAIN_HEIGHT, TRAIN_WIDTH
from indoordepth.options import option

AUTHORS_SIZE = (384, 288)  # (W, H) at which the authors segment
AUTHORS_MIN_AREA = 1000  # px at AUTHORS_SIZE
# "160x128": 5× faster than 320×256 on the synthetic demo frames (0.07 s against 0.34 s), for
# networks trained at a quarter of the shards' resolution or less (the demo's 96×64).
RESOLUTIONS = {
    "160x128": (TRAIN_WIDTH // 2, TRAIN_HEIGHT // 2),
    "320x256": (TRAIN_WIDTH, TRAIN_HEIGHT),
    "384x288": AUTHORS_SIZE,
}


@dataclass(frozen=True)
class SuperpixelParams:
    """Felzenszwalb parameters (the authors') and the resolution the segmentation runs at."""

    resolution: str = option(
        "320x256",
        help="resolution of the Felzenszwalb segmentation: 320x256 with the area threshold scaled "
        "(~741 px), the authors' 384x288 with 1000 px, or 160x128 (5× faster, for networks at "
        "160x128 or less)",
        flag="--superpixel-resolution",
        choices=sorted(RESOLUTIONS),
    )
    scale: float = 100.0
    sigma: float = 0.5
    min_size: int = 50

    def __post_init__(self) -> None:
        if self.resolution not in RESOLUTIONS:
            raise ValueError(f"superpixel resolution must be one of {sorted(RESOLUTIONS)}, got {self.resolution!r}")

    @property
    def size(self) -> tuple[int, int]:
        """(W, H) of the segmented image."""
        return RESOLUTIONS[self.resolution]

    @property
    def min_area(self) -> float:
        """Smallest kept segment, in pixels at `size`: the authors' 1000 px scaled by area."""
        w, h = self.size
        return AUTHORS_MIN_AREA * (w * h) / (AUTHORS_SIZE[0] * AUTHORS_SIZE[1])


def relabel_large_segments(labels: np.ndarray, min_area: float) -> np.ndarray:
    """Keep segments with more than `min_area` pixels, numbered 1..n in label order; 0 = no plane.

    labels: (H, W) int, any non-negative segment ids. Returns (H, W) uint16.
    """
    counts = np.bincount(labels.ravel())
    keep = counts > min_area
    if keep.sum() > np.iinfo(np.uint16).max:
        raise ValueError(f"{int(keep.sum())} planes do not fit in uint16 labels")
    lut = np.zeros(counts.size, dtype=np.uint16)
    lut[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.uint16)
    return lut[labels]


def compute_planes(crop_rgb: np.ndarray, params: SuperpixelParams = SuperpixelParams()) -> np.ndarray:
    """Pseudo-plane labels of a frame at 320×256.

    crop_rgb: (448, 608, 3) uint8, the undistorted, cropped frame. Returns (256, 320) uint16,
    0 = no plane, planes numbered 1..n.
    """
    image = cv2.resize(crop_rgb, params.size, interpolation=cv2.INTER_AREA)
    # felzenszwalb(img_as_float(x)) is felzenszwalb(x / 255) for uint8 input.
    segments = felzenszwalb(
        image.astype(np.float64) / 255.0, scale=params.scale, sigma=params.sigma, min_size=params.min_size
    )
    labels = relabel_large_segments(segments, params.min_area)
    if params.size != (TRAIN_WIDTH, TRAIN_HEIGHT):
        labels = cv2.resize(labels, (TRAIN_WIDTH, TRAIN_HEIGHT), interpolation=cv2.INTER_NEAREST)
    return labels
