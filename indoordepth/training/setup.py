"""What a run is made of, built in order by `start_session`: the placement, the checks of the run
folder, the objective, the data, the optimisation state, the loader and the run's records.

Each builder takes the config's section it reads; a resumed run passes the checkpoint it read
(once, `run/resume.py`) to the builders that restore from it.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import torch
from torch import nn
from tqdm import tqdm

from indoordepth.camera import TRAIN_HEIGHT, TRAIN_WIDTH
from indoordepth.config import DataConfig, ModelConfig, OptimConfig, RuntimeConfig, TrainConfig
from indoordepth.errors import TrainingError
from indoordepth.model.losses import LossConfig
from indoordepth.run import checkpoint as ckpt
from indoordepth.run.folder import MetricsLog, check_new_run_folder, remove_interrupted_writes, write_run_records
from indoordepth.run.resume import RunCheckpoint, check_same_data, check_steps_left
from indoordepth.training.augment import AugmentConfig
from indoordepth.training.dataset import ShardDataset, loader_sampler, make_loader
from indoordepth.training.health import CollapseDetector
from indoordepth.training.meter import StepMeter
from indoordepth.training.objective import SelfSupervisedObjective
from indoordepth.training.runtime import Placement, setup_placement

# With fp16 off the grad scaler only skips the steps whose gradients are not finite, on the device:
# its scale starts at 1 and never grows (a skipped step halves it: powers of two, exact in floats).
NO_GROWTH = 2**30


@dataclass
class Data:
    train: ShardDataset
    val: ShardDataset | None  # shards with depth to validate on, if any


def open_data(data: DataConfig, seed: int, placement: Placement) -> Data:
    """The training shards (re-hashed by one rank when asked; `seed` draws their augmentation) and the
    validation shards."""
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
        seed=seed,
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
        seed=seed,
        augment=False,
        verify=data.verify_shards and bool(data.val_shards),
    )
    if not val.has_depth:
        raise TrainingError(f"validation shards {', '.join(val_folders)} carry no depth (build them with --with-depth)")
    return Data(train, val)


def build_objective(
    model: ModelConfig, loss: LossConfig, runtime: RuntimeConfig, placement: Placement, resume: RunCheckpoint | None
) -> tuple[SelfSupervisedObjective, dict[str, Any] | None]:
    """The networks and loss on the run's device, and where their weights came from (run.json's init_from).

    A new run starts from --encoder-weights and/or --init-from; a resumed one keeps its
    checkpoint's record (its weights are restored with the optimiser, `build_train_state`).
    """
    objective = SelfSupervisedObjective(model, loss, compile_error_map=runtime.compile == "loss")
    init_record = resume.state.get("init_from") if resume is not None else None
    if resume is None and model.encoder_weights:
        if not Path(model.encoder_weights).is_file():
            raise TrainingError(f"{model.encoder_weights}: --encoder-weights file not found")
        objective.load_encoder_weights(model.encoder_weights)
    if resume is None and model.init_from:
        init_record = ckpt.init_networks(Path(model.init_from), objective.depth_net, objective.pose_net, model)
        if model.encoder_weights and "pose_net" in init_record["networks"]:
            raise TrainingError(f"--encoder-weights has no effect: {model.init_from} replaces both networks")
        if model.initial_depth is not None and "depth_net" in init_record["networks"]:
            raise TrainingError(f"--initial-depth has no effect: {model.init_from} replaces the DepthNet")
    objective.to(placement.device)
    if placement.device.type == "cuda" and runtime.channels_last:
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
    optim: OptimConfig,
    placement: Placement,
    resume: RunCheckpoint | None,
) -> ckpt.TrainState:
    """Adam (fused: its step takes the grad scaler's device-side skip flag) and the grad scaler,
    restored with the networks and counters from the run's checkpoint when resuming."""
    optimizer = torch.optim.Adam(parameter_groups(objective, optim), lr=optim.lr, fused=True)
    state = ckpt.TrainState(objective.depth_net, objective.pose_net, optimizer, grad_scaler(placement))
    if resume is not None:
        ckpt.load_training(resume.state, state, resume.path)
    return state


def wrap_for_training(objective: SelfSupervisedObjective, runtime: RuntimeConfig, placement: Placement) -> nn.Module:
    """The objective as the loop calls it: in DDP under torchrun, compiled whole with --compile all."""
    model: nn.Module = objective
    if placement.distributed:
        model = nn.parallel.DistributedDataParallel(
            objective, device_ids=[placement.device.index] if placement.device.type == "cuda" else None
        )
    # torch.compile of a module is an nn.Module (OptimizedModule); its signature says Callable.
    return cast(nn.Module, torch.compile(model)) if runtime.compile == "all" else model


def make_train_loader(
    dataset: ShardDataset, optim: OptimConfig, runtime: RuntimeConfig, placement: Placement
) -> tuple[torch.utils.data.DataLoader, int]:
    """The shuffled loader of this rank's full batches, and the run's number of optimiser steps."""
    loader = make_loader(
        dataset,
        optim.batch_size,
        shuffle=True,
        num_workers=runtime.workers,
        seed=runtime.seed,
        drop_last=True,
        rank=placement.rank,
        world_size=placement.world_size,
    )
    loader_sampler(loader).set_epoch(0)
    if len(loader) == 0:
        raise TrainingError(f"{len(dataset)} samples give no full batch of {optim.batch_size} per rank")
    total_steps = optim.epochs * len(loader)
    if runtime.max_steps is not None:
        total_steps = min(total_steps, runtime.max_steps)
    return loader, total_steps


def run_record(
    placement: Placement,
    train: ShardDataset,
    loader: torch.utils.data.DataLoader,
    total_steps: int,
    init_record: dict[str, Any] | None,
) -> dict[str, Any]:
    """What RUN/run.json holds: provenance, the shards, where the weights came from, the placement, the sizes."""
    return {
        **ckpt.provenance(),
        "shards": train.provenance,
        "init_from": init_record,
        "device": str(placement.device),
        "world_size": placement.world_size,
        "amp": placement.amp_name,
        "samples": len(train),
        "steps_per_epoch": len(loader),
        "total_steps": total_steps,
    }


def start_records(
    run_dir: Path,
    config: TrainConfig,
    record: dict[str, Any],
    state: ckpt.TrainState,
    resumed: bool,
    log: Callable[[str], None],
) -> MetricsLog:
    """Write RUN/config.json and RUN/run.json (`record`), open metrics.jsonl (a resumed run's kept up to its
    checkpoint) and say what is trained."""
    write_run_records(run_dir, config.to_dict(), record)
    metrics_log = MetricsLog(run_dir, state.step if resumed else None, log)
    log(
        f"{record['samples']} samples, {record['steps_per_epoch']} steps/epoch × {config.optim.epochs} epochs "
        f"(batch {config.optim.batch_size} × {record['world_size']} rank(s)) on {record['device']}, "
        f"amp {record['amp']}" + (f"; resuming at step {state.step} (epoch {state.epoch})" if resumed else "")
    )
    return metrics_log


def _beside_bars(log: Callable[[str], None]) -> Callable[[str], None]:
    """`log`, with the progress bars cleared before each line and redrawn after it: a line printed while
    the bar is drawn (validation, warnings) would otherwise continue the bar's line."""

    def write(line: str) -> None:
        with tqdm.external_write_mode():
            log(line)

    return write


@dataclass
class Session:
    """Everything the loop reads besides the batch: built once by `start_session`, used by the loop's steps."""

    config: TrainConfig
    placement: Placement
    run_dir: Path
    state: ckpt.TrainState
    objective: SelfSupervisedObjective
    forward: nn.Module  # the objective, wrapped in DDP and/or compiled as configured
    loader: torch.utils.data.DataLoader
    val_dataset: ShardDataset | None
    meter: StepMeter
    collapse: CollapseDetector
    metrics_log: MetricsLog | None  # rank 0 only
    bar: tqdm
    checkpoint_extras: dict[str, Any]  # provenance saved with every checkpoint
    total_steps: int
    epoch_steps: int  # what --epochs alone gives; len(loader) shrinks in a resumed epoch's skip
    log: Callable[[str], None]
    start_time: float = field(default_factory=time.monotonic)
    interval_start: float = field(default_factory=time.perf_counter)
    interval_samples: int = 0
    last_metrics: dict[str, float] = field(default_factory=dict)
    validated_step: int | None = None  # a stop right after a scheduled validation does not repeat it

    @property
    def last_path(self) -> Path:
        return ckpt.run_checkpoint_path(self.run_dir)


def start_session(
    config: TrainConfig,
    run_dir: Path,
    resume: RunCheckpoint | None,
    progress: bool,
    log: Callable[[str], None],
) -> Session:
    """Check the run folder, build networks, data, optimiser and loader, restore a resumed run, write its records."""
    placement = setup_placement(config.runtime.device, config.runtime.amp)
    if resume is None:
        check_new_run_folder(run_dir, config)
    else:
        check_steps_left(resume, config.optim, config.runtime)
    torch.manual_seed(config.runtime.seed)
    objective, init_record = build_objective(config.model, config.loss, config.runtime, placement, resume)
    data = open_data(config.data, config.runtime.seed, placement)
    if resume is not None:
        check_same_data(resume, data.train.provenance)
    if placement.is_main:
        remove_interrupted_writes(run_dir, log)
    state = build_train_state(objective, config.optim, placement, resume)
    forward = wrap_for_training(objective, config.runtime, placement)
    loader, total_steps = make_train_loader(data.train, config.optim, config.runtime, placement)
    metrics_log = None
    if placement.is_main:
        record = run_record(placement, data.train, loader, total_steps, init_record)
        metrics_log = start_records(run_dir, config, record, state, resume is not None, log)
    bar = tqdm(
        total=total_steps,
        initial=state.step,
        unit="step",
        disable=not (progress and placement.is_main),
        dynamic_ncols=True,
        desc="indoor-train",
    )
    return Session(
        config=config,
        placement=placement,
        run_dir=run_dir,
        state=state,
        objective=objective,
        forward=forward,
        loader=loader,
        val_dataset=data.val,
        meter=StepMeter(placement.device, config.runtime.max_nonfinite, state.nonfinite_skipped),
        collapse=CollapseDetector(config.model.residual_blocks + 1),
        metrics_log=metrics_log,
        bar=bar,
        checkpoint_extras={
            "dataset_sha256": [p["dataset_sha256"] for p in data.train.provenance],
            "init_from": init_record,
        },
        total_steps=total_steps,
        epoch_steps=config.optim.epochs * len(loader),
        log=_beside_bars(log),
    )
