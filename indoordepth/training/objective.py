"""The self-supervised objective: DepthNet + PoseNet + the IndoorDepth loss on one batch.

One module so that DDP wraps a single forward. The networks see the colour-jittered inputs;
the photometric loss compares the *original* colours of the target and of the synthesized views.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import torch
from torch import Tensor, nn

from indoordepth.config import ModelConfig
from indoordepth.model.depth_net import DepthNet
from indoordepth.model.geometry import backproject
from indoordepth.model.losses import IndoorDepthLoss, LossConfig, LossFrames
from indoordepth.model.pose_net import PoseInputOrder, PoseNet
from indoordepth.model.resnet import load_imagenet_weights
from indoordepth.model.view_synthesis import PoseChain, synthesize_views
from indoordepth.training.batch import TrainBatch
from indoordepth.training.health import health_stats


@dataclass(frozen=True)
class ObjectiveResult:
    """total: the scalar to minimise; terms: the loss terms (`LossResult.terms`); health: the
    statistics of `health_stats` on logging steps, else empty."""

    total: Tensor
    terms: dict[str, Tensor]
    health: dict[str, Tensor]


def pose_net_of(model: ModelConfig) -> PoseNet:
    """The PoseNet that the model options describe."""
    return PoseNet(
        model.residual_blocks,
        model.num_layers,
        cast(PoseInputOrder, model.pose_input_order),
        model.pose_input_downsample,
        model.pose_rotation_scale,
        model.pose_translation_scale,
    )


def loss_frames(batch: TrainBatch) -> LossFrames:
    """The frames of a batch that the loss compares: the original colours, and the plane and line keysets."""
    return LossFrames(
        target=batch.target,
        sources=(batch.source_before, batch.source_after),
        plane_keysets=batch.plane_keysets,
        line_keysets=batch.line_keysets,
        plane_valid=batch.plane_valid,
        line_valid=batch.line_valid,
    )


class SelfSupervisedObjective(nn.Module):
    """forward(batch) → ObjectiveResult (total, every term, health statistics), for the model and loss options.

    compile_error_map: torch.compile the photometric error map (--compile loss).
    """

    def __init__(self, model: ModelConfig, loss: LossConfig, compile_error_map: bool = False) -> None:
        super().__init__()
        self.depth_net = DepthNet(model.num_layers)
        if model.initial_depth is not None:
            self.depth_net.start_flat(model.initial_depth)
        self.pose_net = pose_net_of(model)
        self.pose_unflip = model.pose_unflip
        self.pose_chain = cast(PoseChain, model.pose_chain)
        self.loss = IndoorDepthLoss(loss, compile_error_map=compile_error_map)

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
        frames = loss_frames(batch)
        source_inputs = (batch.source_before_aug, batch.source_after_aug)
        flipped = batch.flipped if self.pose_unflip else None
        chains = [
            synthesize_views(
                self.pose_net,
                batch.target_aug,
                source_input,
                points,
                K,
                self.pose_chain,
                source_colour=source,
                source_before=before,
                flipped=flipped,
            )
            for source_input, source, before in zip(source_inputs, frames.sources, (True, False), strict=True)
        ]
        loss = self.loss(frames, depth, chains, points, weightless_terms=weightless_terms)
        health = (
            health_stats(depth.depth, chains, batch.target, frames.sources, self.loss.error_map)
            if weightless_terms
            else {}
        )
        return ObjectiveResult(loss.total, loss.terms, health)
