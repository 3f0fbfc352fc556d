"""PoseNet with residual pose blocks (paper §III-C): frame pairs in, rigid transforms out.

One shared 6-channel ResNet encoder takes a frame pair and 1 + n pose heads with separate weights
predict a transform each: head 0 T_{t→s} from (target, source), head i a residual transform from
(target, stage i − 1's synthesized view). The chain that warps the views between the stages is
`view_synthesis.synthesize_views`.

Input order ("pose_input_order"), the same at every stage:
- "temporal" (the authors', Monodepth2's and the default): the frames go in in time order. For a
  source before the target the encoder sees cat([view, target]), the head's pose is read as
  T_{s→t} and inverted; for a source after it cat([target, view]), not inverted.
- "target-first": the encoder sees cat([target, view]) and the head's pose is T_{t→s}.
Weights trained one way are only meaningful with that order.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from indoordepth.model.conv import Conv2d
from indoordepth.model.geometry import invert_transform, pose_vector_to_matrix
from indoordepth.model.resnet import ResnetEncoder
from indoordepth.model.shapes import check_shape

PoseInputOrder = Literal["target-first", "temporal"]
POSE_INPUT_ORDERS: tuple[str, ...] = ("target-first", "temporal")
# Monodepth2 scales the pose decoder's output by 0.01 so that initial poses are near identity. The
# rotation (radians) and translation (the depth's units) can be scaled apart: a translation of
# 0.1–0.2 m a frame pair needs a raw output of 10–20 at 0.01, which takes Adam hundreds of steps.
POSE_OUTPUT_SCALE = 0.01
# Mirroring the camera's x axis: the transform of a horizontally flipped frame pair is M·T·M.
MIRROR_X = (-1.0, 1.0, 1.0, 1.0)
POSE_HEAD_CHANNELS = 256
# The frame pairs enter the pose encoder at the network resolution (1, the paper's) or averaged
# over 2×2 pixels (2: the encoder's work ÷ 4; the warps stay at full resolution).
POSE_INPUT_DOWNSAMPLES: tuple[int, ...] = (1, 2)
# Residual pose blocks n of the paper's ablations (Tables IV–VI); 2 is the paper's model.
RESIDUAL_BLOCK_CHOICES: tuple[int, ...] = (0, 1, 2, 3)


class PoseHead(nn.Module):
    """Monodepth2's pose decoder for one frame pair: features (B, C, h, w) → axis-angle, translation.

    1×1 squeeze to 256 + ReLU, two 3×3 convs (256) + ReLU, 1×1 to 6, spatial mean, × the output
    scales (Monodepth2's 0.01 for both). Returns axisangle (B, 3) in radians and translation (B, 3).
    """

    def __init__(
        self, in_channels: int, rotation_scale: float = POSE_OUTPUT_SCALE, translation_scale: float = POSE_OUTPUT_SCALE
    ) -> None:
        super().__init__()
        self.rotation_scale, self.translation_scale = rotation_scale, translation_scale
        self.squeeze = Conv2d(in_channels, POSE_HEAD_CHANNELS, 1)
        self.conv1 = Conv2d(POSE_HEAD_CHANNELS, POSE_HEAD_CHANNELS, 3, 1, 1)
        self.conv2 = Conv2d(POSE_HEAD_CHANNELS, POSE_HEAD_CHANNELS, 3, 1, 1)
        self.out = Conv2d(POSE_HEAD_CHANNELS, 6, 1)
        self.relu = nn.ReLU()

    def forward(self, features: Tensor) -> tuple[Tensor, Tensor]:
        x = self.relu(self.squeeze(features))
        x = self.relu(self.conv1(x))
        x = self.relu(self.conv2(x))
        pose = self.out(x).mean(dim=(2, 3))
        return self.rotation_scale * pose[:, :3], self.translation_scale * pose[:, 3:]


class PoseNet(nn.Module):
    """Shared 6-channel encoder + (1 + num_residual_blocks) pose heads (the paper: 2 blocks).

    input_order: "temporal" or "target-first" (see the module docstring). With "temporal" every
    call must say whether the source is before the target (`source_before`). rotation_scale,
    translation_scale: the heads' output scales (`PoseHead`).
    """

    mirror: Tensor  # a buffer (register_buffer in __init__)

    def __init__(
        self,
        num_residual_blocks: int = 2,
        num_layers: int = 18,
        input_order: PoseInputOrder = "temporal",
        input_downsample: int = 1,
        rotation_scale: float = POSE_OUTPUT_SCALE,
        translation_scale: float = POSE_OUTPUT_SCALE,
    ) -> None:
        super().__init__()
        if not (rotation_scale > 0 and translation_scale > 0):
            raise ValueError(f"pose output scales must be > 0, got {rotation_scale}, {translation_scale}")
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
            PoseHead(self.encoder.num_ch_enc[-1], rotation_scale, translation_scale)
            for _ in range(1 + num_residual_blocks)
        )
        self.register_buffer("mirror", torch.diag(torch.tensor(MIRROR_X)), persistent=False)

    @property
    def num_stages(self) -> int:
        return len(self.heads)

    def forward(
        self, target: Tensor, view: Tensor, stage: int, source_before: bool | None = None, flipped: Tensor | None = None
    ) -> Tensor:
        """T (B, 4, 4) from the target camera into `view`'s camera, predicted by head `stage` (eq. 2's T_{t→s}).

        target, view: (B, 3, H, W) in [0, 1]. source_before: whether `view` comes from a frame
        before the target; needed by the "temporal" input order (cat([view, target]) and the
        inverse of the head's pose when True), no effect with "target-first". flipped: optional
        bool (B,), the samples whose frames are mirrored (flip augmentation): the encoder sees them
        mirrored back and their transform is mirrored, M·T·M, so the network always sees the
        motion as the camera made it (a flip-equivariant pose).
        """
        if not 0 <= stage < self.num_stages:
            raise ValueError(f"stage must be in [0, {self.num_stages}), got {stage}")
        check_shape(view, "B 3 H W", name="view", dims=check_shape(target, "B 3 H W", name="target"))
        if self.input_order == "temporal" and source_before is None:
            raise ValueError("the temporal pose input order needs source_before (is the source before the target?)")
        swap = self.input_order == "temporal" and source_before
        pair = torch.cat([view, target] if swap else [target, view], dim=1)
        if flipped is not None:
            check_shape(flipped, "B", name="flipped", dims={"B": pair.shape[0]})
            pair = torch.where(flipped[:, None, None, None], pair.flip(-1), pair)
        if self.input_downsample > 1:
            pair = F.avg_pool2d(pair, self.input_downsample)
        features = self.encoder(pair)
        axisangle, translation = self.heads[stage](features[-1])
        transform = pose_vector_to_matrix(axisangle, translation)
        if swap:
            transform = invert_transform(transform)
        if flipped is not None:
            mirror = self.mirror.to(transform.dtype)
            transform = torch.where(flipped[:, None, None], mirror @ transform @ mirror, transform)
        return transform
