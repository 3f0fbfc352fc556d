"""`indoor-train`: the training loop — shards → loader → objective → Adam → checkpoint → validation.

`train` reads top to bottom: `start_session` (run folder, shards, networks, optimiser, the resumed
`TrainState`, each built by one function of `training/setup.py`), then for each batch `train_step`
(forward → loss → scaled backward → clip → step → update → zero_grad) and `Session.on_step_end`
(count, log, checkpoint, validate, decide to stop), and `Session.on_epoch_end`. On CUDA with mixed
precision and channels_last where a GPU exists, on the CPU otherwise, and on several GPUs or
machines under torchrun (DDP; rank 0 alone logs and writes checkpoints). The step never waits for
the device: loss sums and the non-finite guard stay there (`training/meter.py`) and are read on
logging steps.
"""

from __future__ import annotations

import math
import os
import signal
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor, nn
from tqdm import tqdm

from indoordepth.config import TrainConfig
from indoordepth.errors import TrainingError
from indoordepth.run import checkpoint as ckpt
from indoordepth.run.folder import (
    MetricsLog,
    check_new_run_folder,
    remove_interrupted_writes,
    run_folder_lock,
    write_run_records,
)
from indoordepth.run.resume import RunCheckpoint, check_same_data, check_steps_left
from indoordepth.training.batch import TrainBatch, prepare_batch
from indoordepth.training.dataset import ShardDataset, loader_sampler
from indoordepth.training.health import CollapseDetector
from indoordepth.training.meter import StepMeter
from indoordepth.training.objective import SelfSupervisedObjective
from indoordepth.training.runtime import Placement, setup_placement
from indoordepth.training.schedule import learning_rate
from indoordepth.training.setup import (
    build_objective,
    build_train_state,
    make_train_loader,
    open_data,
    wrap_for_training,
)
from indoordepth.training.validation import validation_metrics

__all__ = ["TrainSummary", "TrainingError", "distributed_cleanup", "train", "train_step"]


