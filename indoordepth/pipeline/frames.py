"""From raw NYU frames to network-size arrays: undistort, crop, resize; depth to the RGB camera.

RGB chain (paper §IV-B; docs/shards.md, "Camera constants", steps 1–3): undistort with K unchanged
→ crop 16 px per side (640×480 → 608×448) → area-resize to 320×256. Depth chain: raw disparity →
metres → forward projection of the (distorted) depth image into the *undistorted* RGB camera →
same crop → nearest resize. All constants come from `indoordepth.camera`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from indoordepth.camera import (
    CROP,
    DEPTH_DIST,
    DEPTH_K,
    DEPTH_TO_RGB_ROTATION,
    DEPTH_TO_RGB_TRANSLATION,
    RAW_HEIGHT,
    RAW_WIDTH,
    RGB_DIST,
    RGB_K,
    TRAIN_HEIGHT,
    TRAIN_WIDTH,
    raw_depth_to_metres,
    undistorted_rays,
)

RAW_SIZE = (RAW_WIDTH, RAW_HEIGHT)  # (W, H), OpenCV order
TRAIN_SIZE = (TRAIN_WIDTH, TRAIN_HEIGHT)


def _check_image(img: np.ndarray, shape: tuple[int, ...], what: str) -> None:
    if img.shape != shape or img.dtype != np.uint8:
        raise ValueError(f"{what} must be {shape} uint8, got {img.shape} {img.dtype}")


class RgbUndistorter:
    """Undistort raw 640×480 RGB with the toolbox RGB calibration, keeping K (no new camera matrix).

    The remap tables are built once; each call is one `cv2.remap` (bilinear), equivalent to
    `cv2.undistort(img, RGB_K, RGB_DIST)`. Pixels with no source are black (a 5–7 px border that
    `crop` removes).
    """

    def __init__(self) -> None:
        self._map1, self._map2 = cv2.initUndistortRectifyMap(RGB_K, RGB_DIST, None, RGB_K, RAW_SIZE, cv2.CV_16SC2)

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        """(480, 640, 3) uint8 raw RGB → (480, 640, 3) uint8 undistorted RGB."""
        _check_image(rgb, (RAW_HEIGHT, RAW_WIDTH, 3), "raw RGB")
        return cv2.remap(
            rgb,
            self._map1,
            self._map2,
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )


def crop(img: np.ndarray, c: int = CROP) -> np.ndarray:
    """Remove `c` px from every side of (H, W, ...) `img` (640×480 → 608×448); returns a view."""
    if c < 0 or 2 * c >= img.shape[0] or 2 * c >= img.shape[1]:
        raise ValueError(f"cannot crop {c} px per side from an image of shape {img.shape}")
    return img[c : img.shape[0] - c, c : img.shape[1] - c]


def resize_rgb(img: np.ndarray, size: tuple[int, int] = TRAIN_SIZE) -> np.ndarray:
    """Area (antialiased) resize of an image to `size` = (W, H)."""
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)


def resize_nearest(img: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize to `size` = (W, H), for depth and label maps (no value mixing).

    Uses INTER_NEAREST_EXACT: each output pixel takes the source pixel under its centre, the
    same pixel-centre mapping as INTER_AREA, so maps stay registered with the resized RGB
    (plain INTER_NEAREST samples at the top-left corner, shifting them by up to half a pixel).
    """
    return cv2.resize(img, size, interpolation=cv2.INTER_NEAREST_EXACT)


