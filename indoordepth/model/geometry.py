"""Pinhole geometry for view synthesis: back-projection, rigid transforms, projection, warping.

Conventions
- Pixel p = (u, v, 1): u the column index 0…W−1, v the row index 0…H−1; a pixel's centre is at
  integer coordinates (the authors' intrinsics use the same convention, see `camera.py`).
- K is per sample, (B, 3, 3), so a horizontal flip (cx → W − cx) needs no special case.
- A transform T = T_{t→s} (B, 4, 4) maps points from the target camera into the source camera,
  X_s = R X_t + t (paper eq. 2). Warping samples the source at p_s ~ K T D_t(p) K⁻¹ p and so
  synthesizes the source as seen from the target, I_{s→t}.
- Pixel coordinates are normalised for `grid_sample` by (W − 1), (H − 1) with
  `align_corners=True`: −1 and +1 are the centres of the first and last pixels.

All functions are batch-agnostic and run in float32 (or float64 if given) even inside an autocast
region: pixel coordinates of a few hundred need more precision than half floats have.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from indoordepth.model.shapes import check_shape

# Smallest depth divided by in the projection: points on or behind the camera plane land far
# outside the image (then border-padded). Monodepth2 adds 1e-7 to every z, which perturbs all of them.
PROJECTION_EPS = 1e-7
# Below this squared angle (rad²) the rotation uses second-order Taylor coefficients.
_SMALL_ANGLE_SQ = 1e-8


def _precise(x: Tensor) -> Tensor:
    return x.double() if x.dtype == torch.float64 else x.float()


def _no_autocast(x: Tensor) -> torch.autocast:
    return torch.autocast(device_type=x.device.type, enabled=False)


def pixel_grid(
    height: int, width: int, *, device: torch.device | None = None, dtype: torch.dtype = torch.float32
) -> Tensor:
    """Homogeneous pixel coordinates (1, 3, H, W): channel 0 = u (column), 1 = v (row), 2 = 1."""
    v, u = torch.meshgrid(
        torch.arange(height, device=device, dtype=dtype),
        torch.arange(width, device=device, dtype=dtype),
        indexing="ij",
    )
    return torch.stack([u, v, torch.ones_like(u)]).unsqueeze(0)


def norm_pix_coords(K_inv: Tensor, height: int, width: int) -> Tensor:
    """Normalised pixel coordinates K⁻¹p (B, 3, H, W), the ray of each pixel at unit depth.

    K_inv: (B, 3, 3) inverse intrinsics at the H×W resolution.
    """
    batch = check_shape(K_inv, "B 3 3", name="K_inv")["B"]
    with _no_autocast(K_inv):
        K_inv = _precise(K_inv)
        pixels = pixel_grid(height, width, device=K_inv.device, dtype=K_inv.dtype)
        rays = K_inv @ pixels.flatten(2)
        return rays.view(batch, 3, height, width)


def backproject(depth: Tensor, K_inv: Tensor) -> Tensor:
    """Camera-space 3-D points (B, 3, H, W) of every pixel: D(p) · K⁻¹p.

    depth: (B, 1, H, W), K_inv: (B, 3, 3).
    """
    dims = check_shape(depth, "B 1 H W", name="depth")
    with _no_autocast(depth):
        return _precise(depth) * norm_pix_coords(K_inv, dims["H"], dims["W"])


def _skew(v: Tensor) -> Tensor:
    """Cross-product matrices (B, 3, 3) of vectors (B, 3): skew(a) @ b = a × b."""
    zero = torch.zeros_like(v[:, 0])
    x, y, z = v.unbind(-1)
    return torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).view(-1, 3, 3)


def axis_angle_to_matrix(axisangle: Tensor) -> Tensor:
    """Rotation matrices (B, 3, 3) from axis-angle vectors (B, 3) (direction = axis, norm = angle, rad).

    Rodrigues' formula R = I + sin θ/θ [v]× + (1 − cos θ)/θ² [v]×², exact and differentiable
    at θ = 0 (Monodepth2 divides by θ + 1e-7 instead, which zeroes the gradient at θ = 0).
    """
    check_shape(axisangle, "B 3", name="axisangle")
    with _no_autocast(axisangle):
        v = _precise(axisangle)
        theta_sq = (v * v).sum(-1)
        small = theta_sq < _SMALL_ANGLE_SQ
        # The unused branch of `where` still gets gradients: keep it finite at θ = 0.
        safe_sq = torch.where(small, torch.ones_like(theta_sq), theta_sq)
        theta = safe_sq.sqrt()
        a = torch.where(small, 1.0 - theta_sq / 6.0, torch.sin(theta) / theta)
        # 1 − cos θ = 2 sin²(θ/2) avoids the cancellation of 1 − cos θ in float32 at small angles.
        b = torch.where(small, 0.5 - theta_sq / 24.0, 2.0 * torch.sin(theta / 2) ** 2 / safe_sq)
        skew = _skew(v)
        eye = torch.eye(3, device=v.device, dtype=v.dtype).expand_as(skew)
        return eye + a[:, None, None] * skew + b[:, None, None] * (skew @ skew)


def pose_vector_to_matrix(axisangle: Tensor, translation: Tensor) -> Tensor:
    """Rigid transforms (B, 4, 4) [[R, t], [0, 1]] from axis-angle (B, 3) and translation (B, 3).

    X' = R X + t: rotation first, then translation (Monodepth2's
    `transformation_from_parameters(..., invert=False)`). With the "temporal" pose input order
    the head's transform of a source before the target is inverted (`invert_transform`).
    """
    check_shape(translation, "B 3", name="translation", dims=check_shape(axisangle, "B 3", name="axisangle"))
    rotation = axis_angle_to_matrix(axisangle)
    with _no_autocast(translation):
        top = torch.cat([rotation, _precise(translation).to(rotation.dtype)[:, :, None]], dim=2)
        bottom = torch.zeros_like(top[:, :1, :])
        bottom[:, 0, 3] = 1.0
        return torch.cat([top, bottom], dim=1)


def invert_transform(T: Tensor) -> Tensor:
    """Inverse (B, 4, 4) of rigid transforms [[R, t], [0, 1]] (B, 4, 4): [[Rᵀ, −Rᵀt], [0, 1]].

    The closed form Monodepth2's `transformation_from_parameters(..., invert=True)` builds.
    """
    check_shape(T, "B 4 4", name="T")
    rotation = T[:, :3, :3].transpose(1, 2)
    top = torch.cat([rotation, -rotation @ T[:, :3, 3:]], dim=2)
    return torch.cat([top, T[:, 3:, :]], dim=1)


def compose_transforms(transforms: Sequence[Tensor]) -> Tensor:
    """T_0 @ T_1 @ … @ T_n (B, 4, 4): the target→source transform of a residual pose chain.

    Stage i's transform maps target coordinates into the camera of stage i − 1's synthesized view,
    so the last one is applied first (see `docs/model.md`).
    """
    if not transforms:
        raise ValueError("compose_transforms needs at least one transform")
    composed = transforms[0]
    for transform in transforms[1:]:
        composed = composed @ transform
    return composed


def project(points: Tensor, K: Tensor, T: Tensor) -> Tensor:
    """Pixel coordinates (B, 2, H, W) (u, v) of target-camera points (B, 3, H, W) in the source.

    K: (B, 3, 3) source intrinsics, T: (B, 4, 4) target→source transform.
    """
    dims = check_shape(points, "B 3 H W", name="points")
    check_shape(K, "* 3 3", name="K")
    check_shape(T, "* 4 4", name="T")
    with _no_autocast(points):
        points = _precise(points)
        K = K.to(points.dtype)
        T = T.to(points.dtype)
        flat = points.flatten(2)
        camera = T[:, :3, :3] @ flat + T[:, :3, 3:]
        image = K @ camera
        pixels = image[:, :2] / image[:, 2:3].clamp(min=PROJECTION_EPS)
        return pixels.view(dims["B"], 2, dims["H"], dims["W"])


def pixels_to_grid(pixels: Tensor) -> Tensor:
    """`grid_sample` grid (B, H, W, 2) in [−1, 1] from pixel coordinates (B, 2, H, W).

    Normalised by (W − 1), (H − 1), to be used with `align_corners=True`.
    """
    dims = check_shape(pixels, "B 2 H W", name="pixels")
    height, width = dims["H"], dims["W"]
    scale = pixels.new_tensor([2.0 / (width - 1), 2.0 / (height - 1)]).view(1, 2, 1, 1)
    return (pixels * scale - 1.0).permute(0, 2, 3, 1)


def warp_grid(points: Tensor, K: Tensor, T: Tensor) -> Tensor:
    """`grid_sample` grid (B, H, W, 2) of the source pixels p_s ~ K T X seen by target points X (eq. 2).

    points: (B, 3, H, W) from `backproject`, shared by every source and stage of a batch;
    K: (B, 3, 3) source intrinsics; T: (B, 4, 4) target→source transform.
    """
    with _no_autocast(points):
        return pixels_to_grid(project(points, K, T))


# Where a non-finite grid entry samples: outside [−1, 1], so border padding gives the edge pixel.
OUTSIDE_GRID = 2.0


def resample(source: Tensor, grid: Tensor) -> Tensor:
    """The source (B, C, H, W) sampled at a `warp_grid` grid (B, H, W, 2): I_{s→t} (eq. 2).

    Bilinear sampling with border padding: pixels that project outside the source repeat its edge.
    A non-finite grid entry (a diverged depth or pose) samples the edge too: `grid_sample`'s CPU
    backward crashes the process on a NaN grid, and such a step is skipped by the trainer anyway.
    """
    check_shape(grid, "B H W 2", name="grid", dims=check_shape(source, "B C H W", name="source"))
    grid = torch.nan_to_num(grid, nan=OUTSIDE_GRID, posinf=OUTSIDE_GRID, neginf=-OUTSIDE_GRID)
    with _no_autocast(source):
        return F.grid_sample(
            _precise(source).to(grid.dtype), grid, mode="bilinear", padding_mode="border", align_corners=True
        )


def warp(source: Tensor, depth: Tensor, T: Tensor, K: Tensor, K_inv: Tensor) -> Tensor:
    """Synthesize the source as seen from the target, I_{s→t} (B, C, H, W) (paper eq. 2).

    source: (B, C, H, W) image to resample; depth: (B, 1, H, W) target depth; T: (B, 4, 4)
    target→source transform; K, K_inv: (B, 3, 3) intrinsics at H×W. One back-projection per call:
    code that warps several views with one depth shares `backproject` through `warp_grid`.
    """
    check_shape(depth, "B 1 H W", name="depth", dims=check_shape(source, "B C H W", name="source"))
    return resample(source, warp_grid(backproject(depth, K_inv), K, T))
