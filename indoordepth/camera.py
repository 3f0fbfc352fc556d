"""The NYU Depth V2 Kinect camera: calibration constants, crop and resize, intrinsics at each size.

Single source of truth for every intrinsic, crop and size used by the pipeline, training and
evaluation. Constants are the toolbox's `camera_params.m` (docs/shards.md, "Camera constants").
"""

from __future__ import annotations

import cv2
import numpy as np

RAW_WIDTH, RAW_HEIGHT = 640, 480
CROP = 16  # pixels removed from every side after undistortion: 640×480 → 608×448
CROP_WIDTH, CROP_HEIGHT = RAW_WIDTH - 2 * CROP, RAW_HEIGHT - 2 * CROP
TRAIN_WIDTH, TRAIN_HEIGHT = 320, 256  # network resolution (aspect ratio not preserved)

# RGB camera (toolbox camera_params.m).
RGB_FX = 5.1885790117450188e02
RGB_FY = 5.1946961112127485e02
RGB_CX = 3.2558244941119034e02
RGB_CY = 2.5373616633400465e02
# OpenCV order (k1, k2, p1, p2, k3).
RGB_DIST = np.array(
    [
        2.0796615318809061e-01,
        -5.8613825163911781e-01,
        7.2231363135888329e-04,
        1.0479627195765181e-03,
        4.9856986684705107e-01,
    ]
)

# Depth (IR) camera.
DEPTH_FX = 5.8262448167737955e02
DEPTH_FY = 5.8269103270988637e02
DEPTH_CX = 3.1304475870804731e02
DEPTH_CY = 2.3844389626620386e02
DEPTH_DIST = np.array(
    [
        -9.9897236553084481e-02,
        3.9065324602765344e-01,
        1.9290592870229277e-03,
        -1.9422022475975055e-03,
        -5.1031725053400578e-01,
    ]
)

# Depth → RGB extrinsics. The toolbox stores R0 in MATLAB column order, negated, and uses
# R = inv(R0ᵀ); its translation vector is written [t_x; t_z; t_y] in `R*p + t`.
_R0 = -np.array(
    [
        9.9997798940829263e-01,
        5.0518419386157446e-03,
        4.3011152014118693e-03,
        -5.0359919480810989e-03,
        9.9998051861143999e-01,
        -3.6879781309514218e-03,
        -4.3196624923060242e-03,
        3.6662365748484798e-03,
        9.9998394948385538e-01,
    ]
).reshape(3, 3, order="F")
DEPTH_TO_RGB_R = np.linalg.inv(_R0.T)
_T_X, _T_Z, _T_Y = 2.5031875059141302e-02, -2.9342312935846411e-04, 6.6238747008330102e-04
DEPTH_TO_RGB_T = np.array([_T_X, _T_Z, _T_Y])
# The toolbox's R has determinant −1: it is −Q with Q a proper rotation ≈ I, and R·X + t equals
# −(Q·X − t), which projects to the same pixel. The rigid transform used everywhere here is
# X_rgb = DEPTH_TO_RGB_ROTATION · X_depth + DEPTH_TO_RGB_TRANSLATION = Q·X − t (metres): the RGB
# camera sits 2.5 cm along +x of the depth camera, and depth edges align with RGB edges on the
# real fixture (tests/test_frames.py).
DEPTH_TO_RGB_ROTATION = -DEPTH_TO_RGB_R
DEPTH_TO_RGB_TRANSLATION = -DEPTH_TO_RGB_T