def to_gray(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB → (H, W) uint8 luma (cv2.COLOR_RGB2GRAY)."""
    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)


@dataclass
class PreparedRgb:
    """One RGB frame after undistortion and cropping, at crop and at network resolution."""

    crop: np.ndarray  # (448, 608, 3) uint8, undistorted and cropped
    small: np.ndarray  # (256, 320, 3) uint8, `crop` area-resized


def prepare_rgb(raw_rgb: np.ndarray, undistorter: RgbUndistorter) -> PreparedRgb:
    """Raw (480, 640, 3) uint8 RGB → undistort → crop 16 px → area-resize to 320×256."""
    cropped = np.ascontiguousarray(crop(undistorter(raw_rgb)))
    return PreparedRgb(crop=cropped, small=resize_rgb(cropped))


class DepthToRgbProjector:
    """Forward-project a depth-camera depth map (metres) into the undistorted RGB camera.

    Per depth pixel (u, v) the undistorted normalised ray is precomputed (cv2.undistortPoints with
    the depth calibration), so each call is: X_d = z·ray, X_rgb = Q·X_d − t, pinhole projection
    with RGB_K (no distortion: our RGB is undistorted with K kept), rounding to the nearest pixel,
    and a z-buffer (nearest depth wins). RGB pixels that no point lands on are 0.

    Extrinsics: `camera.DEPTH_TO_RGB_ROTATION`/`TRANSLATION`, the proper rigid form (Q, −t) of
    the toolbox's (R, t) with det R = −1 (see indoordepth.camera).
    """

    def __init__(self) -> None:
        normalised = undistorted_rays(DEPTH_K, DEPTH_DIST)
        rays = np.concatenate([normalised, np.ones((normalised.shape[0], 1))], axis=1)
        rotation = DEPTH_TO_RGB_ROTATION
        # Homogeneous RGB pixel of depth pixel i at depth z: z·(K Q ray_i) − K t, so per call only
        # three multiply-adds per point remain. float32 is ample: < 1e-4 px of rounding error.
        k_rays = rays @ (RGB_K @ rotation).T  # (N, 3)
        self._ku = np.ascontiguousarray(k_rays[:, 0], dtype=np.float32)
        self._kv = np.ascontiguousarray(k_rays[:, 1], dtype=np.float32)
        self._kz = np.ascontiguousarray(k_rays[:, 2], dtype=np.float32)
        self._kt = (-RGB_K @ DEPTH_TO_RGB_TRANSLATION).astype(np.float32)

    def __call__(self, depth_m: np.ndarray) -> np.ndarray:
        """(480, 640) float metres in the depth camera (0 = none) → (480, 640) float32 metres.

        The output is Z in the undistorted RGB camera, 0 where no point lands; it is not
        re-clipped to 10 m (Z changes by < 1 % in the transform).
        """
        if depth_m.shape != (RAW_HEIGHT, RAW_WIDTH):
            raise ValueError(f"depth must be {(RAW_HEIGHT, RAW_WIDTH)}, got {depth_m.shape}")
        z = depth_m.reshape(-1).astype(np.float32, copy=False)
        valid = np.flatnonzero(z > 0)
        z = z[valid]
        z_rgb = z * self._kz[valid] - self._kt[2]
        inv_z = 1.0 / z_rgb
        # Round half up to the nearest pixel (MATLAB `round` for positive coordinates).
        col = np.floor((z * self._ku[valid] - self._kt[0]) * inv_z + 0.5).astype(np.int64)
        row = np.floor((z * self._kv[valid] - self._kt[1]) * inv_z + 0.5).astype(np.int64)
        inside = (z_rgb > 0) & (col >= 0) & (col < RAW_WIDTH) & (row >= 0) & (row < RAW_HEIGHT)
        out = np.full(RAW_HEIGHT * RAW_WIDTH, np.inf, dtype=np.float32)
        # z-buffer: where several points land on one pixel the nearest wins.
        np.minimum.at(out, row[inside] * RAW_WIDTH + col[inside], z_rgb[inside])
        out[np.isinf(out)] = 0.0
        return out.reshape(RAW_HEIGHT, RAW_WIDTH)


def prepare_depth(raw_depth_uint16: np.ndarray, projector: DepthToRgbProjector) -> np.ndarray:
    """Raw (480, 640) uint16 disparity → metres → RGB camera → crop 16 px → nearest 320×256.

    Returns (256, 320) float32 metres, 0 = no depth.
    """
    projected = projector(raw_depth_to_metres(raw_depth_uint16))
    return resize_nearest(np.ascontiguousarray(crop(projected)), TRAIN_SIZE)
