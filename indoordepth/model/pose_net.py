"""PoseNet with residual pose blocks (paper §III-C) and the multi-stage view synthesis.

One shared 6-channel ResNet encoder takes cat([target, view]) — the target first — and 1 + n pose
heads with separate weights predict T_{t→s} for each stage: stage 0 from (target, source), stage i
from (target, stage i − 1's synthesized view), a residual transform.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor, nn

from indoordepth.model.geometry import pose_vector_to_matrix, warp
from indoordepth.model.resnet import ResnetEncoder

PoseChain = Literal["rewarp", "compose"]
POSE_CHAINS: tuple[str, ...] = ("rewarp", "compose")
# Monodepth2 scales the pose decoder's output by 0.01 so that initial poses are near identity.
POSE_OUTPUT_SCALE = 0.01
POSE_HEAD_CHANNELS = 256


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
    """Shared 6-channel encoder + (1 + num_residual_blocks) pose heads (the paper: 2 blocks)."""

    def __init__(self, num_residual_blocks: int = 2, num_layers: int = 18) -> None:
        super().__init__()
        if num_residual_blocks < 0:
            raise ValueError(f"num_residual_blocks must be ≥ 0, got {num_residual_blocks}")
        self.encoder = ResnetEncoder(num_layers, num_input_images=2)
        self.heads = nn.ModuleList(
            PoseHead(self.encoder.num_ch_enc[-1]) for _ in range(1 + num_residual_blocks)
        )

    @property
    def num_stages(self) -> int:
        return len(self.heads)

    def forward_stage(self, target: Tensor, view: Tensor, stage: int) -> Tensor:
        """T (B, 4, 4) from the target camera into `view`'s camera, predicted by head `stage`.

        target, view: (B, 3, H, W) in [0, 1]; the encoder sees cat([target, view]).
        """
        if not 0 <= stage < self.num_stages:
            raise ValueError(f"stage must be in [0, {self.num_stages}), got {stage}")
        if target.shape != view.shape or target.ndim != 4 or target.shape[1] != 3:
            raise ValueError(
                f"target and view must both be (B, 3, H, W), got {tuple(target.shape)}, "
                f"{tuple(view.shape)}"
            )
        features = self.encoder(torch.cat([target, view], dim=1))
        axisangle, translation = self.heads[stage](features[-1])
        return pose_vector_to_matrix(axisangle, translation)

    def forward(self, target: Tensor, source: Tensor, target_depth: Tensor, K: Tensor,
                K_inv: Tensor, pose_chain: PoseChain = "rewarp",
                source_colour: Tensor | None = None) -> ViewSynthesis:
        """Run every stage for one source frame.

        target, source: (B, 3, H, W) in [0, 1]; target_depth: (B, 1, H, W); K, K_inv: (B, 3, 3).
        "rewarp" (the authors'): stage i warps stage i − 1's synthesized view with its residual
        transform and the same target depth. "compose": stage i warps the source once with
        T_0 @ … @ T_i (one bilinear resampling instead of i + 1). In both, head i sees
        (target, stage i − 1's view). Nothing is detached between stages.

        source_colour: the same source with its original colours when `target` and `source` are
        colour-jittered network inputs. The heads then see warps of the jittered source while
        `synthesized` holds the same warps of `source_colour`, for the photometric loss.
        """
        if pose_chain not in POSE_CHAINS:
            raise ValueError(f"pose_chain must be one of {POSE_CHAINS}, got {pose_chain!r}")
        separate = source_colour is not None
        transforms: list[Tensor] = []
        synthesized: list[Tensor] = []
        view, colour_view = source, source_colour
        total: Tensor | None = None
        for stage in range(self.num_stages):
            transform = self.forward_stage(target, view, stage)
            transforms.append(transform)
            if pose_chain == "rewarp":
                view = warp(view, target_depth, transform, K, K_inv)
                if separate:
                    colour_view = warp(colour_view, target_depth, transform, K, K_inv)
            else:
                total = transform if total is None else total @ transform
                view = warp(source, target_depth, total, K, K_inv)
                if separate:
                    colour_view = warp(source_colour, target_depth, total, K, K_inv)
            synthesized.append(colour_view if separate else view)
        return ViewSynthesis(transforms=transforms, synthesized=synthesized)
