"""Training health: what the networks output, read on logging steps, and a detector of scale collapse.

Median-scaled metrics hide the depth scale, and a run can collapse while they stay plausible: at
a learning rate too high for the data, the plane-coefficient DepthNet's disparity (unbounded, as
in the authors' code) runs away within a few steps, depth falls to micrometres while the pose
network's translations grow to decimetres, every pixel reprojects to about the same place and
the stages' photometric losses become equal and stop moving (docs/learning.md). The statistics
here make that visible in metrics.jsonl, and `CollapseDetector` says so in one line.

`health_stats` runs on the device without a host sync (logging steps only); the detector reads the
host means that the loop already fetched for metrics.jsonl.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch
from torch import Tensor

from indoordepth.model.geometry import compose_transforms
from indoordepth.model.view_synthesis import ViewSynthesis

# Quantiles of the batch's depth: the spread of a healthy depth map is well above 1.
DEPTH_QUANTILES = {"depth_p05": 0.05, "depth_median": 0.5, "depth_p95": 0.95}
# torch.quantile's input limit is 16M elements; a strided subsample of this many is plenty.
_QUANTILE_SAMPLES = 1 << 16

# The camera moving farther between two frames than the median depth of the scene makes every
# view degenerate (real indoor video: about 0.05–0.2 m against 2–3 m, a ratio near 0.1; in the
# collapses measured it passed 1 within 5 steps and reached 10⁴–10⁶).
MAX_RELATIVE_TRANSLATION = 1.0
# The depth median changing by more than this factor from its first logged value: the scale has run
# away (healthy runs measured moved by up to 6×; collapses by 10³–10⁶).
MAX_DEPTH_SCALE_CHANGE = 1e3
# Every stage's photometric loss within this fraction of the others and all clearly worse than the
# source frames before any warp: the synthesized views are degenerate (the collapse's plateau,
# measured 0.753 against about 0.55). Equal stages alone are healthy (residual blocks near the
# identity with --pose-chain compose), and so are warps about as good as none (the first steps).
EQUAL_STAGES_SPREAD = 0.005
WORSE_THAN_UNWARPED = 1.1


def rotation_degrees(R: Tensor) -> Tensor:
    """Rotation angles (B,) in degrees of rotation matrices (B, 3, 3)."""
    cos = (R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.rad2deg(torch.arccos(cos.clamp(-1.0, 1.0)))


@torch.no_grad()
def health_stats(
    depth: Tensor,
    chains: Sequence[ViewSynthesis],
    target: Tensor,
    sources: Sequence[Tensor],
    photometric_error: Callable[[Tensor, Tensor], Tensor],
) -> dict[str, Tensor]:
    """Device scalars describing one batch's outputs (float32, no host sync).

    depth: (B, 1, H, W) predicted depth; chains: one pose chain per source; target, sources:
    (B, 3, H, W) images with their original colours; photometric_error: the loss's error map (eq. 17).
    Keys: depth_p05 / depth_median / depth_p95 of the batch; pose_t_stage{i} (mean |t| of stage i's
    transform) and pose_rot_deg_stage{i}; relative_translation: mean over images and sources of
    |t| of the whole chain over the image's median depth; photometric_identity: the loss of the
    unwarped sources (what no motion scores).
    """
    values = depth.detach().float().flatten()
    stride = max(values.numel() // _QUANTILE_SAMPLES, 1)
    quantiles = torch.quantile(values[::stride], torch.tensor(list(DEPTH_QUANTILES.values()), device=depth.device))
    stats = dict(zip(DEPTH_QUANTILES, quantiles.unbind(), strict=True))
    for stage in range(len(chains[0].transforms)):
        transforms = torch.cat([chain.transforms[stage].detach().float() for chain in chains])
        stats[f"pose_t_stage{stage}"] = transforms[:, :3, 3].norm(dim=1).mean()
        stats[f"pose_rot_deg_stage{stage}"] = rotation_degrees(transforms[:, :3, :3]).mean()
    image_median = depth.detach().float().flatten(1).median(dim=1).values  # (B,)
    relative = [
        compose_transforms([t.detach().float() for t in chain.transforms])[:, :3, 3].norm(dim=1) / image_median
        for chain in chains
    ]
    stats["relative_translation"] = torch.cat(relative).mean()
    stats["photometric_identity"] = torch.stack(
        [photometric_error(source.float(), target.float()).mean() for source in sources]
    ).sum()
    return stats


@dataclass
class CollapseDetector:
    """Reads the logged means and names the first sign of a collapse, once per kind of sign."""

    num_stages: int
    reference_depth: float | None = None
    reported: set[str] = field(default_factory=set)

    def check(self, step: int, means: dict[str, float]) -> list[str]:
        """One line per new sign of collapse in this reading (empty when healthy or not logged)."""
        if "depth_median" not in means:
            return []
        signs = []
        depth = means["depth_median"]
        if self.reference_depth is None and math.isfinite(depth) and depth > 0:
            self.reference_depth = depth
        relative = means.get("relative_translation", 0.0)
        if not relative <= MAX_RELATIVE_TRANSLATION:  # also NaN
            signs.append(
                (
                    "translation",
                    f"the pose network moves the camera {relative:.3g}× the median depth between "
                    f"frames (depth median {depth:.3g}, |t| "
                    f"{', '.join(self._stage_values(means, 'pose_t_stage'))} by stage)",
                )
            )
        if self.reference_depth is not None and not (
            1 / MAX_DEPTH_SCALE_CHANGE <= depth / self.reference_depth <= MAX_DEPTH_SCALE_CHANGE
        ):
            signs.append(("depth", f"the depth median went from {self.reference_depth:.3g} to {depth:.3g}"))
        found = [means.get(f"photometric_stage{i}") for i in range(self.num_stages)]
        stages = [s for s in found if s is not None]
        identity = means.get("photometric_identity")
        if self.num_stages > 1 and len(stages) == len(found) and identity is not None:
            mean = sum(stages) / len(stages)
            if (
                max(stages) - min(stages) <= EQUAL_STAGES_SPREAD * mean
                and min(stages) >= WORSE_THAN_UNWARPED * identity
            ):
                signs.append(
                    (
                        "stages",
                        f"every stage's photometric loss is {mean:.4f}, worse than the unwarped "
                        f"sources' {identity:.4f}: the synthesized views are degenerate",
                    )
                )
        lines = []
        for kind, text in signs:
            if kind not in self.reported:
                self.reported.add(kind)
                lines.append(
                    f"scale collapse at step {step}: {text}; lower --lr (the paper's is 1e-4) or add --lr-warmup-steps"
                )
        return lines

    @staticmethod
    def _stage_values(means: dict[str, float], prefix: str) -> list[str]:
        return [f"{means[key]:.3g}" for key in sorted(k for k in means if k.startswith(prefix))]
