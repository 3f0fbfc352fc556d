"""Each part of the self-supervised model trained alone against known poses and depth.

On a world written by `indoor-prep make-demo` every camera pose and depth is known, and an RGB-D
sequence with recorded poses (7-Scenes' `.pose.txt`) comes close, so the model can be taken apart
(docs/learning.md; `WorldData.open` for a synthetic world, `WorldData.with_poses` for any pose lookup):

  pose_through_true_depth   PoseNet trained by the photometric loss through the ground-truth depth:
                            does it find the camera's motion, and how soon?
  pose_supervised           the same PoseNet fitted to the ground-truth transforms (squared error of
                            [R | t]): can the network learn the motion at all in the budget?
  depth_through_true_poses  DepthNet trained by the IndoorDepth loss (photometric, smoothness,
                            plane, line) through the ground-truth poses instead of a PoseNet.
  depth_supervised          DepthNet trained on the ground-truth depth (scale-invariant log loss):
                            the most this network learns of the rooms in the budget.

Every function trains with Adam on the world's (augmented) training samples, its rate following the
config's schedule (warm-up, step or cosine over the row's steps; `training/schedule.py`), logs its
measurements at the given steps, and returns them; `PoseReading` is what a pose is
measured by. A flipped sample's true transform is mirrored (M·T·M), as the flip mirrors the camera.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import cast

import h5py
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from indoordepth.config import TrainConfig
from indoordepth.model.depth_net import DepthNet
from indoordepth.model.geometry import backproject, compose_transforms, resample, warp, warp_grid
from indoordepth.model.losses import photometric_error
from indoordepth.model.pose_net import MIRROR_X, PoseNet
from indoordepth.model.view_synthesis import PoseChain, ViewSynthesis, synthesize_views
from indoordepth.synthetic.world import ground_truth_pose
from indoordepth.training.batch import TrainBatch, collate, resize_batch
from indoordepth.training.dataset import ShardDataset, loader_sampler, make_loader
from indoordepth.training.health import rotation_degrees
from indoordepth.training.objective import SelfSupervisedObjective, loss_frames
from indoordepth.training.schedule import learning_rate

# Where the ground truth has no depth (0) the warps use this depth; those pixels are masked out.
MIN_TRUE_DEPTH_M = 0.5
# The training targets (without augmentation) a pose or depth is measured on.
MEASURED_SAMPLES = 64
SI_LOG_LAMBDA = 0.85  # the scale-invariant log loss's λ (Eigen et al.)


@dataclass(frozen=True)
class WorldData:
    """Training shards with known poses (a synthetic world's, or a sequence's recorded ones): augmented
    and plain, and every sample's true transforms T_{target→source} (N, 4, 4) for the source before
    and after, in the dataset's sample order."""

    dataset: ShardDataset
    plain: ShardDataset
    before: Tensor
    after: Tensor

    @classmethod
    def open(cls, shards: Path, world_seed: int, preset: str, seed: int = 0) -> WorldData:
        """The shards of world (`world_seed`, `preset`) built --with-depth; `seed` draws the augmentation."""
        return cls.with_poses(shards, lambda name: ground_truth_pose(name, world_seed, preset), seed)

    @classmethod
    def with_poses(cls, shards: Path, pose_of: Callable[[str], np.ndarray], seed: int = 0) -> WorldData:
        """Shards built --with-depth whose frames' camera-to-world 4×4 poses `pose_of(frame name)` gives
        (a synthetic world's, or a recorded sequence's); `seed` draws the augmentation."""
        dataset = ShardDataset([shards], seed=seed, verify=False)
        before, after = [], []
        for reader in dataset.readers:
            with h5py.File(reader.path, "r") as f:
                names = [n.decode() for n in f["frame_names"][:]]
                for t, b, a in f["samples"][:]:
                    pose = {i: pose_of(names[i]) for i in (t, b, a)}
                    before.append(np.linalg.inv(pose[b]) @ pose[t])
                    after.append(np.linalg.inv(pose[a]) @ pose[t])
        return cls(
            dataset,
            ShardDataset([shards], seed=seed, augment=False, verify=False),
            torch.tensor(np.array(before), dtype=torch.float32),
            torch.tensor(np.array(after), dtype=torch.float32),
        )

    def true_transforms(self, batch: TrainBatch) -> tuple[Tensor, Tensor]:
        """The batch's true (before, after) transforms, mirrored where its samples are flipped."""
        mirror = torch.diag(torch.tensor(MIRROR_X))
        flipped = batch.flipped[:, None, None]

        def mirrored(table: Tensor) -> Tensor:
            return torch.where(flipped, mirror @ table[batch.index] @ mirror, table[batch.index])

        return mirrored(self.before), mirrored(self.after)

    def measured_batch(self, size: tuple[int, int], count: int = MEASURED_SAMPLES) -> TrainBatch:
        """The first `count` training samples without augmentation, at network size (W, H)."""
        return resize_batch(collate([self.plain[i] for i in range(min(count, len(self.plain)))]), *size)


