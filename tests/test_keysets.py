"""Key sets of the plane and line losses: within one segment, area/length-proportional, degenerate when empty."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from indoordepth.training.keysets import line_keysets, plane_keysets

H, W = 256, 320


def plane_residual(points: torch.Tensor, sets: torch.Tensor) -> torch.Tensor:
    """|AB × AC · AD| per set (K,): points (3, N), sets (4, K). A local copy of the loss formula."""
    a, b, c, d = (points[:, s] for s in sets)
    return (torch.linalg.cross(b - a, c - a, dim=0) * (d - a)).sum(dim=0).abs()


def line_residual(points: torch.Tensor, sets: torch.Tensor) -> torch.Tensor:
    """‖EF × EG‖ per set (K,): points (3, N), sets (3, K)."""
    e, f, g = (points[:, s] for s in sets)
    return torch.linalg.vector_norm(torch.linalg.cross(f - e, g - e, dim=0), dim=0)


def block_labels() -> tuple[np.ndarray, dict[int, int]]:
    """Labels with three planes of areas 1000, 3000, 6000 px (non-contiguous label values) and 0 elsewhere."""
    labels = np.zeros((H, W), dtype=np.uint16)
    labels[0:10, 0:100] = 3  # 1000 px
    labels[20:50, 0:100] = 9  # 3000 px
    labels[100:160, 200:300] = 4  # 6000 px
    return labels, {3: 1000, 9: 3000, 4: 6000}


def distance_to_segment(points: np.ndarray, segment: np.ndarray) -> np.ndarray:
    """Euclidean distance (N,) of points (N, 2) to the segment (x1, y1, x2, y2)."""
    p0, p1 = segment[:2].astype(np.float64), segment[2:].astype(np.float64)
    d = p1 - p0
    t = np.clip(((points - p0) @ d) / (d @ d), 0.0, 1.0)
    return np.linalg.norm(points - (p0 + t[:, None] * d), axis=1)


def test_plane_sets_lie_in_one_plane_segment():
    labels, _ = block_labels()
    sets = plane_keysets(labels, np.random.default_rng(0))
    assert sets.valid and sets.indices.shape == (4, 512) and sets.indices.dtype == np.int64
    set_labels = labels.ravel()[sets.indices]
    assert np.all(set_labels >= 1)
    assert np.all(set_labels == set_labels[0]), "all four points of a set come from one segment"


def test_plane_segments_are_drawn_in_proportion_to_their_area():
    labels, areas = block_labels()
    sets = plane_keysets(labels, np.random.default_rng(1), num_sets=20000)
    segment = labels.ravel()[sets.indices[0]]
    total = sum(areas.values())
    for label, area in areas.items():
        # Binomial standard deviation at n = 20000 is at most 0.0035.
        assert abs(np.mean(segment == label) - area / total) < 0.015
    # Points are uniform within the segment: every pixel of the smallest one is hit.
    small = sets.indices[:, segment == 3].ravel()
    assert set(small.tolist()) == set(np.flatnonzero(labels.ravel() == 3).tolist())


def test_plane_sets_are_reproducible_from_the_generator():
    labels, _ = block_labels()
    a = plane_keysets(labels, np.random.default_rng(5))
    b = plane_keysets(labels, np.random.default_rng(5))
    c = plane_keysets(labels, np.random.default_rng(6))
    np.testing.assert_array_equal(a.indices, b.indices)
    assert not np.array_equal(a.indices, c.indices)


def test_line_points_lie_on_their_segment():
    rng = np.random.default_rng(2)
    # Random segments, some sticking out of the image by up to half a pixel (as stored: ≤ 319.5).
    starts = rng.uniform([0, 0], [W - 0.5, H - 0.5], size=(40, 2))
    ends = np.clip(starts + rng.uniform(-120, 120, size=(40, 2)), 0, [W - 0.5, H - 0.5])
    lines = np.concatenate([starts, ends], axis=1).astype(np.float32)
    sets = line_keysets(lines, W, H, np.random.default_rng(3))
    assert sets.valid and sets.indices.shape == (3, 128) and sets.indices.dtype == np.int64
    assert sets.indices.min() >= 0 and sets.indices.max() < H * W
    rows, cols = np.divmod(sets.indices, W)
    points = np.stack([cols, rows], axis=-1).astype(np.float64)  # (3, K, 2) x, y
    for k in range(points.shape[1]):
        # Some segment holds all three points of the set, each within √2/2 px after rounding.
        distances = np.stack([distance_to_segment(points[:, k], seg) for seg in lines])  # (L, 3)
        assert np.min(distances.max(axis=1)) < 0.75


def test_line_segments_are_drawn_in_proportion_to_their_length():
    lines = np.array([[10, 10, 20, 10], [10, 100, 100, 100], [5, 200, 5, 200]], dtype=np.float32)  # 10, 90, 0 px
    sets = line_keysets(lines, W, H, np.random.default_rng(4), num_sets=20000)
    rows = sets.indices // W
    assert np.all((rows == rows[0]) & ((rows[0] == 10) | (rows[0] == 100))), "never the zero-length segment"
    assert abs(np.mean(rows[0] == 10) - 0.1) < 0.01
    # The three points of a set have distinct parameters: almost never the same pixel on a 90 px line.
    long = sets.indices[:, rows[0] == 100]
    assert np.mean((long[0] == long[1]) & (long[1] == long[2])) < 0.01


@pytest.mark.parametrize("case", ["no plane", "no line", "zero-length lines"])
def test_empty_input_gives_degenerate_sets_and_an_exact_zero_loss(case):
    rng = np.random.default_rng(0)
    if case == "no plane":
        sets = plane_keysets(np.zeros((H, W), np.uint16), rng)
        shape, residual = (4, 512), plane_residual
    else:
        lines = np.zeros((0, 4), np.float32) if case == "no line" else np.array([[3, 4, 3, 4]], np.float32)
        sets = line_keysets(lines, W, H, rng)
        shape, residual = (3, 128), line_residual
    assert not sets.valid and sets.indices.shape == shape
    assert np.all(sets.indices == 0)
    # Scale-free 3-D points of a random depth map, as the loss sees them.
    depth = torch.rand(H * W, dtype=torch.float64) + 0.5
    depth.requires_grad_(True)
    points = (
        torch.stack(
            [
                torch.linspace(-1, 1, H * W, dtype=torch.float64),
                torch.ones(H * W, dtype=torch.float64),
                torch.ones(H * W, dtype=torch.float64),
            ]
        )
        * depth
        / depth.mean()
    )
    value = residual(points, torch.from_numpy(sets.indices)).mean()
    assert value.item() == 0.0
    value.backward()
    assert torch.isfinite(depth.grad).all() and torch.all(depth.grad == 0)


def test_bad_shapes_are_refused():
    with pytest.raises(ValueError, match="labels"):
        plane_keysets(np.zeros((2, H, W), np.uint16), np.random.default_rng(0))
    with pytest.raises(ValueError, match="lines"):
        line_keysets(np.zeros((3, 2), np.float32), W, H, np.random.default_rng(0))
