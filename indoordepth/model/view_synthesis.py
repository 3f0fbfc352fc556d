"""View synthesis through the residual pose chain (paper §III-C, eqs. 2 and 19–20).

For one source frame, PoseNet's head 0 predicts T_{t→s} from (target, source) and head i a residual
transform from (target, stage i − 1's synthesized view); after every stage the source is warped
into the target's view with the target depth (eq. 2). Two chains ("pose_chain"):
- "rewarp" (the authors'): stage i warps stage i − 1's synthesized view with its residual
  transform and the same target depth.
- "compose" (MonoIndoor-like): stage i warps the source once with T_0 @ … @ T_i (one bilinear
  resampling instead of i + 1).
In both, head i sees (target, stage i − 1's view); nothing is detached between stages.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from torch import Tensor

from indoordepth.model.geometry import resample, warp_grid
from indoordepth.model.pose_net import PoseNet
from indoordepth.model.shapes import check_shape

PoseChain = Literal["rewarp", "compose"]
POSE_CHAINS: tuple[str, ...] = ("rewarp", "compose")


@dataclass(frozen=True)
class ViewSynthesis:
    """The pose chain for one source frame.

    transforms[i]: (B, 4, 4) stage i's head output (stage 0: T_{t→s}; later: residual transforms);
    synthesized[i]: (B, 3, H, W) the source as seen from the target after stage i.
    The total target→source transform is `compose_transforms(transforms)`.
    """

    transforms: list[Tensor]
    synthesized: list[Tensor]


def synthesize_views(
    pose_net: PoseNet,
    target: Tensor,
    source: Tensor,
    target_points: Tensor,
    K: Tensor,
    chain: PoseChain = "rewarp",
    *,
    source_colour: Tensor | None = None,
    source_before: bool | None = None,
    flipped: Tensor | None = None,
) -> ViewSynthesis:
    """Every stage's transform and synthesized view I^i_{s→t} of one source (eqs. 2, 19–20).

    target, source: (B, 3, H, W) network inputs in [0, 1]; target_points: (B, 3, H, W)
    `backproject(target_depth, K_inv)`, shared by both sources and the loss; K: (B, 3, 3).
    source_colour: the same source with its original colours when `target` and `source` are
    colour-jittered network inputs: the heads then see warps of the jittered source while
    `synthesized` holds the same warps of `source_colour`, for the photometric loss.
    source_before: whether the source precedes the target in time (PoseNet's "temporal" order).
    flipped: the mirrored samples (B,) bool, for a flip-equivariant pose (`PoseNet.forward`); None: the
    pose network sees every pair as it is.
    Each stage projects once and resamples both views with the same grid.
    """
    if chain not in POSE_CHAINS:
        raise ValueError(f"pose_chain must be one of {POSE_CHAINS}, got {chain!r}")
    dims = check_shape(target, "B 3 H W", name="target")
    check_shape(source, "B 3 H W", name="source", dims=dims)
    check_shape(target_points, "B 3 H W", name="target_points", dims=dims)
    if source_colour is not None:
        check_shape(source_colour, "B 3 H W", name="source_colour", dims=dims)
    separate = source_colour is not None
    transforms: list[Tensor] = []
    synthesized: list[Tensor] = []
    view, colour_view = source, source_colour
    total: Tensor | None = None
    for stage in range(pose_net.num_stages):
        transform = pose_net(target, view, stage, source_before, flipped)
        transforms.append(transform)
        if chain == "rewarp":
            grid = warp_grid(target_points, K, transform)
            view_input, colour_input = view, colour_view
        else:
            total = transform if total is None else total @ transform
            grid = warp_grid(target_points, K, total)
            view_input, colour_input = source, source_colour
        # With separate colours the last stage's jittered view would feed no head.
        if not separate or stage + 1 < pose_net.num_stages:
            view = resample(view_input, grid)
        if separate:
            assert colour_input is not None  # separate: source_colour is given
            colour_view = resample(colour_input, grid)
            synthesized.append(colour_view)
        else:
            synthesized.append(view)
    return ViewSynthesis(transforms=transforms, synthesized=synthesized)
