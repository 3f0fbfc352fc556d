"""Torch-free pictures and point clouds: PNG files and the valid pixels of a depth map as camera points."""

from __future__ import annotations

import cv2
import numpy as np

from indoordepth.camera import TRAIN_K
from indoordepth.inference.point_cloud import depth_to_points
from indoordepth.pictures import colour_depth, write_png


def test_write_png_stores_the_rgb_picture_losslessly(tmp_path) -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (6, 9, 3), dtype=np.uint8)
    write_png(tmp_path / "a.png", rgb)
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "a.png"))[..., ::-1], rgb)


def test_depth_to_points_gives_one_point_per_valid_pixel_projecting_back_onto_it() -> None:
    depth = np.random.default_rng(1).uniform(0.5, 8.0, (12, 16)).astype(np.float32)
    depth[3, 4] = depth[0, 0] = depth[11, 15] = 0.0
    points, pixels = depth_to_points(depth, TRAIN_K)
    assert points.dtype == np.float32 and points.shape == (12 * 16 - 3, 3)
    np.testing.assert_array_equal(np.sort(pixels), np.flatnonzero(depth.ravel() > 0))
    projected = points.astype(np.float64) @ TRAIN_K.T
    v, u = np.divmod(pixels, 16)
    np.testing.assert_allclose(projected[:, :2] / projected[:, 2:], np.stack([u, v], axis=1), atol=1e-4)
    np.testing.assert_allclose(points[:, 2], depth.ravel()[pixels])


def test_colour_depth_is_black_where_there_is_no_depth() -> None:
    depth = np.array([[0.0, 1.0, 9.0]])
    picture = colour_depth(depth)
    assert picture.shape == (1, 3, 3) and not picture[0, 0].any() and picture[0, 1].any() and picture[0, 2].any()