# Raw Kinect disparity → metres: 351.3 / (1092.5 − d); 2047 = no reading.
KINECT_DEPTH_NUM = 351.3
KINECT_DEPTH_DEN = 1092.5
KINECT_INVALID = 2047
# NYUv2's depth range, the one 10 m limit: the pipeline drops farther depth, the protocols' valid
# range and clamp end here, predict writes farther pixels as 0 (invalid) in its PNG, picture and PLY.
MAX_DEPTH_M = 10.0


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """3×3 pinhole matrix, float64."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


RGB_K = intrinsics_matrix(RGB_FX, RGB_FY, RGB_CX, RGB_CY)
DEPTH_K = intrinsics_matrix(DEPTH_FX, DEPTH_FY, DEPTH_CX, DEPTH_CY)


def crop_resize_intrinsics(
    K: np.ndarray,
    crop: int = CROP,
    src_size: tuple[int, int] = (CROP_WIDTH, CROP_HEIGHT),
    dst_size: tuple[int, int] = (TRAIN_WIDTH, TRAIN_HEIGHT),
) -> np.ndarray:
    """Intrinsics after cropping `crop` px per side and resizing src_size (W, H) to dst_size (W, H).

    Uses the authors' convention (no half-pixel shift): fx·W'/W, (cx − crop)·W'/W.
    """
    sx = dst_size[0] / src_size[0]
    sy = dst_size[1] / src_size[1]
    return intrinsics_matrix(K[0, 0] * sx, K[1, 1] * sy, (K[0, 2] - crop) * sx, (K[1, 2] - crop) * sy)


# K of every shard frame: fx 273.083, fy 296.840, cx 162.938, cy 135.849.
TRAIN_K = crop_resize_intrinsics(RGB_K)


FLIP_CONVENTIONS = ("pixel", "authors")


def flip_intrinsics(K: np.ndarray, width: int, convention: str = "pixel") -> np.ndarray:
    """Intrinsics of the horizontally flipped W-wide image.

    "pixel": cx → W − 1 − cx, exact for the array flip with pixel centres at integer columns (the
    convention of the geometry here). "authors": cx → W − cx (their width-normalised 1 − cx/W),
    one pixel off that flip.
    """
    if convention not in FLIP_CONVENTIONS:
        raise ValueError(f"flip convention must be one of {FLIP_CONVENTIONS}, got {convention!r}")
    flipped = np.array(K, dtype=np.float64, copy=True)
    flipped[0, 2] = (width - 1 if convention == "pixel" else width) - K[0, 2]
    return flipped


# The Kinect v1 returns nothing nearer than about 0.5 m; beyond MAX_DEPTH_M the pipeline drops
# readings. Disparity of [0.5, 10] m is 390..1057, decoding back inside [0.5, 10] m.
KINECT_MIN_DEPTH_M = 0.5


def _metres_lut() -> np.ndarray:
    """Raw disparity value (0..65535) → metres, float32; invalid readings → 0."""
    d = np.arange(65536, dtype=np.float64)
    metres = KINECT_DEPTH_NUM / (KINECT_DEPTH_DEN - d)  # never 0/0: d is an integer
    metres[(metres <= 0) | (metres > MAX_DEPTH_M) | (d == KINECT_INVALID)] = 0.0
    return metres.astype(np.float32)


_METRES_LUT = _metres_lut()


def raw_depth_to_metres(raw: np.ndarray) -> np.ndarray:
    """Raw Kinect disparity (uint16, any shape) → float32 metres, 351.3 / (1092.5 − d).

    0 marks no depth: d == 2047 (no reading), d ≥ 1093 (negative) and depths beyond 10 m
    (1058 ≤ d ≤ 1092). The toolbox instead clamps > 10 m to 10; we keep them out of the data.
    """
    if raw.dtype != np.uint16:
        raise ValueError(f"raw depth must be uint16, got {raw.dtype}")
    return _METRES_LUT[raw]


def encode_kinect_disparity(depth_m: np.ndarray) -> np.ndarray:
    """z-depth in metres (any shape) → raw Kinect disparity uint16: round(1092.5 − 351.3 / z), for synthetic frames.

    2047 (no reading) outside [KINECT_MIN_DEPTH_M, MAX_DEPTH_M] or where not finite. Decoding
    (`raw_depth_to_metres`) is within half a disparity step: |351.3/z − 351.3/decoded| ≤ 0.5.
    """
    z = np.asarray(depth_m, dtype=np.float64)
    valid = np.isfinite(z) & (z >= KINECT_MIN_DEPTH_M) & (z <= MAX_DEPTH_M)
    disparity = np.full(z.shape, KINECT_INVALID, dtype=np.uint16)
    disparity[valid] = np.rint(KINECT_DEPTH_DEN - KINECT_DEPTH_NUM / z[valid]).astype(np.uint16)
    return disparity


def pixel_centres(step: int = 1) -> np.ndarray:
    """(H·W / step², 2) float64 (u, v) of the 640×480 pixels, row-major; step > 1: centres of step×step blocks."""
    offset = (step - 1) / 2
    u, v = np.meshgrid(
        np.arange(0, RAW_WIDTH, step, dtype=np.float64) + offset,
        np.arange(0, RAW_HEIGHT, step, dtype=np.float64) + offset,
    )
    return np.stack([u.ravel(), v.ravel()], axis=-1)


def undistorted_rays(K: np.ndarray, dist: np.ndarray, step: int = 1) -> np.ndarray:
    """(N, 2) undistorted normalised coordinates (x/z, y/z) of `pixel_centres(step)` in a camera (K, dist)."""
    return cv2.undistortPoints(pixel_centres(step).reshape(-1, 1, 2), K, dist).reshape(-1, 2)
