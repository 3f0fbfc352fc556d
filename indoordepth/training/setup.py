"""What a run is made of, built in order: the data, the objective, the optimisation state, the loader.

Each function does one job and is called once by `trainer.start_session`; a resumed run passes
the checkpoint it loaded (once) to the builders that restore from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import torch
from torch import nn

from indoordepth.camera import TRAIN_HEIGHT, TRAIN_WIDTH
from indoordepth.config import OptimConfig, TrainConfig
from indoordepth.errors import TrainingError
from indoordepth.run import checkpoint as ckpt
from indoordepth.run.resume import RunCheckpoint
from indoordepth.training.augment import AugmentConfig
from indoordepth.training.dataset import ShardDataset, loader_sampler, make_loader
from indoordepth.training.objective import SelfSupervisedObjective
from indoordepth.training.runtime import Placement

# With fp16 off the grad scaler only skips the steps whose gradients are not finite, on the device:
# its scale starts at 1 and never grows (a skipped step halves it: powers of two, exact in floats).
NO_GROWTH = 2**30


@dataclass
class Data:
    train: ShardDataset
    val: ShardDataset | None  # shards with depth to validate on, if any


def open_data(config: TrainConfig, placement: Placement) -> Data:
    """The training shards (re-hashed by one rank when asked) and the validation shards."""
    data = config.data
    if not data.shards:
        raise TrainingError("no shard folder given (indoor-train SHARD_DIR ...)")
    if data.image_width > TRAIN_WIDTH or data.image_height > TRAIN_HEIGHT:  # shards hold 320×256 frames
        raise TrainingError(
            f"--image-size {data.image_width}x{data.image_height} is larger than the shards' "
            f"{TRAIN_WIDTH}x{TRAIN_HEIGHT}: every sample would be upsampled, adding no detail; give "
            f"{TRAIN_WIDTH}x{TRAIN_HEIGHT} or smaller (e.g. 160x128)"
        )
    train = ShardDataset(
        [Path(p) for p in data.shards],
        seed=config.runtime.seed,
        augment=data.augment,
        augment_config=AugmentConfig(flip_cx=data.flip_cx),
        num_plane_sets=data.num_plane_sets,
        num_line_sets=data.num_line_sets,
        size=(data.image_width, data.image_height),
        verify=data.verify_shards and placement.is_main,
    )  # torchrun stops all if it fails
    val_folders = data.val_shards or (data.shards if train.has_depth else ())
    if not val_folders:
        return Data(train, None)
    val = ShardDataset(
        [Path(p) for p in val_folders],
        seed=config.runtime.seed,
        augment=False,
        verify=data.verify_shards and bool(data.val_shards),
    )
    if not val.has_depth:
        raise TrainingError(f"validation shards {', '.join(val_folders)} carry no depth (build them with --with-depth)")
    return Data(train, val)


def build_objective(
    config: TrainConfig, placement: Placement, resume: RunCheckpoint | None
) -> tuple[SelfSupervisedObjective, dict[str, Any] | None]:
    """The networks and loss on the run's device, and where their weights came from (run.json's init_from).

    A new run starts from --encoder-weights and/or --init-from; a resumed one keeps its
    checkpoint's record (its weights are restored with the optimiser, `build_train_state`).
    """
    model = config.model
    objective = SelfSupervisedObjective(config)
    init_record = resume.state.get("init_from") if resume is not None else None
    if resume is None and model.encoder_weights:
        if not Path(model.encoder_weights).is_file():
            raise TrainingError(f"{model.encoder_weights}: --encoder-weights file not found")
        objective.load_encoder_weights(model.encoder_weights)
    if resume is None and model.init_from:
        init_record = ckpt.init_networks(Path(model.init_from), objective.depth_net, objective.pose_net, config)
        if model.encoder_weights and "pose_net" in init_record["networks"]:
            raise TrainingError(f"--encoder-weights has no effect: {model.init_from} replaces both networks")
        if model.initial_depth is not None and "depth_net" in init_record["networks"]:
            raise TrainingError(f"--initial-depth has no effect: {model.init_from} replaces the DepthNet")
    objective.to(placement.device)
    if placement.device.type == "cuda" and config.runtime.channels_last:
        objective.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # Module.to takes it; the stubs omit it
    return objective, init_record


def grad_scaler(placement: Placement) -> torch.amp.GradScaler:
    """fp16's loss scaling; in every precision, the device-side skip of a step with non-finite gradients."""
    if placement.amp_dtype is torch.float16:
        return torch.amp.GradScaler(placement.device.type)
    return torch.amp.GradScaler(placement.device.type, init_scale=1.0, growth_interval=NO_GROWTH)


def parameter_groups(objective: SelfSupervisedObjective, optim: OptimConfig) -> list[dict[str, Any]]:
    """Adam's parameter groups: one, or with --pose-lr the depth net's and the pose net's, the
    latter's rate `lr_scale` = pose_lr / lr times the schedule's."""
    if optim.pose_lr is None:
        return [{"params": list(objective.parameters())}]
    return [
        {"params": list(objective.depth_net.parameters())},
        {"params": list(objective.pose_net.parameters()), "lr_scale": optim.pose_lr / optim.lr},
    ]


def build_train_state(
    objective: SelfSupervisedObjective,
    config: TrainConfig,
    placement: Placement,
    resume: RunCheckpoint | None,
) -> ckpt.TrainState:
    """Adam (fused: its step takes the grad scaler's device-side skip flag) and the grad scaler,
    restored with the networks and counters from the run's checkpoint when resuming."""
    optimizer = torch.optim.Adam(parameter_groups(objective, config.optim), lr=config.optim.lr, fused=True)
    state = ckpt.TrainState(objective.depth_net, objective.pose_net, optimizer, grad_scaler(placement))
    if resume is not None:
        ckpt.load_training(resume.state, state, resume.path)
    return state


def wrap_for_training(objective: SelfSupervisedObjective, config: TrainConfig, placement: Placement) -> nn.Module:
    """The objective as the loop calls it: in DDP under torchrun, compiled whole with --compile all."""
    model: nn.Module = objective
    if placement.distributed:
        model = nn.parallel.DistributedDataParallel(
            objective, device_ids=[placement.device.index] if placement.device.type == "cuda" else None
        )
    # torch.compile of a module is an nn.Module (OptimizedModule); its signature says Callable.
    return cast(nn.Module, torch.compile(model)) if config.runtime.compile == "all" else model


def make_train_loader(
    dataset: ShardDataset, config: TrainConfig, placement: Placement
) -> tuple[torch.utils.data.DataLoader, int]:
    """The shuffled loader of this rank's full batches, and the run's number of optimiser steps."""
    optim = config.optim
    loader = make_loader(
        dataset,
        optim.batch_size,
        shuffle=True,
        num_workers=config.runtime.workers,
        seed=config.runtime.seed,
        drop_last=True,
        rank=placement.rank,
        world_size=placement.world_size,
    )
    loader_sampler(loader).set_epoch(0)
    if len(loader) == 0:
        raise TrainingError(f"{len(dataset)} samples give no full batch of {optim.batch_size} per rank")
    total_steps = optim.epochs * len(loader)
    if config.runtime.max_steps is not None:
        total_steps = min(total_steps, config.runtime.max_steps)
    return loader, total_steps
