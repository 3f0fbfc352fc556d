"""Analytic properties of back-projection, transforms and warping (paper eq. 2)."""

import math

import numpy as np
import pytest
import torch

from indoordepth.camera import TRAIN_HEIGHT, TRAIN_K, TRAIN_WIDTH
from indoordepth.model.geometry import (
    axis_angle_to_matrix,
    backproject,
    compose_transforms,
    norm_pix_coords,
    pixel_grid,
    pose_vector_to_matrix,
    project,
    warp,
)

HEIGHT, WIDTH = 64, 96


def intrinsics(
    batch: int, height: int = HEIGHT, width: int = WIDTH, dtype: torch.dtype = torch.float64
) -> tuple[torch.Tensor, torch.Tensor]:
    """The NYU training K rescaled to height × width, repeated per sample, and its inverse."""
    scale = np.diag([width / TRAIN_WIDTH, height / TRAIN_HEIGHT, 1.0])
    K = torch.tensor(scale @ TRAIN_K, dtype=dtype).expand(batch, 3, 3).contiguous()
    return K, torch.linalg.inv(K)


def smooth_image(batch: int, height: int = HEIGHT, width: int = WIDTH, seed: int = 0) -> torch.Tensor:
    """Low-frequency colour pattern in [0, 1], so bilinear resampling error is small."""
    generator = torch.Generator().manual_seed(seed)
    v, u = torch.meshgrid(
        torch.linspace(0, 1, height, dtype=torch.float64),
        torch.linspace(0, 1, width, dtype=torch.float64),
        indexing="ij",
    )
    phases = 6.28 * torch.rand(batch, 3, 1, 1, generator=generator, dtype=torch.float64)
    return 0.5 + 0.4 * torch.sin(3.0 * u + 2.0 * v + phases) * torch.cos(2.0 * u - 1.5 * v + phases)


