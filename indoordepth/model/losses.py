"""The losses of IndoorDepth (paper §III, eqs. 3–21), as functions and one combined module.

All losses compute in float32 (float64 if given) even inside an autocast region: SSIM's variances
E[x²] − μ² cancel catastrophically in half precision.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from indoordepth.camera import TRAIN_WIDTH
from indoordepth.model.depth_net import DepthOutput
from indoordepth.model.shapes import check_shape
from indoordepth.model.view_synthesis import ViewSynthesis
from indoordepth.options import option

# SSIM stabilising constants C1 = (M1·L)², C2 = (M2·L)² (paper eq. 10).
SSIM_M1 = 0.01
SSIM_M2 = 0.03
# Guards the mean-|coeff| normalisation of the smoothness term (Monodepth2's mean-disparity eps).
NORMALISATION_EPS = 1e-7


def _precise(x: Tensor) -> Tensor:
    return x.double() if x.dtype == torch.float64 else x.float()


def ssim(x: Tensor, y: Tensor, k: float = 1.0, *, dynamic_range: float = 1.0) -> Tensor:
    """SSIM′ index map (B, C, H, W) (eq. 12): SSIM of k·x, k·y with the constants of range L (eq. 10).

    x, y: (B, C, H, W). Local statistics over a 3×3 window after 1-px reflection padding
    (Monodepth2). k = 1 gives plain SSIM (eq. 9); `dynamic_range` is L.
    """
    check_shape(y, "B C H W", name="y", dims=check_shape(x, "B C H W", name="x"))
    if k <= 0:
        raise ValueError(f"k must be positive, got {k}")
    c1 = (SSIM_M1 * dynamic_range) ** 2
    c2 = (SSIM_M2 * dynamic_range) ** 2
    x = F.pad(k * x, (1, 1, 1, 1), mode="reflect")
    y = F.pad(k * y, (1, 1, 1, 1), mode="reflect")
    mu_x = F.avg_pool2d(x, 3, 1)
    mu_y = F.avg_pool2d(y, 3, 1)
    sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x * mu_x
    sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y * mu_y
    sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
    numerator = (2 * mu_x * mu_y + c1) * (2 * sigma_xy + c2)
    denominator = (mu_x * mu_x + mu_y * mu_y + c1) * (sigma_x + sigma_y + c2)
    return numerator / denominator


def photometric_error(pred: Tensor, target: Tensor, k: float = 5.0, alpha: float = 0.85) -> Tensor:
    """Per-pixel photometric error (B, 1, H, W) (eq. 17): α·clamp((1 − SSIM′)/2, 0, 1) + (1 − α)·|Δ|.

    pred, target: (B, C, H, W) images in [0, 1]; both terms averaged over channels; the L1 term
    uses the unscaled images.
    """
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"alpha must be in [0, 1], got {alpha}")
    structure = ((1.0 - ssim(pred, target, k)) / 2.0).clamp(0.0, 1.0).mean(dim=1, keepdim=True)
    l1 = (pred - target).abs().mean(dim=1, keepdim=True)
    return alpha * structure + (1.0 - alpha) * l1


def smoothness_loss(coeff: Tensor, image: Tensor) -> Tensor:
    """Edge-aware smoothness of the plane coefficients (eq. 4), a scalar.

    coeff: (B, 3, H, W), normalised per image and channel by its mean |coeff|; image: (B, 3, H, W)
    the target, whose gradient is the mean over channels of |∂I|. Averaged over pixels and the
    three coefficients (Monodepth2's `get_smooth_loss`; eq. 4's Σ over x, y, z is 3× this).
    """
    check_shape(image, "B 3 H W", name="image", dims=check_shape(coeff, "B 3 H W", name="coeff"))
    coeff = coeff / (coeff.abs().mean(dim=(2, 3), keepdim=True) + NORMALISATION_EPS)
    coeff_dx = (coeff[:, :, :, :-1] - coeff[:, :, :, 1:]).abs()
    coeff_dy = (coeff[:, :, :-1, :] - coeff[:, :, 1:, :]).abs()
    image_dx = (image[:, :, :, :-1] - image[:, :, :, 1:]).abs().mean(dim=1, keepdim=True)
    image_dy = (image[:, :, :-1, :] - image[:, :, 1:, :]).abs().mean(dim=1, keepdim=True)
    return (coeff_dx * torch.exp(-image_dx)).mean() + (coeff_dy * torch.exp(-image_dy)).mean()


def normalize_points(cam_points: Tensor, depth: Tensor) -> Tensor:
    """Scale-free 3-D points (B, 3, N = H·W): back-projected points / the image's mean depth.

    cam_points: (B, 3, H, W) from `geometry.backproject`; depth: (B, 1, H, W).
    """
    check_shape(depth, "B 1 H W", name="depth", dims=check_shape(cam_points, "B 3 H W", name="cam_points"))
    mean_depth = depth.mean(dim=(1, 2, 3), keepdim=True)
    return (cam_points / mean_depth).flatten(2)


def _gather_sets(points: Tensor, keysets: Tensor, set_size: int) -> list[Tensor]:
    """The set_size corner points, each (B, 3, K), of keysets (B, set_size, K) into points (B, 3, N)."""
    dims = check_shape(keysets, f"B {set_size} K", name="keysets", dims=check_shape(points, "B 3 N", name="points"))
    if keysets.dtype != torch.int64:
        raise ValueError(f"keysets must be int64 flat pixel indices, got {keysets.dtype}")
    batch, num_sets = dims["B"], dims["K"]
    flat = keysets.reshape(batch, 1, set_size * num_sets).expand(-1, 3, -1)
    gathered = torch.gather(points, 2, flat).view(batch, 3, set_size, num_sets)
    return list(gathered.unbind(dim=2))


def _masked_mean(values: Tensor, valid: Tensor | None) -> Tensor:
    """Mean of values (B, K) over the valid sets; 0 (not NaN) when there are none."""
    if valid is None:
        valid = torch.ones_like(values, dtype=torch.bool)
    else:
        dims = check_shape(values, "B K", name="values")
        check_shape(valid, "B | B K", name="keyset_valid", dims=dims)
        if valid.dtype != torch.bool:
            raise ValueError(f"keyset_valid must be a bool tensor, got {valid.dtype}")
        valid = valid.view(dims["B"], -1).expand_as(values)
    weights = valid.to(values.dtype)
    return (values * weights).sum() / weights.sum().clamp(min=1.0)


def plane_loss(points: Tensor, keysets: Tensor, keyset_valid: Tensor | None = None) -> Tensor:
    """Plane consistency (eq. 5), a scalar: mean |AB × AC · AD| over the 4-point sets.

    points: (B, 3, N) from `normalize_points`; keysets: (B, 4, K) int64 flat pixel indices
    (v·W + u) of A, B, C, D; keyset_valid: optional bool (B,) or (B, K), False for padding sets.
    K = 0 or no valid set gives 0.
    """
    a, b, c, d = _gather_sets(points, keysets, 4)
    volume = (torch.linalg.cross(b - a, c - a, dim=1) * (d - a)).sum(dim=1).abs()
    return _masked_mean(volume, keyset_valid)


def line_loss(points: Tensor, keysets: Tensor, keyset_valid: Tensor | None = None) -> Tensor:
    """Line consistency (eq. 6), a scalar: mean ‖EF × EG‖ over the 3-point sets.

    points: (B, 3, N) from `normalize_points`; keysets: (B, 3, K) int64 flat pixel indices of
    E, F, G; keyset_valid as in `plane_loss`. K = 0 or no valid set gives 0.
    """
    e, f, g = _gather_sets(points, keysets, 3)
    area = torch.linalg.vector_norm(torch.linalg.cross(f - e, g - e, dim=1), dim=1)
    return _masked_mean(area, keyset_valid)


def default_stage_weights(num_residual_blocks: int) -> tuple[float, ...]:
    """Photometric weight per pose stage: the authors' (0, 1, …, 1); (1,) without residual blocks."""
    if num_residual_blocks < 0:
        raise ValueError(f"num_residual_blocks must be ≥ 0, got {num_residual_blocks}")
    if num_residual_blocks == 0:
        return (1.0,)
    return (0.0,) + (1.0,) * num_residual_blocks