class StopFlag:
    """Set by SIGINT/SIGTERM: the loop writes a checkpoint and exits at the next step boundary."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopFlag:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.signal = signum

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _all_ranks_agree(flag: bool, placement: Placement, any_: bool) -> bool:
    """Combine a per-rank flag over ranks (logical or / and), so every rank takes the same branch."""
    if not placement.distributed:
        return flag
    value = torch.tensor([1.0 if flag else 0.0], device=placement.device)
    dist.all_reduce(value, op=dist.ReduceOp.MAX if any_ else dist.ReduceOp.MIN)
    return bool(value.item() > 0.5)


def train_step(
    forward: nn.Module,
    batch: TrainBatch,
    state: ckpt.TrainState,
    meter: StepMeter,
    grad_clip: float | None,
    placement: Placement,
    log_step: bool,
) -> None:
    """One optimiser step without a host sync: forward → loss → scaled backward → clip → step → zero_grad.

    A step whose loss is not finite, on any rank (`meter.skip_flag`), changes no weight and no
    optimiser state. On the CPU it runs no backward at all (`skip_on_host`). On CUDA, where reading
    the flag would wait for the GPU, its loss is multiplied by NaN, so its gradients are not finite
    either, and the grad scaler's step (which hands Adam its device-side flag) skips it. The
    logged-only terms are computed on logging steps.
    """
    with torch.autocast(placement.device.type, dtype=placement.amp_dtype, enabled=placement.amp_dtype is not None):
        result = forward(batch, weightless_terms=log_step)
    skip = meter.skip_flag(result.total, placement.distributed)
    meter.add({"loss": result.total, **result.terms, **result.health})
    if skip_on_host(skip, placement):
        return
    state.scaler.scale(result.total * torch.where(skip > 0, math.nan, 1.0)).backward()
    if grad_clip is not None:
        state.scaler.unscale_(state.optimizer)
        nn.utils.clip_grad_norm_([*state.depth_net.parameters(), *state.pose_net.parameters()], grad_clip)
    state.scaler.step(state.optimizer)
    state.scaler.update()
    state.optimizer.zero_grad(set_to_none=True)


def skip_on_host(skip: Tensor, placement: Placement) -> bool:
    """Whether a CPU step is skipped before its backward: there the flag is already in host memory
    (no device to wait for), and a backward through non-finite values is never run."""
    return placement.device.type == "cpu" and bool(skip)


@dataclass
class TrainSummary:
    run_dir: Path
    step: int
    epoch: int
    stopped_by: str  # "completed" | "max_steps" | "time_limit" | "signal"
    nonfinite_skipped: int
    last_metrics: dict[str, float]


@dataclass
class Session:
    """Everything the loop reads besides the batch: built once by `start_session`, used by `on_step_end`."""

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

    def is_log_step(self) -> bool:
        """Whether the step about to run is read back: the first, every `log_every`-th and the last one."""
        step = self.state.step + 1
        return step == 1 or step % self.config.runtime.log_every == 0 or step == self.total_steps

    def set_learning_rate(self) -> None:
        """The schedule's rate for the step about to run (`training/schedule.py`)."""
        lr = learning_rate(self.config.optim, self.state.step, self.state.epoch, self.total_steps)
        for group in self.state.optimizer.param_groups:
            group["lr"] = lr * group.get("lr_scale", 1.0)

    def save_checkpoint(self) -> None:
        if self.placement.is_main:
            self.state.nonfinite_skipped = int(self.meter.skipped)
            ckpt.save_training(self.last_path, self.state, self.config, self.checkpoint_extras)

    def run_validation(self) -> dict[str, float]:
        """Validate the depth net now (rank 0, once per step) and log the result."""
        step = self.state.step
        if self.val_dataset is None or not self.placement.is_main or step == self.validated_step:
            return {}
        self.validated_step = step
        config = self.config
        try:
            results = validation_metrics(
                self.objective.depth_net,
                self.val_dataset,
                (config.data.image_width, config.data.image_height),
                config.runtime.val_samples,
                config.optim.batch_size,
                self.placement,
                self.run_dir / "val" / f"step_{step:07d}.png",
            )
        except TrainingError as err:
            saved = f"; the last checkpoint is {self.last_path}" if self.last_path.exists() else ""
            raise TrainingError(f"validation at step {step}: {err}{saved}") from None
        if results:
            assert self.metrics_log is not None  # run_validation returns results on rank 0 only
            self.metrics_log.write({"step": step, "epoch": self.state.epoch, **results})
            self.log(
                f"validation at step {step}: AbsRel {results['val_abs_rel']:.3f}, δ1 {results['val_a1']:.3f} "
                f"({results['val_images']} images)"
            )
        return results

    def write_log(self) -> None:
        """Read the meter (the one host sync), stop on a tripped guard, write metrics.jsonl and the bar."""
        reading = self.meter.read()
        state, runtime = self.state, self.config.runtime
        if reading.tripped:
            self.save_checkpoint()
            raise TrainingError(
                f"{runtime.max_nonfinite} consecutive non-finite losses by step {state.step}; "
                f"the last good state is in {self.last_path}"
            )
        for line in self.collapse.check(state.step, reading.means):
            if runtime.on_collapse == "stop":
                self.save_checkpoint()
                raise TrainingError(f"{line} (stopped by --on-collapse stop; the state is in {self.last_path})")
            if self.placement.is_main:
                self.log(f"warning: {line}")
        if not self.placement.is_main:
            return
        elapsed = time.perf_counter() - self.interval_start
        self.last_metrics = reading.means
        record = {
            "step": state.step,
            "epoch": state.epoch,
            "lr": state.optimizer.param_groups[0]["lr"],
            **reading.means,
            "samples_per_s": self.interval_samples / max(elapsed, 1e-9),
            "nonfinite_skipped": reading.nonfinite_skipped,
        }
        assert self.metrics_log is not None  # rank 0 (the others returned above)
        self.metrics_log.write(record)
        self.bar.set_postfix(
            loss=f"{reading.means.get('loss', math.nan):.4f}",
            depth=f"{reading.means.get('depth_median', math.nan):.3g}",
            samples_s=f"{record['samples_per_s']:.1f}",
            refresh=False,
        )
        self.interval_samples, self.interval_start = 0, time.perf_counter()

    def on_step_end(self, log_step: bool, batch_size: int, stop: StopFlag) -> str | None:
        """Count the step, then log / checkpoint / validate as scheduled; the reason to stop, if any."""
        state, runtime, placement = self.state, self.config.runtime, self.placement
        state.step += 1
        state.batches_done += 1
        self.interval_samples += batch_size * placement.world_size
        self.bar.update(1)
        if log_step:
            self.write_log()
        if state.step % runtime.checkpoint_every == 0:
            self.save_checkpoint()
            if runtime.keep_checkpoints and placement.is_main:
                ckpt.keep_copy(self.last_path, state.step)
        if runtime.val_every and state.step % runtime.val_every == 0:
            self.run_validation()
        # Under DDP the ranks agree on stopping at logging steps only (an all-reduce each).
        if log_step or not placement.distributed:
            if _all_ranks_agree(stop.signal is not None, placement, any_=True):
                return "signal"
            out_of_time = runtime.time_limit is not None and time.monotonic() - self.start_time > runtime.time_limit
            if _all_ranks_agree(out_of_time, placement, any_=True):
                return "time_limit"
        if self.total_steps <= state.step < self.epoch_steps:
            return "max_steps"
        return None

    def on_epoch_end(self) -> None:
        """Next epoch: checkpoint, validate unless validation is by steps."""
        self.state.epoch, self.state.batches_done = self.state.epoch + 1, 0
        self.save_checkpoint()
        if not self.config.runtime.val_every:
            self.run_validation()


