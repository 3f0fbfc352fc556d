"""`indoor-train`: the training loop — shards → loader → objective → Adam → checkpoint → validation.

`train` reads top to bottom: `setup.start_session` (run folder, shards, networks, optimiser, the
resumed `TrainState`: the `Session`), then for each batch `train_step` (forward → loss → scaled
backward → clip → step → update → zero_grad) and `on_step_end` (count, log, checkpoint, validate,
decide to stop), and `on_epoch_end`. On CUDA with mixed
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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import Tensor, nn

from indoordepth.config import TrainConfig
from indoordepth.errors import TrainingError
from indoordepth.run import checkpoint as ckpt
from indoordepth.run.folder import run_folder_lock
from indoordepth.run.resume import RunCheckpoint
from indoordepth.training.batch import TrainBatch, prepare_batch
from indoordepth.training.dataset import loader_sampler
from indoordepth.training.meter import StepMeter
from indoordepth.training.runtime import Placement
from indoordepth.training.schedule import learning_rate
from indoordepth.training.setup import Session, start_session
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


def is_log_step(session: Session) -> bool:
    """Whether the step about to run is read back: the first, every `log_every`-th and the last one."""
    step = session.state.step + 1
    return step == 1 or step % session.config.runtime.log_every == 0 or step == session.total_steps


def set_learning_rate(session: Session) -> None:
    """The schedule's rate for the step about to run (`training/schedule.py`)."""
    lr = learning_rate(session.config.optim, session.state.step, session.state.epoch, session.total_steps)
    for group in session.state.optimizer.param_groups:
        group["lr"] = lr * group.get("lr_scale", 1.0)


def save_checkpoint(session: Session) -> None:
    """Write the run's last checkpoint (rank 0)."""
    if session.placement.is_main:
        session.state.nonfinite_skipped = int(session.meter.skipped)
        ckpt.save_training(session.last_path, session.state, session.config, session.checkpoint_extras)


def run_validation(session: Session) -> dict[str, float]:
    """Validate the depth net now (rank 0, once per step) and log the result."""
    step = session.state.step
    if session.val_dataset is None or not session.placement.is_main or step == session.validated_step:
        return {}
    session.validated_step = step
    config = session.config
    try:
        results = validation_metrics(
            session.objective.depth_net,
            session.val_dataset,
            (config.data.image_width, config.data.image_height),
            config.runtime.val_samples,
            config.optim.batch_size,
            session.placement,
            session.run_dir / "val" / f"step_{step:07d}.png",
        )
    except TrainingError as err:
        saved = f"; the last checkpoint is {session.last_path}" if session.last_path.exists() else ""
        raise TrainingError(f"validation at step {step}: {err}{saved}") from None
    if results:
        assert session.metrics_log is not None  # run_validation returns results on rank 0 only
        session.metrics_log.write({"step": step, "epoch": session.state.epoch, **results})
        session.log(
            f"validation at step {step}: AbsRel {results['val_abs_rel']:.3f}, δ1 {results['val_a1']:.3f} "
            f"({results['val_images']} images)"
        )
    return results


def write_log(session: Session) -> None:
    """Read the meter (the one host sync), stop on a tripped guard, write metrics.jsonl and the bar."""
    reading = session.meter.read()
    state, runtime = session.state, session.config.runtime
    if reading.tripped:
        save_checkpoint(session)
        raise TrainingError(
            f"{runtime.max_nonfinite} consecutive non-finite losses by step {state.step}; "
            f"the last good state is in {session.last_path}"
        )
    for line in session.collapse.check(state.step, reading.means):
        if runtime.on_collapse == "stop":
            save_checkpoint(session)
            raise TrainingError(f"{line} (stopped by --on-collapse stop; the state is in {session.last_path})")
        if session.placement.is_main:
            session.log(f"warning: {line}")
    if not session.placement.is_main:
        return
    elapsed = time.perf_counter() - session.interval_start
    session.last_metrics = reading.means
    record = {
        "step": state.step,
        "epoch": state.epoch,
        "lr": state.optimizer.param_groups[0]["lr"],
        **reading.means,
        "samples_per_s": session.interval_samples / max(elapsed, 1e-9),
        "nonfinite_skipped": reading.nonfinite_skipped,
    }
    assert session.metrics_log is not None  # rank 0 (the others returned above)
    session.metrics_log.write(record)
    session.bar.set_postfix(
        loss=f"{reading.means.get('loss', math.nan):.4f}",
        depth=f"{reading.means.get('depth_median', math.nan):.3g}",
        samples_s=f"{record['samples_per_s']:.1f}",
        refresh=False,
    )
    session.interval_samples, session.interval_start = 0, time.perf_counter()


def on_step_end(session: Session, log_step: bool, batch_size: int, stop: StopFlag) -> str | None:
    """Count the step, then log / checkpoint / validate as scheduled; the reason to stop, if any."""
    state, runtime, placement = session.state, session.config.runtime, session.placement
    state.step += 1
    state.batches_done += 1
    session.interval_samples += batch_size * placement.world_size
    session.bar.update(1)
    if log_step:
        write_log(session)
    if state.step % runtime.checkpoint_every == 0:
        save_checkpoint(session)
        if runtime.keep_checkpoints and placement.is_main:
            ckpt.keep_copy(session.last_path, state.step)
    if runtime.val_every and state.step % runtime.val_every == 0:
        run_validation(session)
    # Under DDP the ranks agree on stopping at logging steps only (an all-reduce each).
    if log_step or not placement.distributed:
        if _all_ranks_agree(stop.signal is not None, placement, any_=True):
            return "signal"
        out_of_time = runtime.time_limit is not None and time.monotonic() - session.start_time > runtime.time_limit
        if _all_ranks_agree(out_of_time, placement, any_=True):
            return "time_limit"
    if session.total_steps <= state.step < session.epoch_steps:
        return "max_steps"
    return None


def on_epoch_end(session: Session) -> None:
    """Next epoch: checkpoint, validate unless validation is by steps."""
    session.state.epoch, session.state.batches_done = session.state.epoch + 1, 0
    save_checkpoint(session)
    if not session.config.runtime.val_every:
        run_validation(session)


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
                    log_step = is_log_step(session)
                    set_learning_rate(session)
                    batch = prepare_batch(
                        batch,
                        session.placement.device,
                        (config.data.image_width, config.data.image_height),
                        config.runtime.channels_last,
                    )
                    train_step(
                        session.forward, batch, state, session.meter, optim.grad_clip, session.placement, log_step
                    )
                    stopped_by = on_step_end(session, log_step, len(batch), stop)
                    if stopped_by is not None:
                        break
                if stopped_by is not None:
                    save_checkpoint(session)
                    break
                on_epoch_end(session)
            if stopped_by in ("max_steps", "time_limit"):
                run_validation(session)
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


def distributed_cleanup() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()