@dataclass(frozen=True)
class LossConfig:
    """Loss hyper-parameters; defaults are the paper's (§IV-A) and the authors' code (docs/model.md).

    ssim_k: k of SSIM′ (eq. 11). alpha: SSIM/L1 balance α (eq. 17). stage_weights: photometric
    weight of each pose stage, (ω_0, ω_1 = 1, ω_2 = β) (eqs. 20–21; no loss on the initial pose).
    min_reprojection: per-pixel minimum over sources (Monodepth2) instead of the authors' sum of
    per-source means. automask: Monodepth2's auto-masking, the unwarped sources' errors join the
    per-pixel minimum (needs min_reprojection). smoothness_weight α_sm, plane_weight α_pc,
    line_weight α_lc (eq. 21).
    """

    ssim_k: float = option(5.0, help="k of SSIM′ (1 = plain SSIM)")
    alpha: float = option(0.85, help="SSIM/L1 balance α")
    stage_weights: tuple[float, ...] = option(
        (0.0, 1.0, 1.0),
        help="photometric weight per pose stage, comma-separated",
        default_text="0,1,…,1 (no loss on the initial pose)",
    )
    min_reprojection: bool = option(
        False, help="per-pixel minimum over sources (Monodepth2) instead of the sum (default: off, as the authors)"
    )
    automask: bool = option(False, help="Monodepth2 auto-masking; needs --min-reprojection (default: off)")
    smoothness_weight: float = option(0.2, help="α_sm")
    plane_weight: float = option(2.0, help="α_pc", shortcuts=(("--no-plane-loss", 0.0, "α_pc = 0"),))
    line_weight: float = option(0.5, help="α_lc", shortcuts=(("--no-line-loss", 0.0, "α_lc = 0"),))
    # The smoothness term is a mean of differences between neighbouring pixels: at a lower resolution
    # each pixel spans more of the scene, so the same depth map pays more (measured 3× at 96×64 after
    # 100 steps, relative to the photometric term, docs/learning.md); the plane and line terms are
    # scale-free.
    smoothness_per_paper_pixel: bool = option(
        False,
        help="scale α_sm by (network width / 320), so that a "
        "pixel step weighs as at the paper's 320x256 (default: α_sm as "
        "given at every resolution)",
    )

    def __post_init__(self) -> None:
        # A list from a config file becomes a tuple, so the config stays hashable and immutable.
        object.__setattr__(self, "stage_weights", tuple(float(w) for w in self.stage_weights))
        if self.ssim_k <= 0:
            raise ValueError(f"ssim_k must be positive, got {self.ssim_k}")
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1], got {self.alpha}")
        if not self.stage_weights or any(w < 0 for w in self.stage_weights):
            raise ValueError(f"stage_weights must be a non-empty tuple of weights ≥ 0, got {self.stage_weights}")
        if self.automask and not self.min_reprojection:
            raise ValueError("automask compares errors in the per-pixel minimum: it needs min_reprojection=True")
        for name in ("smoothness_weight", "plane_weight", "line_weight"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be ≥ 0, got {getattr(self, name)}")


@dataclass(frozen=True)
class LossFrames:
    """The frames and key sets of one batch that the loss compares (eqs. 5, 6, 17).

    target: (B, 3, H, W) in [0, 1], the un-jittered colours; sources: one (B, 3, H, W) image per
    source frame, original colours (read by automask only); plane_keysets (B, 4, Kp) and
    line_keysets (B, 3, Kl): int64 flat target-pixel indices v·W + u; plane_valid, line_valid:
    optional bool (B,) or (B, K), False for padding sets.
    """

    target: Tensor
    sources: tuple[Tensor, ...]
    plane_keysets: Tensor
    line_keysets: Tensor
    plane_valid: Tensor | None = None
    line_valid: Tensor | None = None


def _check_loss_inputs(
    frames: LossFrames, depth: DepthOutput, chains: Sequence[ViewSynthesis], target_points: Tensor, num_stages: int
) -> None:
    """Raise ValueError unless the inputs of eq. 21 agree: one chain of num_stages views per source, one size."""
    if len(chains) != len(frames.sources) or not chains:
        raise ValueError(f"need one view synthesis per source, got {len(chains)} for {len(frames.sources)} sources")
    dims = check_shape(frames.target, "B 3 H W", name="target")
    check_shape(depth.coeff, "B 3 H W", name="coeff", dims=dims)
    check_shape(depth.depth, "B 1 H W", name="depth", dims=dims)
    check_shape(target_points, "B 3 H W", name="target_points", dims=dims)
    for index, (source, chain) in enumerate(zip(frames.sources, chains, strict=True)):
        check_shape(source, "B 3 H W", name=f"sources[{index}]", dims=dims)
        if len(chain.synthesized) != num_stages:
            raise ValueError(
                f"each source needs {num_stages} synthesized views (one per stage weight), got {len(chain.synthesized)}"
            )
        for stage, view in enumerate(chain.synthesized):
            check_shape(view, "B 3 H W", name=f"chains[{index}].synthesized[{stage}]", dims=dims)


@dataclass(frozen=True)
class LossResult:
    """total: the scalar to minimise; terms: every unweighted term by name, for logging.

    Term names: photometric_stage{i} (one per stage; for a weight-0 stage only when asked for),
    photometric (the stage-weighted sum),
    smoothness, plane, line.
    """

    total: Tensor
    terms: dict[str, Tensor]


class IndoorDepthLoss(nn.Module):
    """The overall loss (eq. 21): Σ_i ω_i L_ph′^i + α_sm L_sm + α_pc L_pc + α_lc L_lc."""

    def __init__(self, config: LossConfig | None = None, compile_error_map: bool = False) -> None:
        """compile_error_map: the per-pixel error map (eq. 17) through torch.compile (SSIM′'s pooling
        and element-wise maps fused; `--compile loss`)."""
        super().__init__()
        self.config = config or LossConfig()
        self.photometric_error: Callable[..., Tensor] = (
            torch.compile(photometric_error) if compile_error_map else photometric_error
        )

    def forward(
        self,
        frames: LossFrames,
        depth: DepthOutput,
        chains: Sequence[ViewSynthesis],
        target_points: Tensor,
        *,
        weightless_terms: bool = True,
    ) -> LossResult:
        """The overall loss (eq. 21) of one batch.

        frames: the original-colour target and sources and the key sets; depth: DepthNet's output
        on the target; chains: one view synthesis per source, in the order of `frames.sources`,
        with one synthesized view per stage weight; target_points: `backproject(depth.depth,
        K_inv)` (B, 3, H, W), shared with the warps. weightless_terms: also compute the
        photometric terms of weight-0 stages, which are logged but never optimised (two SSIM maps
        per source); False leaves them out of `terms`.
        """
        config = self.config
        _check_loss_inputs(frames, depth, chains, target_points, len(config.stage_weights))
        with torch.autocast(device_type=frames.target.device.type, enabled=False):
            target = _precise(frames.target)
            terms = self._photometric_terms(target, frames.sources, chains, weightless_terms)
            terms["smoothness"] = smoothness_loss(_precise(depth.coeff), target)
            points = normalize_points(_precise(target_points), _precise(depth.depth))
            terms["plane"] = plane_loss(points, frames.plane_keysets, frames.plane_valid)
            terms["line"] = line_loss(points, frames.line_keysets, frames.line_valid)
            total = (
                terms["photometric"]
                + self.smoothness_weight(target.shape[-1]) * terms["smoothness"]
                + config.plane_weight * terms["plane"]
                + config.line_weight * terms["line"]
            )
        return LossResult(total=total, terms=terms)

    def smoothness_weight(self, width: int) -> float:
        """α_sm at network width `width` (scaled by width / 320 with smoothness_per_paper_pixel)."""
        scale = width / TRAIN_WIDTH if self.config.smoothness_per_paper_pixel else 1.0
        return self.config.smoothness_weight * scale

    def error_map(self, pred: Tensor, target: Tensor) -> Tensor:
        """The per-pixel photometric error (B, 1, H, W) (eq. 17) with this loss's k and α."""
        return self.photometric_error(_precise(pred), _precise(target), self.config.ssim_k, self.config.alpha)

    def _photometric_terms(
        self, target: Tensor, sources: Sequence[Tensor], chains: Sequence[ViewSynthesis], weightless_terms: bool
    ) -> dict[str, Tensor]:
        """photometric_stage{i} of every stage (eq. 20) and their weighted sum, photometric (eq. 21)."""
        config = self.config
        identity_errors = (
            [self.photometric_error(_precise(s), target, config.ssim_k, config.alpha) for s in sources]
            if config.automask
            else []
        )
        terms: dict[str, Tensor] = {}
        photometric = target.new_zeros(())
        for stage, weight in enumerate(config.stage_weights):
            if weight == 0.0 and not weightless_terms:
                continue
            views = [_precise(chain.synthesized[stage]) for chain in chains]
            if weight == 0.0:
                # Logged only: skip building a graph whose gradient would be multiplied by 0.
                with torch.no_grad():
                    term = self._photometric(target, views, identity_errors)
            else:
                term = self._photometric(target, views, identity_errors)
                photometric = photometric + weight * term
            terms[f"photometric_stage{stage}"] = term
        terms["photometric"] = photometric
        return terms

    def _photometric(self, target: Tensor, views: list[Tensor], identity_errors: list[Tensor]) -> Tensor:
        """One stage's photometric term over all sources, a scalar."""
        config = self.config
        errors = [self.photometric_error(view, target, config.ssim_k, config.alpha) for view in views]
        if not config.min_reprojection:
            return torch.stack([error.mean() for error in errors]).sum()
        # The minimum's value does not depend on how ties are broken, so unlike Monodepth2 no
        # noise is added to the identity errors.
        candidates = torch.cat(errors + identity_errors, dim=1)
        return candidates.min(dim=1).values.mean()
