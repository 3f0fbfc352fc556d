"""Training augmentation: colour jitter of the network inputs and horizontal flip (the authors'; docs/model.md).

Colour jitter follows torchvision's `ColorJitter` on float images in [0, 1]: brightness
(scale), contrast (blend with the mean of the grayscale image), saturation (blend with the
grayscale image), hue (shift of H in HSV), each result clamped to [0, 1], grayscale =
0.2989 R + 0.587 G + 0.114 B. torchvision applies the four in a random order (`randperm(4)`
in `ColorJitter.forward`; the authors' torchvision 0.6 `get_params` shuffled them too), so the
order is part of the draw. One draw serves all frames of a sample; each frame's contrast blends
with its own mean, as when the same transform is applied to each frame.

Flip convention. Pixel centres are at integer coordinates, u = 0 … W − 1 (as in
`model/geometry.py` and the authors' intrinsics). Flipping the array maps column u to W − 1 − u,
and mirrors the scene, X → −X. A point projecting to u = fx·X/Z + cx then projects to
fx·(−X/Z) + cx′, which is W − 1 − u exactly iff cx′ = W − 1 − cx ("pixel", the default). The
authors flip the width-normalised cx to 1 − cx/W, i.e. cx′ = W − cx (`camera.flip_intrinsics`,
"authors"): one pixel off the array flip, kept as an option to reproduce their code. Line
endpoints follow the array: x → W − 1 − x.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from indoordepth.camera import FLIP_CONVENTIONS, flip_intrinsics
from indoordepth.pipeline.shards import ShardSample

JITTER_OPERATIONS = ("brightness", "contrast", "saturation", "hue")
# ITU-R 601 luma, as torchvision's rgb_to_grayscale.
GRAY_WEIGHTS = np.array([0.2989, 0.587, 0.114], dtype=np.float32)


def _check_range(name: str, bounds: tuple[float, float], neutral: float) -> None:
    low, high = bounds
    if not low <= neutral <= high:
        raise ValueError(f"{name} range must contain {neutral}, got {bounds}")


@dataclass(frozen=True)
class AugmentConfig:
    """Probabilities and ranges of the augmentation (paper values). Factors are drawn uniformly."""

    jitter_p: float = 0.5
    brightness: tuple[float, float] = (0.8, 1.2)
    contrast: tuple[float, float] = (0.8, 1.2)
    saturation: tuple[float, float] = (0.8, 1.2)
    hue: tuple[float, float] = (-0.1, 0.1)  # fraction of the hue circle
    flip_p: float = 0.5
    flip_cx: str = "pixel"  # one of camera.FLIP_CONVENTIONS

    def __post_init__(self) -> None:
        for name in ("jitter_p", "flip_p"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("brightness", "contrast", "saturation"):
            _check_range(name, getattr(self, name), 1.0)
            if getattr(self, name)[0] < 0:
                raise ValueError(f"{name} factors must be >= 0, got {getattr(self, name)}")
        _check_range("hue", self.hue, 0.0)
        if not (-0.5 <= self.hue[0] and self.hue[1] <= 0.5):
            raise ValueError(f"hue shifts must lie in [-0.5, 0.5], got {self.hue}")
        if self.flip_cx not in FLIP_CONVENTIONS:
            raise ValueError(f"flip_cx must be one of {FLIP_CONVENTIONS}, got {self.flip_cx!r}")


@dataclass(frozen=True)
class ColorJitterParams:
    """One colour-jitter draw: factors (1 = identity), hue shift (0 = identity), and the order."""

    brightness: float = 1.0
    contrast: float = 1.0
    saturation: float = 1.0
    hue: float = 0.0
    order: tuple[str, ...] = JITTER_OPERATIONS

    def __post_init__(self) -> None:
        if sorted(self.order) != sorted(JITTER_OPERATIONS):
            raise ValueError(f"order must be a permutation of {JITTER_OPERATIONS}, got {self.order}")

    @classmethod
    def draw(cls, rng: np.random.Generator, config: AugmentConfig) -> ColorJitterParams:
        """Uniform factors in the configured ranges and a uniformly random order."""
        return cls(
            brightness=float(rng.uniform(*config.brightness)),
            contrast=float(rng.uniform(*config.contrast)),
            saturation=float(rng.uniform(*config.saturation)),
            hue=float(rng.uniform(*config.hue)),
            order=tuple(JITTER_OPERATIONS[i] for i in rng.permutation(len(JITTER_OPERATIONS))),
        )


def grayscale(frames: np.ndarray) -> np.ndarray:
    """Luma (..., H, W) of RGB images (..., H, W, 3)."""
    return frames @ GRAY_WEIGHTS


def _blend(image: np.ndarray, other: np.ndarray | None, factor: float) -> None:
    """In place: image ← clamp(factor·image + (1 − factor)·other, 0, 1) (torchvision's `_blend`).

    other: broadcastable to image, or None for black.
    """
    image *= np.float32(factor)
    if other is not None:
        image += np.float32(1.0 - factor) * other
    np.clip(image, 0.0, 1.0, out=image)


def _shift_hue(frames: np.ndarray, shift: float) -> np.ndarray:
    """Frames (N, H, W, 3) float32 with the hue rotated by `shift` turns (|shift| ≤ 0.5)."""
    n, h, w, _ = frames.shape
    # cv2's float HSV: H in degrees [0, 360), S and V in [0, 1]; a per-pixel map, so the frames
    # can be stacked into one image.
    hsv = cv2.cvtColor(np.ascontiguousarray(frames.reshape(n * h, w, 3)), cv2.COLOR_RGB2HSV)
    hue: np.ndarray = hsv[..., 0].copy()  # contiguous: masked arithmetic on the strided channel is slow
    hue += np.float32(360.0 * shift)
    # |shift| ≤ 0.5 turn: one wrap at either end brings H back into [0, 360).
    np.subtract(hue, np.float32(360.0), out=hue, where=hue >= 360.0)
    np.add(hue, np.float32(360.0), out=hue, where=hue < 0.0)
    hsv[..., 0] = hue
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB).reshape(n, h, w, 3)


def jitter(frames: np.ndarray, params: ColorJitterParams) -> np.ndarray:
    """Apply one colour-jitter draw to every frame: (N, H, W, 3) float32 in [0, 1] → the same shape.

    The input is not modified.
    """
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.float32:
        raise ValueError(f"frames must be (N, H, W, 3) float32, got {frames.dtype} {frames.shape}")
    out = frames.copy()
    for operation in params.order:
        if operation == "hue":
            if params.hue != 0.0:
                out = _shift_hue(out, params.hue)
            continue
        factor = getattr(params, operation)
        if factor == 1.0:
            continue
        if operation == "brightness":
            other = None
        elif operation == "contrast":
            other = grayscale(out).mean(axis=(1, 2), dtype=np.float64).astype(np.float32)[:, None, None, None]
        else:  # saturation
            other = grayscale(out)[..., None]
        _blend(out, other, factor)
    return out


def flip_lines(lines: np.ndarray, width: int) -> np.ndarray:
    """Segments (L, 4) (x1, y1, x2, y2) of the flipped W-wide image: x → W − 1 − x."""
    flipped = np.array(lines, copy=True)
    flipped[:, 0::2] = (width - 1) - flipped[:, 0::2]
    return flipped


def hflip_sample(sample: ShardSample, convention: str = "pixel") -> ShardSample:
    """The sample mirrored left–right: the three frames, plane labels, lines, K and depth.

    The images are mirrored views of the sample's arrays (no copy; every consumer copies them anyway).
    """
    width = sample.planes.shape[1]

    def mirror(image: np.ndarray) -> np.ndarray:
        return image[:, ::-1]

    return replace(
        sample,
        target=mirror(sample.target),
        source_before=mirror(sample.source_before),
        source_after=mirror(sample.source_after),
        planes=mirror(sample.planes),
        lines=flip_lines(sample.lines, width),
        K=flip_intrinsics(sample.K, width, convention),
        depth=None if sample.depth is None else mirror(sample.depth),
    )


@dataclass(frozen=True)
class Augmentation:
    """The augmentation of one sample: whether it is flipped, and its jitter (None = not jittered)."""

    flip: bool = False
    jitter: ColorJitterParams | None = None

    @classmethod
    def draw(cls, rng: np.random.Generator, config: AugmentConfig) -> Augmentation:
        """Flip with p = config.flip_p, then jitter with p = config.jitter_p (in this draw order)."""
        flip = bool(rng.random() < config.flip_p)
        jittered = bool(rng.random() < config.jitter_p)
        return cls(flip=flip, jitter=ColorJitterParams.draw(rng, config) if jittered else None)
