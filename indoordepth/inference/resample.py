"""torch's `F.interpolate` resizes in numpy, for the torch-free ONNX path of predict.

Both modes are separable: a resize of (…, H, W) maps to (…, H′, W′) is rows @ maps @ colsᵀ with
one (H′, H) and one (W′, W) weight matrix, so the ONNX path resamples exactly as `inference.disparity` does
with torch (the same weights, float32 rounding apart).
"""

from __future__ import annotations

import numpy as np

RESIZE_MODES = ("area", "bilinear")


def area_weights(src: int, dst: int) -> np.ndarray:
    """(dst, src) weights of F.interpolate(mode="area"), i.e. adaptive average pooling: output i averages the
    inputs floor(i·src/dst) … ceil((i+1)·src/dst) − 1."""
    weights = np.zeros((dst, src), dtype=np.float32)
    for i in range(dst):
        start, end = i * src // dst, -(-(i + 1) * src // dst)
        weights[i, start:end] = 1.0 / (end - start)
    return weights


def bilinear_weights(src: int, dst: int) -> np.ndarray:
    """(dst, src) weights of F.interpolate(mode="bilinear", align_corners=False) along one axis: output i samples
    the input at (i + 0.5)·src/dst − 0.5, clamped to [0, src − 1] (the pixel-centre grid of cv2.resize).

    The positions are torch's for float32 maps on the CPU: the scale src/dst in float32, then scale·(i + 0.5) − 0.5
    rounded once to float32 (a fused multiply-add); with them the weights equal torch's.
    """
    scale = np.float64(np.float32(src) / np.float32(dst))
    position = np.maximum(scale * (np.arange(dst) + 0.5) - 0.5, 0.0).astype(np.float32)
    lower = np.minimum(np.floor(position).astype(np.int64), src - 1)
    upper = np.minimum(lower + 1, src - 1)
    fraction = np.clip(position - lower.astype(np.float32), 0.0, 1.0)
    weights = np.zeros((dst, src), dtype=np.float32)
    np.add.at(weights, (np.arange(dst), lower), 1.0 - fraction)
    np.add.at(weights, (np.arange(dst), upper), fraction)
    return weights


def resize(maps: np.ndarray, size: tuple[int, int], mode: str) -> np.ndarray:
    """(…, H, W) float maps → (…, H′, W′) float32 for size = (W′, H′), as F.interpolate(mode) resizes them."""
    if mode not in RESIZE_MODES:
        raise ValueError(f"mode must be one of {RESIZE_MODES}, got {mode!r}")
    weights = area_weights if mode == "area" else bilinear_weights
    height, width = maps.shape[-2:]
    rows, cols = weights(height, size[1]), weights(width, size[0])
    return rows @ np.asarray(maps, dtype=np.float32) @ cols.T