def random_image(batch: int, seed: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.rand(batch, 3, HEIGHT, WIDTH, generator=generator, dtype=torch.float64)


def random_depth(batch: int, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return 1.0 + 4.0 * torch.rand(batch, 1, HEIGHT, WIDTH, generator=generator, dtype=torch.float64)


def rotation(axisangle: list[float], batch: int = 2) -> torch.Tensor:
    angles = torch.tensor([axisangle], dtype=torch.float64).expand(batch, 3)
    return pose_vector_to_matrix(angles, torch.zeros_like(angles))


def test_pixel_grid_holds_column_row_one() -> None:
    grid = pixel_grid(2, 3, dtype=torch.float64)
    assert grid.shape == (1, 3, 2, 3)
    assert grid[0, :, 1, 2].tolist() == [2.0, 1.0, 1.0]


def test_backprojection_then_projection_with_identity_returns_the_pixel_grid() -> None:
    K, K_inv = intrinsics(2)
    points = backproject(random_depth(2), K_inv)
    pixels = project(points, K, torch.eye(4, dtype=torch.float64).expand(2, 4, 4))
    grid = pixel_grid(HEIGHT, WIDTH, dtype=torch.float64)[:, :2]
    torch.testing.assert_close(pixels, grid.expand(2, -1, -1, -1))


def test_backprojected_points_have_the_given_depth() -> None:
    _, K_inv = intrinsics(2)
    depth = random_depth(2)
    torch.testing.assert_close(backproject(depth, K_inv)[:, 2:3], depth)
    assert norm_pix_coords(K_inv, HEIGHT, WIDTH).shape == (2, 3, HEIGHT, WIDTH)


def test_identity_pose_reproduces_the_source() -> None:
    K, K_inv = intrinsics(2)
    source = random_image(2, seed=1)
    identity = torch.eye(4, dtype=torch.float64).expand(2, 4, 4)
    synthesized = warp(source, random_depth(2), identity, K, K_inv)
    torch.testing.assert_close(synthesized, source, rtol=0, atol=1e-9)


@pytest.mark.parametrize("shift_px", [1, 3, -2])
def test_x_translation_over_a_fronto_parallel_plane_shifts_by_fx_t_over_z(shift_px: int) -> None:
    """u_s = u_t + fx·t_x/z for X_s = X_t + t on the plane Z = z."""
    K, K_inv = intrinsics(2)
    z = 2.5
    fx = K[0, 0, 0].item()
    translation = torch.tensor([[shift_px * z / fx, 0.0, 0.0]] * 2, dtype=torch.float64)
    T = pose_vector_to_matrix(torch.zeros_like(translation), translation)
    source = random_image(2, seed=2)
    plane = torch.full((2, 1, HEIGHT, WIDTH), z, dtype=torch.float64)
    synthesized = warp(source, plane, T, K, K_inv)
    columns = slice(max(0, -shift_px), WIDTH - max(0, shift_px))
    shifted = slice(max(0, shift_px), WIDTH + min(0, shift_px))
    torch.testing.assert_close(synthesized[..., columns], source[..., shifted], rtol=0, atol=1e-9)


def test_axis_angle_gives_the_right_handed_rotation() -> None:
    quarter_turn_z = axis_angle_to_matrix(torch.tensor([[0.0, 0.0, math.pi / 2]], dtype=torch.float64))
    expected = torch.tensor([[[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    torch.testing.assert_close(quarter_turn_z, expected)
    assert torch.equal(axis_angle_to_matrix(torch.zeros(3, 3)), torch.eye(3).expand(3, 3, 3))


def test_rotation_matrices_are_orthonormal_with_unit_determinant() -> None:
    axisangle = torch.randn(16, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    axisangle[0] = 1e-6  # the small-angle branch
    R = axis_angle_to_matrix(axisangle)
    torch.testing.assert_close(R @ R.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(16, 3, 3))
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(16, dtype=torch.float64))


def test_axis_angle_gradient_is_correct_at_and_away_from_zero() -> None:
    for axisangle in (torch.zeros(1, 3), torch.tensor([[0.3, -0.2, 0.5]]), torch.tensor([[1e-5, 0, 0]])):
        point = axisangle.double().requires_grad_()
        assert torch.autograd.gradcheck(axis_angle_to_matrix, (point,))


def test_pose_vector_rotates_then_translates() -> None:
    axisangle = torch.tensor([[0.0, 0.0, math.pi / 2]], dtype=torch.float64)
    T = pose_vector_to_matrix(axisangle, torch.tensor([[1.0, 2.0, 3.0]], dtype=torch.float64))
    moved = T @ torch.tensor([1.0, 0.0, 0.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close(moved[0], torch.tensor([1.0, 3.0, 3.0, 1.0], dtype=torch.float64))


def test_warping_under_pure_rotation_does_not_depend_on_depth() -> None:
    K, K_inv = intrinsics(2)
    source = smooth_image(2)
    T = rotation([0.02, -0.03, 0.01])
    near = warp(source, random_depth(2, seed=4), T, K, K_inv)
    far = warp(source, 10.0 * random_depth(2, seed=5), T, K, K_inv)
    torch.testing.assert_close(near, far, rtol=0, atol=1e-9)


def test_rewarping_matches_the_composed_rotation_applied_last_first() -> None:
    """Warping source with R0, then the result with R1, is warping source with R0 @ R1."""
    height, width = 96, 128
    K, K_inv = intrinsics(1, height, width)
    source = smooth_image(1, height, width)
    depth = torch.ones(1, 1, height, width, dtype=torch.float64)
    R0, R1 = rotation([0.0, 0.15, 0.0], 1), rotation([0.15, 0.0, 0.0], 1)
    rewarped = warp(warp(source, depth, R0, K, K_inv), depth, R1, K, K_inv)
    composed = warp(source, depth, compose_transforms([R0, R1]), K, K_inv)
    reversed_order = warp(source, depth, R1 @ R0, K, K_inv)
    interior = (..., slice(24, -24), slice(32, -32))
    error = (rewarped - composed)[interior].abs().max()
    assert error < 1e-3
    assert (rewarped - reversed_order)[interior].abs().max() > 10 * error


def test_warping_is_invariant_to_a_global_depth_scale_with_scaled_translation() -> None:
    K, K_inv = intrinsics(2)
    source = smooth_image(2)
    depth = random_depth(2)
    axisangle = torch.tensor([[0.01, 0.02, -0.01]] * 2, dtype=torch.float64)
    translation = torch.tensor([[0.05, -0.02, 0.1]] * 2, dtype=torch.float64)
    unit = warp(source, depth, pose_vector_to_matrix(axisangle, translation), K, K_inv)
    scaled = warp(source, 3.7 * depth, pose_vector_to_matrix(axisangle, 3.7 * translation), K, K_inv)
    torch.testing.assert_close(unit, scaled, rtol=0, atol=1e-9)


def test_intrinsics_are_used_per_sample() -> None:
    K, K_inv = intrinsics(2)
    K[1, 0, 2] = WIDTH - K[1, 0, 2]  # a flipped sample: cx → W − cx
    K_inv = torch.linalg.inv(K)
    source, depth = smooth_image(2), random_depth(2)
    T = pose_vector_to_matrix(
        torch.tensor([[0.0, 0.02, 0.0]] * 2, dtype=torch.float64),
        torch.tensor([[0.1, 0.0, 0.0]] * 2, dtype=torch.float64),
    )
    batched = warp(source, depth, T, K, K_inv)
    for i in range(2):
        alone = warp(source[i : i + 1], depth[i : i + 1], T[i : i + 1], K[i : i + 1], K_inv[i : i + 1])
        torch.testing.assert_close(batched[i : i + 1], alone)


@pytest.mark.slow
def test_warp_gradients_match_finite_differences() -> None:
    height, width = 6, 7
    K, K_inv = intrinsics(1, height, width)
    source = smooth_image(1, height, width).requires_grad_()
    depth = (2.0 + torch.rand(1, 1, height, width, dtype=torch.float64)).requires_grad_()
    pose = torch.tensor([[0.01, -0.02, 0.015, 0.03, 0.01, -0.02]], dtype=torch.float64, requires_grad=True)

    def synthesize(source: torch.Tensor, depth: torch.Tensor, pose: torch.Tensor) -> torch.Tensor:
        return warp(source, depth, pose_vector_to_matrix(pose[:, :3], pose[:, 3:]), K, K_inv)

    assert torch.autograd.gradcheck(synthesize, (source, depth, pose))


def test_geometry_keeps_float32_under_autocast() -> None:
    K, K_inv = intrinsics(2, dtype=torch.float32)
    source = smooth_image(2).float()
    depth = random_depth(2).float()
    T = rotation([0.0, 0.02, 0.0]).float()
    with torch.autocast(device_type="cpu", dtype=torch.bfloat16):
        synthesized = warp(source, depth, T, K, K_inv)
    assert synthesized.dtype == torch.float32
    torch.testing.assert_close(synthesized, warp(source, depth, T, K, K_inv))


def test_geometry_rejects_bad_shapes() -> None:
    K, K_inv = intrinsics(2)
    with pytest.raises(ValueError, match="K_inv"):
        norm_pix_coords(K_inv[:, :2], HEIGHT, WIDTH)
    with pytest.raises(ValueError, match="depth"):
        backproject(torch.ones(2, 2, HEIGHT, WIDTH), K_inv)
    identity = torch.eye(4).expand(2, 4, 4)
    with pytest.raises(ValueError, match=r"depth must have shape \(B, 1, H, W\) with B=2, H=\d+, W=\d+, got"):
        warp(torch.ones(2, 3, HEIGHT, WIDTH), torch.ones(2, 1, HEIGHT, WIDTH + 1), identity, K, K_inv)
    with pytest.raises(ValueError, match="axisangle"):
        axis_angle_to_matrix(torch.zeros(2, 4))
    with pytest.raises(ValueError, match="at least one"):
        compose_transforms([])
