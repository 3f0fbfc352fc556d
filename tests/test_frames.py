"""Raw frames → network arrays: undistortion, crop, resize, disparity → metres, depth → RGB."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from indoordepth.camera import (
    DEPTH_DIST,
    DEPTH_K,
    DEPTH_TO_RGB_R,
    DEPTH_TO_RGB_T,
    RGB_DIST,
    RGB_K,
    raw_depth_to_metres,
)
from indoordepth.pipeline.frames import (
    DepthToRgbProjector,
    RgbUndistorter,
    crop,
    prepare_depth,
    prepare_rgb,
    resize_nearest,
    resize_rgb,
    to_gray,
)
from indoordepth.pipeline.rawio import read_pgm, read_ppm

DATA = Path(__file__).parent / "data" / "nyu_raw_frame"
# The toolbox / authors' evaluation crop of 640×480 (rows 44:471, cols 40:601, 0-based): the part
# of the RGB image the depth camera sees.
EVAL_ROWS, EVAL_COLS = slice(44, 471), slice(40, 601)


@pytest.fixture(scope="module")
def raw_rgb() -> np.ndarray:
    return read_ppm(DATA / "NYU_color.ppm", expected_size=(640, 480))


@pytest.fixture(scope="module")
def raw_depth() -> np.ndarray:
    return read_pgm(DATA / "NYU_depth.pgm", expected_size=(640, 480))


@pytest.fixture(scope="module")
def undistorter() -> RgbUndistorter:
    return RgbUndistorter()


@pytest.fixture(scope="module")
def projector() -> DepthToRgbProjector:
    return DepthToRgbProjector()


@pytest.fixture(scope="module")
def projected(raw_depth: np.ndarray, projector: DepthToRgbProjector) -> np.ndarray:
    return projector(raw_depth_to_metres(raw_depth))


# --------------------------------------------------------------------------- depth in metres


def test_real_depth_is_1_39_to_6_69_m_with_7_2_percent_invalid(raw_depth: np.ndarray) -> None:
    metres = raw_depth_to_metres(raw_depth)
    assert metres.dtype == np.float32 and metres.shape == (480, 640)
    valid = metres > 0
    assert abs((~valid).mean() - 0.072) < 0.001
    assert round(float(metres[valid].min()), 2) == 1.39
    assert round(float(metres[valid].max()), 2) == 6.69


def test_disparity_formula_and_invalid_readings() -> None:
    raw = np.array([0, 839, 1040, 1057, 1058, 1092, 1093, 2046, 2047, 65535], dtype=np.uint16)
    metres = raw_depth_to_metres(raw)
    expected = 351.3 / (1092.5 - raw[:4].astype(np.float64))
    np.testing.assert_allclose(metres[:4], expected, rtol=1e-6)
    assert metres[3] < 10.0  # 1057 → 9.90 m, the last value inside 10 m
    assert np.all(metres[4:] == 0)  # > 10 m, negative, or 2047 = no reading


def test_raw_depth_must_be_uint16() -> None:
    with pytest.raises(ValueError, match="uint16"):
        raw_depth_to_metres(np.zeros((2, 2), np.int32))


# -------------------------------------------------------------------------------- RGB chain


def test_remap_undistortion_equals_cv2_undistort(raw_rgb: np.ndarray, undistorter: RgbUndistorter) -> None:
    ours = undistorter(raw_rgb).astype(np.int16)
    reference = cv2.undistort(raw_rgb, RGB_K, RGB_DIST).astype(np.int16)
    inner = (slice(16, -16), slice(16, -16))
    assert np.abs(ours[inner] - reference[inner]).mean() < 1.0
    assert np.abs(ours - reference).max() <= 1


def test_undistortion_leaves_a_black_border_that_the_crop_removes(
    raw_rgb: np.ndarray, undistorter: RgbUndistorter
) -> None:
    full = undistorter(raw_rgb)
    black = full.max(axis=2) == 0
    # Uncropped: whole black rows and columns on every side.
    assert black[0].all() and black[-1].all() and black[:, 0].all() and black[:, -1].all()
    cropped = crop(full)
    assert cropped.shape == (448, 608, 3)
    cropped_black = cropped.max(axis=2) == 0
    assert not cropped_black.all(axis=0).any() and not cropped_black.all(axis=1).any()
    ring = [cropped_black[0], cropped_black[-1], cropped_black[:, 0], cropped_black[:, -1]]
    assert sum(int(side.sum()) for side in ring) == 0


def test_every_cropped_pixel_comes_from_inside_the_raw_image(undistorter: RgbUndistorter) -> None:
    # Content-independent: undistort a white frame; any pixel that samples outside the raw image
    # is blended with the black fill and drops below 255.
    full = undistorter(np.full((480, 640, 3), 255, np.uint8))[..., 0]
    invalid = full < 255
    assert (crop(full) == 255).all()
    rows, cols = np.nonzero(~invalid)
    # The invalid border is 5–10 px wide (widest at the right corners), well inside the 16-px crop.
    margins = (rows.min(), 479 - rows.max(), cols.min(), 639 - cols.max())
    assert all(4 <= m <= 12 for m in margins), margins


def test_prepare_rgb_undistorts_crops_and_area_resizes(raw_rgb: np.ndarray, undistorter: RgbUndistorter) -> None:
    prepared = prepare_rgb(raw_rgb, undistorter)
    assert prepared.crop.shape == (448, 608, 3) and prepared.crop.dtype == np.uint8
    assert prepared.small.shape == (256, 320, 3) and prepared.small.dtype == np.uint8
    assert prepared.crop.flags.c_contiguous
    np.testing.assert_array_equal(prepared.crop, crop(undistorter(raw_rgb)))
    np.testing.assert_array_equal(prepared.small, resize_rgb(prepared.crop))
    # Area resize preserves the mean brightness.
    assert abs(float(prepared.small.mean()) - float(prepared.crop.mean())) < 0.5


def test_undistorter_refuses_other_sizes(undistorter: RgbUndistorter) -> None:
    with pytest.raises(ValueError, match="raw RGB"):
        undistorter(np.zeros((448, 608, 3), np.uint8))


def test_crop_refuses_a_crop_larger_than_the_image() -> None:
    with pytest.raises(ValueError):
        crop(np.zeros((20, 20)), 10)


def test_nearest_resize_takes_the_source_pixel_under_each_output_centre() -> None:
    columns = np.tile(np.arange(608, dtype=np.int32), (448, 1))
    rows = np.tile(np.arange(448, dtype=np.int32)[:, None], (1, 608))
    out_cols = resize_nearest(columns, (320, 256))
    out_rows = resize_nearest(rows, (320, 256))
    np.testing.assert_array_equal(out_cols[0], np.floor((np.arange(320) + 0.5) * 608 / 320))
    np.testing.assert_array_equal(out_rows[:, 0], np.floor((np.arange(256) + 0.5) * 448 / 256))


def test_to_gray_gives_luma(raw_rgb: np.ndarray) -> None:
    gray = to_gray(raw_rgb)
    assert gray.shape == (480, 640) and gray.dtype == np.uint8
    expected = raw_rgb @ np.array([0.299, 0.587, 0.114])
    assert np.abs(gray - expected).max() <= 1.0


# ------------------------------------------------------------------------ depth projection


def _reference_projection(u: float, v: float, z: float) -> tuple[np.ndarray, float]:
    """Independent path: depth pixel (u, v) at z metres → RGB pixel (x, y) and Z via
    cv2.projectPoints; the extrinsics are Q = −R_toolbox (det +1) and translation −t."""
    ray = cv2.undistortPoints(np.array([[[u, v]]], np.float64), DEPTH_K, DEPTH_DIST).reshape(2)
    point = np.array([ray[0] * z, ray[1] * z, z])
    rotation = -DEPTH_TO_RGB_R
    rvec, _ = cv2.Rodrigues(rotation)
    pixel, _ = cv2.projectPoints(point[None], rvec, -DEPTH_TO_RGB_T, RGB_K, None)
    return pixel.reshape(2), float((rotation @ point - DEPTH_TO_RGB_T)[2])


def test_toolbox_rotation_is_a_reflection_of_a_near_identity_rotation() -> None:
    assert np.linalg.det(DEPTH_TO_RGB_R) == pytest.approx(-1.0)
    np.testing.assert_allclose(-DEPTH_TO_RGB_R, np.eye(3), atol=0.01)


@pytest.mark.parametrize(("u", "v", "z"), [(100, 50, 2.0), (320, 240, 0.8), (600, 450, 5.0)])
def test_a_single_depth_point_lands_where_cv2_projects_it(
    projector: DepthToRgbProjector, u: int, v: int, z: float
) -> None:
    depth = np.zeros((480, 640), np.float32)
    depth[v, u] = z
    out = projector(depth)
    (x, y), z_rgb = _reference_projection(u, v, z)
    rows, cols = np.nonzero(out)
    assert (rows.tolist(), cols.tolist()) == ([round(y)], [round(x)])
    assert out[rows[0], cols[0]] == pytest.approx(z_rgb, rel=1e-5)


def test_near_surfaces_win_the_z_buffer_and_leave_a_disocclusion_hole(
    projector: DepthToRgbProjector,
) -> None:
    depth = np.full((480, 640), 4.0, np.float32)
    depth[200:281, 280:361] = 1.0  # a near square in front of a far wall
    out = projector(depth)
    (left, top), _ = _reference_projection(280, 200, 1.0)
    (right, bottom), _ = _reference_projection(360, 280, 1.0)
    rows = slice(round(top) + 2, round(bottom) - 1)
    # The near square moves ~13 px left (the RGB camera sits 2.5 cm to +x), over wall points
    # that land on the same pixels: the z-buffer must keep the square.
    assert np.all(np.abs(out[rows, round(left) + 2 : round(right) - 1] - 1.0) < 0.01)
    # The wall moves only ~3 px, so right of the square ~10 px of wall are hidden from the
    # depth camera: nothing lands there.
    hole = out[rows, round(right) + 2 : round(right) + 8]
    assert np.all(hole == 0)
    # Elsewhere the wall is covered without gaps (the depth grid is denser than the RGB grid).
    wall = out[EVAL_ROWS, EVAL_COLS][:100]
    assert np.all(np.abs(wall - 4.0) < 0.05)


def test_real_projection_covers_the_depth_field_of_view(projected: np.ndarray) -> None:
    # 92.8 % of the raw depth is valid. In the evaluation crop (inside the depth camera's view)
    # 94.2 % of RGB pixels get depth; over the whole 608×448 crop 82.9 %, because the RGB
    # camera sees ~17 px further left and ~13 px further right than the depth camera.
    assert (projected[EVAL_ROWS, EVAL_COLS] > 0).mean() > 0.92
    assert (crop(projected) > 0).mean() > 0.80
    assert not (projected[:, :32] > 0).any()  # left of the depth camera's view


def test_real_projection_keeps_the_raw_depth_range(raw_depth: np.ndarray, projected: np.ndarray) -> None:
    metres = raw_depth_to_metres(raw_depth)
    lo, hi = metres[metres > 0].min(), metres[metres > 0].max()
    values = projected[projected > 0]
    assert values.dtype == np.float32
    assert lo * 0.99 <= values.min() and values.max() <= hi * 1.01


def _edge_alignment(depth: np.ndarray, gradient: np.ndarray) -> float:
    """Mean RGB gradient magnitude on (dilated) depth discontinuities (> 5 % jumps)."""
    valid = depth > 0
    log_depth = np.log(np.where(valid, depth, 1.0))
    edges = np.zeros(depth.shape, bool)
    edges[:, 1:] |= valid[:, 1:] & valid[:, :-1] & (np.abs(np.diff(log_depth, axis=1)) > 0.05)
    edges[1:] |= valid[1:] & valid[:-1] & (np.abs(np.diff(log_depth, axis=0)) > 0.05)
    edges = cv2.dilate(edges.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    return float(gradient[edges].mean())


def test_projected_depth_edges_align_with_rgb_edges(
    raw_rgb: np.ndarray, undistorter: RgbUndistorter, projected: np.ndarray
) -> None:
    gray = to_gray(undistorter(raw_rgb)).astype(np.float32)
    gradient = np.hypot(cv2.Sobel(gray, cv2.CV_32F, 1, 0), cv2.Sobel(gray, cv2.CV_32F, 0, 1))
    ours = _edge_alignment(projected, gradient)
    # Flipping the translation's sign would move edges by 2·fx·t/Z ≈ 4–9 px; shifting the map by
    # ≥ 3 px in any direction must align worse (measured: 168 vs ≤ 151).
    shifted = [
        _edge_alignment(np.roll(projected, shift, axis=axis), gradient) for axis in (0, 1) for shift in (-6, -3, 3, 6)
    ]
    assert ours > 1.05 * max(shifted)


def test_prepare_depth_gives_network_size_metres(
    raw_depth: np.ndarray, projector: DepthToRgbProjector, projected: np.ndarray
) -> None:
    small = prepare_depth(raw_depth, projector)
    assert small.shape == (256, 320) and small.dtype == np.float32
    expected = resize_nearest(np.ascontiguousarray(crop(projected)), (320, 256))
    np.testing.assert_array_equal(small, expected)
    assert set(np.unique(small)) <= set(np.unique(projected))  # nearest: no mixed values
    assert 0.80 < (small > 0).mean() < 0.9


def test_projector_refuses_other_sizes(projector: DepthToRgbProjector) -> None:
    with pytest.raises(ValueError):
        projector(np.zeros((256, 320), np.float32))