@dataclass(frozen=True)
class PoseReading:
    """A pose network against the truth on the measured samples (both sources; means over samples).

    translation_cosine: cosine of the predicted and true translation directions; rotation_error_deg:
    angle of R_predᵀ R_true (predicting no motion scores the true rotation, `true_rotation_deg`);
    translation_ratio: median |t| / |t_true| (through the true depth the scale is the truth's);
    photometric / photometric_true / photometric_unwarped: the per-pixel photometric error (eq. 17)
    of the source warped through the true depth with the predicted pose, the true pose, and not at all.
    """

    translation_cosine: float
    rotation_error_deg: float
    true_rotation_deg: float
    translation_ratio: float
    photometric: float
    photometric_true: float
    photometric_unwarped: float

    @property
    def rotation_error_ratio(self) -> float:
        return self.rotation_error_deg / self.true_rotation_deg

    def as_dict(self) -> dict[str, float]:
        return {**asdict(self), "rotation_error_ratio": self.rotation_error_ratio}


@torch.no_grad()
def read_pose(
    pose_net: PoseNet, world: WorldData, config: TrainConfig, depth_net: DepthNet | None = None
) -> PoseReading:
    """`pose_net`'s composed transform (every stage of the config's chain) on the measured samples.

    The chain warps with the true depth, or with `depth_net`'s (a full model; the translation ratio
    is then taken after scaling the depth to the truth's median, image by image).
    """
    was_training = pose_net.training
    pose_net.eval()
    batch = world.measured_batch((config.data.image_width, config.data.image_height))
    assert batch.depth is not None  # the world's shards have depth
    K_inv = torch.linalg.inv(batch.K)
    valid = (batch.depth > 0).float()
    true_points = backproject(batch.depth.clamp(min=MIN_TRUE_DEPTH_M), K_inv)
    scale = torch.ones(len(batch))
    points = true_points
    if depth_net is not None:
        depth = depth_net.eval()(batch.target, K_inv).depth
        scale = torch.stack([t[t > 0].median() / d[t > 0].median() for d, t in zip(depth, batch.depth, strict=True)])
        points = backproject(depth, K_inv)

    def error(view: Tensor) -> float:
        error_map = photometric_error(view, batch.target, config.loss.ssim_k, config.loss.alpha)
        return float((error_map * valid).sum() / valid.sum())

    readings = []
    for source, truth, before in zip(
        (batch.source_before, batch.source_after), world.true_transforms(batch), (True, False), strict=True
    ):
        chain = synthesize_views(
            pose_net,
            batch.target,
            source,
            points,
            batch.K,
            cast(PoseChain, config.model.pose_chain),
            source_before=before,
        )
        T = compose_transforms(chain.transforms).clone()
        T[:, :3, 3] *= scale[:, None]  # in the true depth's scale
        t, t_true = T[:, :3, 3], truth[:, :3, 3]
        readings.append(
            [
                F.cosine_similarity(t, t_true, dim=1).mean(),
                rotation_degrees(T[:, :3, :3].transpose(1, 2) @ truth[:, :3, :3]).mean(),
                rotation_degrees(truth[:, :3, :3]).mean(),
                (t.norm(dim=1) / t_true.norm(dim=1)).median(),
                error(resample(source, warp_grid(true_points, batch.K, T))),
                error(resample(source, warp_grid(true_points, batch.K, truth))),
                error(source),
            ]
        )
    pose_net.train(was_training)
    return PoseReading(*(float(np.mean([float(r[k]) for r in readings])) for k in range(7)))