def train(
    config: TrainConfig,
    run_dir: Path,
    resume: RunCheckpoint | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> TrainSummary:
    """Train (or resume) a run in `run_dir`; returns when done, at a limit, or after a signal.

    resume: continue from the run's last checkpoint, read and checked against the run and `config`
    by `run/resume.py` (`resume_config` for the command line, `resume_checkpoint` for a whole config);
    it must leave a step to train (a ConfigError otherwise) and the shards must be the ones it trained
    on (a TrainingError otherwise).
    """
    run_dir = Path(run_dir)
    # Rank 0 alone holds the lock under torchrun: every rank trains into this one folder.
    with run_folder_lock(run_dir) if int(os.environ.get("RANK", "0")) == 0 else nullcontext():
        session = start_session(config, run_dir, resume, progress, log)
        stopped_by = _train_loop(session)
    return _summary(session, stopped_by or "completed")


def _train_loop(session: Session) -> str | None:
    """The epochs and steps of a session; the reason it stopped before completing, if any."""
    config = session.config
    state, optim = session.state, config.optim
    stopped_by: str | None = None
    session.objective.train()
    try:
        with StopFlag() as stop:
            while state.epoch < optim.epochs and state.step < session.total_steps:
                loader_sampler(session.loader).set_epoch(state.epoch)
                loader_sampler(session.loader).skip(state.batches_done * optim.batch_size)
                for batch in session.loader:
                    log_step = session.is_log_step()
                    session.set_learning_rate()
                    batch = prepare_batch(
                        batch,
                        session.placement.device,
                        (config.data.image_width, config.data.image_height),
                        config.runtime.channels_last,
                    )
                    train_step(
                        session.forward, batch, state, session.meter, optim.grad_clip, session.placement, log_step
                    )
                    stopped_by = session.on_step_end(log_step, len(batch), stop)
                    if stopped_by is not None:
                        break
                if stopped_by is not None:
                    session.save_checkpoint()
                    break
                session.on_epoch_end()
            if stopped_by in ("max_steps", "time_limit"):
                session.run_validation()
    finally:
        session.bar.close()
        if session.metrics_log is not None:
            session.metrics_log.close()
    return stopped_by


def _summary(session: Session, stopped_by: str) -> TrainSummary:
    """Say how the run ended (rank 0) and return its summary."""
    state, runtime = session.state, session.config.runtime
    nonfinite = int(session.meter.skipped)
    if session.placement.is_main:
        message = {
            "completed": "training complete",
            "max_steps": f"stopped at --max-steps {runtime.max_steps}",
            "time_limit": f"stopped at --time-limit {runtime.time_limit:g} s" if runtime.time_limit else "",
            "signal": "interrupted",
        }[stopped_by]
        session.log(
            f"{message}: step {state.step}, epoch {state.epoch}; checkpoint {session.last_path}"
            + (f"; {nonfinite} non-finite step(s) skipped" if nonfinite else "")
        )
    return TrainSummary(session.run_dir, state.step, state.epoch, stopped_by, nonfinite, session.last_metrics)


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
        check_steps_left(resume, config)
    torch.manual_seed(config.runtime.seed)
    objective, init_record = build_objective(config, placement, resume)
    data = open_data(config, placement)
    if resume is not None:
        check_same_data(resume, data.train.provenance)
    if placement.is_main:
        remove_interrupted_writes(run_dir, log)
    state = build_train_state(objective, config, placement, resume)
    loader, total_steps = make_train_loader(data.train, config, placement)
    metrics_log = None
    if placement.is_main:
        write_run_records(
            run_dir,
            config.to_dict(),
            {
                **ckpt.provenance(),
                "shards": data.train.provenance,
                "init_from": init_record,
                "device": str(placement.device),
                "world_size": placement.world_size,
                "amp": placement.amp_name,
                "samples": len(data.train),
                "steps_per_epoch": len(loader),
                "total_steps": total_steps,
            },
        )
        metrics_log = MetricsLog(run_dir, state.step if resume is not None else None, log)
        log(
            f"{len(data.train)} samples, {len(loader)} steps/epoch × {config.optim.epochs} epochs "
            f"(batch {config.optim.batch_size} × {placement.world_size} rank(s)) on {placement.device}, "
            f"amp {placement.amp_name}"
            + (f"; resuming at step {state.step} (epoch {state.epoch})" if resume is not None else "")
        )
    bar = tqdm(
        total=total_steps,
        initial=state.step,
        unit="step",
        disable=not (progress and placement.is_main),
        dynamic_ncols=True,
        desc="indoor-train",
    )
    log = _beside_bars(log)
    return Session(
        config=config,
        placement=placement,
        run_dir=run_dir,
        state=state,
        objective=objective,
        forward=wrap_for_training(objective, config, placement),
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
        log=log,
    )


def _beside_bars(log: Callable[[str], None]) -> Callable[[str], None]:
    """`log`, with the progress bars cleared before each line and redrawn after it: a line printed while
    the bar is drawn (validation, warnings) would otherwise continue the bar's line."""

    def write(line: str) -> None:
        with tqdm.external_write_mode():
            log(line)

    return write


def distributed_cleanup() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()
