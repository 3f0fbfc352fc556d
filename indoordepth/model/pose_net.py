"""PoseNet with residual pose blocks (paper §III-C) and the multi-stage view synthesis.

One shared 6-channel ResNet encoder takes a frame pair and 1 + n pose heads with separate weights
predict T_{t→s} for each stage: stage 0 from (target, source), stage i from (target, stage i − 1's
synthesized view), a residual transform.

Input order ("pose_input_order"), the same at every stage:
- "target-first": the encoder sees cat([target, view]) and the head's pose is T_{t→s}.
- "temporal" (the authors' and Monodepth2's): the frames go in in time order. For a source before
  the target the encoder sees cat([view, target]), the head's pose is read as T_{s→t} and inverted;
  for a source after it cat([target, view]), not inverted. Weights trained one way are only
  meaningful with that order.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from indoordepth.model.geometry import backproject, invert_transform, pose_vector_to_matrix, resample, warp_grid
from indoordepth.model.resnet import ResnetEncoder

PoseChain = Literal["rewarp", "compose"]
POSE_CHAINS: tuple[str, ...] = ("rewarp", "compose")
PoseInputOrder = Literal["target-first", "temporal"]
POSE_INPUT_ORDERS: tuple[str, ...] = ("target-first", "temporal")
# Monodepth2 scales the pose decoder's output by 0.01 so that initial poses are near identity.
POSE_OUTPUT_SCALE = 0.01
POSE_HEAD_CHANNELS = 256
# The frame pairs enter the pose encoder at the network resolution (1, the paper's) or averaged
# over 2×2 pixels (2: the encoder's work ÷ 4; the warps stay at full resolution).
POSE_INPUT_DOWNSAMPLES: tuple[int, ...] = (1, 2)


class PoseHead(nn.Module):
    """Monodepth2's pose decoder for one frame pair: features (B, C, h, w) → axis-angle, translation.

    1×1 squeeze to 256 + ReLU, two 3×3 convs (256) + ReLU, 1×1 to 6, spatial mean, ×0.01.
    Returns axisangle (B, 3) in radians and translation (B, 3).
    """

    def __init__(self, in_channels: int) -> None:
        super().__init__()
        self.squeeze = nn.Conv2d(in_channels, POSE_HEAD_CHANNELS, 1)
        self.conv1 = nn.Conv2d(POSE_HEAD_CHANNELS, POSE_HEAD_CHANNELS, 3, 1, 1)
        self.conv2 = nn.Conv2d(POSE_HEAD_CHANNELS, POSE_HEAD_CHANNELS, 3, 1, 1)
        self.out = nn.Conv2d(POSE_HEAD_CHANNELS, 6, 1)
        self.relu = nn.ReLU()

    def forward(self, features: Tensor) -> tuple[Tensor, Tensor]:
        x = self.relu(self.squeeze(features))
        x = self.relu(self.conv1(x))
        x = self.relu(self.conv2(x))
        pose = POSE_OUTPUT_SCALE * self.out(x).mean(dim=(2, 3))
        return pose[:, :3], pose[:, 3:]


@dataclass(frozen=True)
class ViewSynthesis:
    """The pose chain for one source frame.

    transforms[i]: (B, 4, 4) stage i's head output (stage 0: T_{t→s}; later: residual transforms);
    synthesized[i]: (B, 3, H, W) the source as seen from the target after stage i.
    The total target→source transform is `compose_transforms(transforms)`.
    """

    transforms: list[Tensor]
    synthesized: list[Tensor]


class PoseNet(nn.Module):
    """Shared 6-channel encoder + (1 + num_residual_blocks) pose heads (the paper: 2 blocks).

    input_order: "target-first" or "temporal" (see the module docstring). With "temporal" every
    call must say whether the source is before the target (`source_before`).
    """

    def __init__(self, num_residual_blocks: int = 2, num_layers: int = 18,
                 input_order: PoseInputOrder = "target-first", input_downsample: int = 1) -> None:
        super().__init__()
        if input_downsample not in POSE_INPUT_DOWNSAMPLES:
            raise ValueError(f"input_downsample must be one of {POSE_INPUT_DOWNSAMPLES}, got {input_downsample}")
        self.input_downsample = input_downsample
        if num_residual_blocks < 0:
            raise ValueError(f"num_residual_blocks must be ≥ 0, got {num_residual_blocks}")
        if input_order not in POSE_INPUT_ORDERS:
            raise ValueError(f"input_order must be one of {POSE_INPUT_ORDERS}, got {input_order!r}")
        self.input_order = input_order
        self.encoder = ResnetEncoder(num_layers, num_input_images=2)
        self.heads = nn.ModuleList(
            PoseHead(self.encoder.num_ch_enc[-1]) for _ in range(1 + num_residual_blocks)
        )

    @property
    def num_stages(self) -> int:
        return len(self.heads)

    def forward_stage(self, target: Tensor, view: Tensor, stage: int, source_before: bool | None = None) -> Tensor:
        """T (B, 4, 4) from the target camera into `view`'s camera, predicted by head `stage`.

        target, view: (B, 3, H, W) in [0, 1]. source_before: whether `view` comes from a frame
        before the target; needed by the "temporal" input order (cat([view, target]) and the
        inverse of the head's pose when True), no effect with "target-first".
        """
        if not 0 <= stage < self.num_stages:
            raise ValueError(f"stage must be in [0, {self.num_stages}), got {stage}")
        if target.shape != view.shape or target.ndim != 4 or target.shape[1] != 3:
            raise ValueError(
                f"target and view must both be (B, 3, H, W), got {tuple(target.shape)}, "
                f"{tuple(view.shape)}"
            )
        if self.input_order == "temporal" and source_before is None:
            raise ValueError("the temporal pose input order needs source_before (is the source before the target?)")
        swap = self.input_order == "temporal" and source_before
        pair = torch.cat([view, target] if swap else [target, view], dim=1)
        if self.input_downsample > 1:
            pair = F.avg_pool2d(pair, self.input_downsample)
        features = self.encoder(pair)
        axisangle, translation = self.heads[stage](features[-1])
        transform = pose_vector_to_matrix(axisangle, translation)
        return invert_transform(transform) if swap else transform

    def forward(self, target: Tensor, source: Tensor, target_depth: Tensor, K: Tensor,
                K_inv: Tensor, pose_chain: PoseChain = "rewarp",
                source_colour: Tensor | None = None, source_before: bool | None = None,
                target_points: Tensor | None = None) -> ViewSynthesis:
        """Run every stage for one source frame.

        target, source: (B, 3, H, W) in [0, 1]; target_depth: (B, 1, H, W); K, K_inv: (B, 3, 3).
        "rewarp" (the authors'): stage i warps stage i − 1's synthesized view with its residual
        transform and the same target depth. "compose": stage i warps the source once with
        T_0 @ … @ T_i (one bilinear resampling instead of i + 1). In both, head i sees
        (target, stage i − 1's view). Nothing is detached between stages.

        source_colour: the same source with its original colours when `target` and `source` are
        colour-jittered network inputs. The heads then see warps of the jittered source while
        `synthesized` holds the same warps of `source_colour`, for the photometric loss.
        source_before: whether the source precedes the target in time (see `forward_stage`).
        target_points: `backproject(target_depth, K_inv)` (B, 3, H, W) when the caller has it (the
        objective back-projects once per batch for both sources and the loss); None computes it.
        Each stage projects once and resamples both views with the same grid.
        """
        if pose_chain not in POSE_CHAINS:
            raise ValueError(f"pose_chain must be one of {POSE_CHAINS}, got {pose_chain!r}")
        points = backproject(target_depth, K_inv) if target_points is None else target_points
        separate = source_colour is not None
        transforms: list[Tensor] = []
        synthesized: list[Tensor] = []
        view, colour_view = source, source_colour
        total: Tensor | None = None
        for stage in range(self.num_stages):
            transform = self.forward_stage(target, view, stage, source_before)
            transforms.append(transform)
            if pose_chain == "rewarp":
                grid = warp_grid(points, K, transform)
                view_input, colour_input = view, colour_view
            else:
                total = transform if total is None else total @ transform
                grid = warp_grid(points, K, total)
                view_input, colour_input = source, source_colour
            # With separate colours the last stage's jittered view would feed no head.
            if not separate or stage + 1 < self.num_stages:
                view = resample(view_input, grid)
            if separate:
                colour_view = resample(colour_input, grid)
            synthesized.append(colour_view if separate else view)
        return ViewSynthesis(transforms=transforms, synthesized=synthesized)
