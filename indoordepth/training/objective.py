"""The self-supervised objective: DepthNet + PoseNet + the IndoorDepth loss on one batch.

One module so that DDP wraps a single forward. The networks see the colour-jittered inputs;
the photometric loss compares the *original* colours of the target and of the synthesized views.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from indoordepth.model.depth_net import DepthNet, DepthOutput
from indoordepth.model.geometry import backproject
from indoordepth.model.losses import IndoorDepthLoss
from indoordepth.model.pose_net import PoseNet
from indoordepth.model.resnet import load_imagenet_weights
from indoordepth.training.config import TrainConfig
from indoordepth.training.dataset import IMAGE_FIELDS, TrainBatch
from indoordepth.training.health import health_stats


@dataclass(frozen=True)
class ObjectiveResult:
    """total: the scalar to minimise; terms: the loss terms (`LossResult.terms`); health: the
    statistics of `health_stats` on logging steps, else empty."""

    total: Tensor
    terms: dict[str, Tensor]
    health: dict[str, Tensor]


class SelfSupervisedObjective(nn.Module):
    """forward(batch) → ObjectiveResult (total, every term, health statistics), for the config's model and loss."""

    def __init__(self, config: TrainConfig) -> None:
        super().__init__()
        self.config = config
        self.depth_net = DepthNet(config.num_layers)
        self.pose_net = PoseNet(config.residual_blocks, config.num_layers, config.pose_input_order,
                                config.pose_input_downsample)
        self.loss = IndoorDepthLoss(config.loss_config())

    def load_encoder_weights(self, path: str) -> None:
        """ImageNet weights into both encoders (the pose encoder's first conv duplicated and halved)."""
        load_imagenet_weights(self.depth_net.encoder, path)
        load_imagenet_weights(self.pose_net.encoder, path)

    def forward(self, batch: TrainBatch, weightless_terms: bool = True) -> ObjectiveResult:
        """The loss of one batch; weightless_terms (logging steps): also the logged-only terms of
        weight-0 stages and the health statistics (`training/health.py`)."""
        K = batch.K
        # inv_ex: linalg.inv's error check would wait for the GPU every step (and K is a camera's).
        K_inv = torch.linalg.inv_ex(K).inverse
        depth = self.depth_net(batch.target_aug, K_inv)
        # Every warp of both sources and the plane and line terms share one back-projection.
        points = backproject(depth.depth, K_inv)
        sources = (batch.source_before, batch.source_after)
        source_inputs = (batch.source_before_aug, batch.source_after_aug)
        chains = [self.pose_net(batch.target_aug, source_input, depth.depth, K, K_inv,
                                self.config.pose_chain, source_colour=source, source_before=before,
                                target_points=points)
                  for source_input, source, before in zip(source_inputs, sources, (True, False))]
        loss = self.loss(batch.target, list(sources), [chain.synthesized for chain in chains], depth.coeff,
                         depth.depth, K_inv, batch.plane_keysets, batch.line_keysets,
                         batch.plane_valid, batch.line_valid, target_points=points,
                         weightless_terms=weightless_terms)
        health = (health_stats(depth.depth, chains, batch.target, sources, self.loss.error_map)
                  if weightless_terms else {})
        return ObjectiveResult(loss.total, loss.terms, health)

    @torch.no_grad()
    def predict(self, image: Tensor, K: Tensor) -> DepthOutput:
        """Depth of (B, 3, H, W) images in [0, 1] with intrinsics K (B, 3, 3) at H×W."""
        return self.depth_net(image, torch.linalg.inv(K))


def _resize_keysets(keysets: Tensor, src: tuple[int, int], dst: tuple[int, int]) -> Tensor:
    """Flat pixel indices v·W + u at src (W, H) → nearest pixel at dst (W, H)."""
    (sw, sh), (dw, dh) = src, dst
    v, u = keysets // sw, keysets % sw
    u = ((u.float() + 0.5) * dw / sw - 0.5).round().clamp(0, dw - 1).long()
    v = ((v.float() + 0.5) * dh / sh - 0.5).round().clamp(0, dh - 1).long()
    return v * dw + u


def resize_batch(batch: TrainBatch, width: int, height: int) -> TrainBatch:
    """The batch at another network resolution: area-resized images, scaled K, remapped key sets.

    Shards are 320×256; a smaller size makes CPU runs (demo, tests) affordable. K follows the
    shards' convention (fx·s, cx·s).
    """
    src = (batch.target.shape[-1], batch.target.shape[-2])
    if src == (width, height):
        return batch
    scale = torch.diag(torch.tensor([width / src[0], height / src[1], 1.0], dtype=batch.K.dtype, device=batch.K.device))

    def image(x: Tensor) -> Tensor:
        return F.interpolate(x, size=(height, width), mode="area")

    changes = {name: image(getattr(batch, name)) for name in IMAGE_FIELDS}
    changes["K"] = scale @ batch.K
    changes["plane_keysets"] = _resize_keysets(batch.plane_keysets, src, (width, height))
    changes["line_keysets"] = _resize_keysets(batch.line_keysets, src, (width, height))
    if batch.depth is not None:
        changes["depth"] = F.interpolate(batch.depth, size=(height, width), mode="nearest")
    return TrainBatch(**{**batch.__dict__, **changes})