def train_with_readings(
    optimiser: torch.optim.Optimizer,
    loss_fn: Callable[[TrainBatch], Tensor],
    world: WorldData,
    config: TrainConfig,
    steps: int,
    read_at: Sequence[int],
    read: Callable[[], dict[str, float]],
) -> dict[int, dict[str, float]]:
    """`steps` optimiser steps on loss_fn over shuffled, augmented batches, every group's rate scaled by
    the schedule as the trainer does; `read()` after each step in read_at."""
    size = (config.data.image_width, config.data.image_height)
    base_rates = [group["lr"] for group in optimiser.param_groups]
    loader = make_loader(
        world.dataset, config.optim.batch_size, shuffle=True, num_workers=0, seed=config.runtime.seed, drop_last=True
    )
    readings: dict[int, dict[str, float]] = {}
    step, epoch = 0, 0
    while step < steps:
        world.dataset.set_epoch(epoch)
        loader_sampler(loader).set_epoch(epoch)
        for batch in loader:
            factor = learning_rate(config.optim, step, epoch, steps) / config.optim.lr
            for group, base in zip(optimiser.param_groups, base_rates, strict=True):
                group["lr"] = base * factor
            loss = loss_fn(resize_batch(batch, *size))
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            step += 1
            if step in read_at:
                readings[step] = {"loss": loss.item(), **read()}
            if step == steps:
                break
        epoch += 1
    return readings


def _objective(config: TrainConfig) -> SelfSupervisedObjective:
    torch.manual_seed(config.runtime.seed)
    return SelfSupervisedObjective(config.model, config.loss, compile_error_map=config.runtime.compile == "loss")


def _train_pose_net(
    pose_net: PoseNet,
    loss_fn: Callable[[TrainBatch], Tensor],
    world: WorldData,
    config: TrainConfig,
    steps: int,
    read_at: Sequence[int],
) -> dict[int, dict[str, float]]:
    """Adam on the pose net alone (at --pose-lr when given), a `PoseReading` at every step of read_at."""
    lr = config.optim.pose_lr if config.optim.pose_lr is not None else config.optim.lr
    return train_with_readings(
        torch.optim.Adam(pose_net.parameters(), lr=lr),
        loss_fn,
        world,
        config,
        steps,
        read_at,
        lambda: read_pose(pose_net, world, config).as_dict(),
    )


def _train_depth_net(
    depth_net: DepthNet,
    loss_fn: Callable[[TrainBatch], Tensor],
    world: WorldData,
    config: TrainConfig,
    steps: int,
    read_at: Sequence[int],
    read: Callable[[DepthNet], dict[str, float]],
) -> dict[int, dict[str, float]]:
    """Adam on the depth net alone, read(depth_net) at every step of read_at."""
    return train_with_readings(
        torch.optim.Adam(depth_net.parameters(), lr=config.optim.lr),
        loss_fn,
        world,
        config,
        steps,
        read_at,
        lambda: read(depth_net),
    )


