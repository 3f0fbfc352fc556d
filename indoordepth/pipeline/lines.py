"""Line segments: LSD on the grayscale 608×448 crop, the longest ones kept as endpoints at 320×256.

The authors use `cv2.createLineSegmentDetector(0)` (no refinement, scale 1) and keep segments
longer than diag/10 = 75.5 px, at most 255 — but sort ascending and so keep the *shortest* 255,
drop near-horizontal lines that fall inside one pixel row, and rasterise the lines into a label
image. We keep the longest, drop nothing else, and store the exact endpoints; training samples
points on the segments (docs/model.md, "Key sets").
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from indoordepth.camera import CROP_HEIGHT, CROP_WIDTH, TRAIN_HEIGHT, TRAIN_WIDTH
from indoordepth.options import non_negative_int, option


@dataclass(frozen=True)
class LineParams:
    """Segment selection: longer than `min_length_fraction` of the crop diagonal, at most `max_lines`."""

    min_length_fraction: float = 0.1
    max_lines: int = option(255, help="keep at most this many segments, longest first", argtype=non_negative_int)

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_length_fraction < 1.0:
            raise ValueError(f"min_length_fraction must be in [0, 1), got {self.min_length_fraction}")
        if self.max_lines < 0:
            raise ValueError(f"max_lines must be >= 0, got {self.max_lines}")

    @property
    def min_length(self) -> float:
        """Threshold in pixels of the 608×448 crop (75.5 px by default)."""
        return self.min_length_fraction * float(np.hypot(CROP_WIDTH, CROP_HEIGHT))


@lru_cache(maxsize=1)
def _detector() -> cv2.LineSegmentDetector:
    # One detector per process; LSD is deterministic, so workers agree.
    return cv2.createLineSegmentDetector(cv2.LSD_REFINE_NONE)


def detect_segments(gray: np.ndarray) -> np.ndarray:
    """All LSD segments of a grayscale image: (L, 4) float32 rows (x1, y1, x2, y2) in its pixels."""
    found = _detector().detect(gray)[0]
    if found is None:
        return np.zeros((0, 4), dtype=np.float32)
    return found.reshape(-1, 4).astype(np.float32)


def clip_segments(segments: np.ndarray, width: int, height: int) -> np.ndarray:
    """Clip (L, 4) segments to the pixel rectangle [0, W−1]×[0, H−1] (Liang–Barsky), keeping direction.

    LSD's sub-pixel endpoints can fall a few pixels outside the image. Segments wholly outside
    come back with zero length.
    """
    p0, d = segments[:, :2].astype(np.float64), (segments[:, 2:] - segments[:, :2]).astype(np.float64)
    lo, hi = np.zeros(len(segments)), np.ones(len(segments))
    for axis, limit in ((0, width - 1), (1, height - 1)):
        for sign, bound in ((-1.0, 0.0), (1.0, float(limit))):
            # Constraint sign·(p0 + t·d) <= sign·bound along this axis.
            q = sign * (bound - p0[:, axis])
            p = sign * d[:, axis]
            with np.errstate(divide="ignore", invalid="ignore"):
                t = q / p
            entering, leaving = p < 0, p > 0
            lo = np.where(entering, np.maximum(lo, t), lo)
            hi = np.where(leaving, np.minimum(hi, t), hi)
            outside = (p == 0) & (q < 0)
            hi = np.where(outside, -1.0, hi)
    hi = np.maximum(hi, lo)  # empty intersection → zero-length segment
    return np.concatenate([p0 + lo[:, None] * d, p0 + hi[:, None] * d], axis=1).astype(np.float32)


def select_segments(segments: np.ndarray, params: LineParams = LineParams()) -> np.ndarray:
    """Segments longer than the threshold, longest first, at most `max_lines`. (L, 4) → (L', 4)."""
    lengths = np.hypot(segments[:, 2] - segments[:, 0], segments[:, 3] - segments[:, 1])
    long_enough = np.flatnonzero(lengths > params.min_length)
    order = long_enough[np.argsort(-lengths[long_enough], kind="stable")]
    return segments[order[: params.max_lines]]


def compute_lines(crop_gray: np.ndarray, params: LineParams = LineParams()) -> np.ndarray:
    """Selected segments of the (448, 608) uint8 crop as (L, 4) float32 endpoints at 320×256."""
    if crop_gray.shape != (CROP_HEIGHT, CROP_WIDTH):
        raise ValueError(f"expected a {CROP_WIDTH}x{CROP_HEIGHT} grayscale crop, got shape {crop_gray.shape}")
    inside = clip_segments(detect_segments(crop_gray), CROP_WIDTH, CROP_HEIGHT)
    selected = select_segments(inside, params)
    scale = np.array([TRAIN_WIDTH / CROP_WIDTH, TRAIN_HEIGHT / CROP_HEIGHT] * 2, dtype=np.float32)
    return (selected * scale).astype(np.float32)