def pose_through_true_depth(
    world: WorldData, config: TrainConfig, steps: int, read_at: Sequence[int]
) -> dict[int, dict[str, float]]:
    """PoseNet (the config's pose options) trained by the photometric loss of both sources through
    the true depth; a `PoseReading` at every step of read_at."""
    model = _objective(config)
    pose_net = model.pose_net

    def loss_fn(batch: TrainBatch) -> Tensor:
        assert batch.depth is not None  # the world's shards have depth
        K_inv = torch.linalg.inv(batch.K)
        points = backproject(batch.depth.clamp(min=MIN_TRUE_DEPTH_M), K_inv)
        valid = (batch.depth > 0).float()
        flipped = batch.flipped if config.model.pose_unflip else None
        total = batch.target.new_zeros(())
        for source, source_input, before in (
            (batch.source_before, batch.source_before_aug, True),
            (batch.source_after, batch.source_after_aug, False),
        ):
            chain = synthesize_views(
                pose_net,
                batch.target_aug,
                source_input,
                points,
                batch.K,
                cast(PoseChain, config.model.pose_chain),
                source_colour=source,
                source_before=before,
                flipped=flipped,
            )
            total = total + (model.loss.error_map(chain.synthesized[-1], batch.target) * valid).mean()
        return total

    return _train_pose_net(pose_net, loss_fn, world, config, steps, read_at)


def pose_supervised(
    world: WorldData, config: TrainConfig, steps: int, read_at: Sequence[int]
) -> dict[int, dict[str, float]]:
    """PoseNet's stage-0 transform fitted to the true transforms (squared error of [R | t])."""
    pose_net = _objective(config).pose_net

    def loss_fn(batch: TrainBatch) -> Tensor:
        flipped = batch.flipped if config.model.pose_unflip else None
        total = sum(
            ((pose_net(batch.target_aug, source, 0, before, flipped) - truth)[:, :3] ** 2).mean()
            for source, truth, before in zip(
                (batch.source_before_aug, batch.source_after_aug),
                world.true_transforms(batch),
                (True, False),
                strict=True,
            )
        )
        return cast(Tensor, total)  # a sum of tensors (sum's signature adds its start, 0)

    return _train_pose_net(pose_net, loss_fn, world, config, steps, read_at)


def depth_through_true_poses(
    world: WorldData,
    config: TrainConfig,
    steps: int,
    read_at: Sequence[int],
    read: Callable[[DepthNet], dict[str, float]],
) -> dict[int, dict[str, float]]:
    """DepthNet trained by the config's IndoorDepth loss through the true poses (one stage, weight 1);
    read(depth_net) at read_at."""
    config = config.replace(residual_blocks=0, stage_weights=(1.0,))
    model = _objective(config)

    def loss_fn(batch: TrainBatch) -> Tensor:
        K_inv = torch.linalg.inv(batch.K)
        depth = model.depth_net(batch.target_aug, K_inv)
        frames = loss_frames(batch)
        chains = [
            ViewSynthesis(transforms=[T], synthesized=[warp(source, depth.depth, T, batch.K, K_inv)])
            for source, T in zip(frames.sources, world.true_transforms(batch), strict=True)
        ]
        return model.loss(frames, depth, chains, backproject(depth.depth, K_inv)).total

    return _train_depth_net(model.depth_net, loss_fn, world, config, steps, read_at, read)


def depth_supervised(
    world: WorldData,
    config: TrainConfig,
    steps: int,
    read_at: Sequence[int],
    read: Callable[[DepthNet], dict[str, float]],
) -> dict[int, dict[str, float]]:
    """DepthNet trained on the true depth by the scale-invariant log loss; read(depth_net) at read_at."""
    model = _objective(config)

    def loss_fn(batch: TrainBatch) -> Tensor:
        assert batch.depth is not None  # the world's shards have depth
        depth = model.depth_net(batch.target_aug, torch.linalg.inv(batch.K)).depth
        valid = batch.depth > 0
        log_ratio = torch.log(depth[valid].clamp(min=1e-3)) - torch.log(batch.depth[valid])
        return (log_ratio**2).mean() - SI_LOG_LAMBDA * log_ratio.mean() ** 2

    return _train_depth_net(model.depth_net, loss_fn, world, config, steps, read_at, read)
