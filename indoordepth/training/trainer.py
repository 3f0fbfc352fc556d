"""`indoor-train`: the training loop — shards → loader → objective → Adam → checkpoint → validation.

`train` reads top to bottom: `setup_run` (run folder, shards, networks, optimiser, the resumed
`TrainState`), then for each batch `train_step` (forward → loss → scaled backward → clip → step →
update → zero_grad) and `Run.on_step_end` (count, log, checkpoint, validate, decide to stop), and
`Run.on_epoch_end`. On CUDA with mixed precision and channels_last where a GPU exists, on the CPU
otherwise, and on several GPUs or machines under torchrun (DDP; rank 0 alone logs and writes
checkpoints). The step never waits for the device: loss sums and the non-finite guard stay there
(`training/meter.py`) and are read on logging steps.
"""

from __future__ import annotations

import json
import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.distributed as dist
from torch import nn
from tqdm import tqdm

from indoordepth.model.losses import photometric_error
from indoordepth.pipeline.manifest import load_manifest
from indoordepth.provenance import atomic_write_bytes, atomic_write_json, remove_stale_temporaries, sha256_file
from indoordepth.training import checkpoint as ckpt
from indoordepth.training.augment import AugmentConfig
from indoordepth.training.config import TrainConfig
from indoordepth.training.dataset import ShardDataset, TrainBatch, make_loader
from indoordepth.training.health import CollapseDetector
from indoordepth.training.meter import StepMeter
from indoordepth.training.objective import SelfSupervisedObjective
from indoordepth.training.runtime import Runtime, TrainingError, prepare_batch, setup_runtime
from indoordepth.training.schedule import learning_rate
from indoordepth.training.validation import validate

__all__ = ["TrainSummary", "TrainingError", "distributed_cleanup", "train", "train_step"]


class StopFlag:
    """Set by SIGINT/SIGTERM: the loop writes a checkpoint and exits at the next step boundary."""

    def __init__(self) -> None:
        self.signal: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> "StopFlag":
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.signal = signum

    def __exit__(self, *exc: Any) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def _all_ranks_agree(flag: bool, runtime: Runtime, any_: bool) -> bool:
    """Combine a per-rank flag over ranks (logical or / and), so every rank takes the same branch."""
    if not runtime.distributed:
        return flag
    value = torch.tensor([1.0 if flag else 0.0], device=runtime.device)
    dist.all_reduce(value, op=dist.ReduceOp.MAX if any_ else dist.ReduceOp.MIN)
    return bool(value.item() > 0.5)


def _dataset_provenance(folders: tuple[str, ...]) -> list[dict[str, str]]:
    out = []
    for folder in folders:
        manifest = load_manifest(Path(folder))
        out.append({"folder": str(Path(folder).resolve()), "dataset_sha256": manifest["dataset_sha256"],
                    "manifest_sha256": sha256_file(Path(folder) / "manifest.json")})
    return out


def _check_same_data(run_dir: Path, folders: tuple[str, ...]) -> None:
    """Refuse to resume on shards whose dataset_sha256 is not the one recorded in RUN/run.json."""
    path = run_dir / "run.json"
    try:
        recorded = [entry["dataset_sha256"] for entry in json.loads(path.read_text())["shards"]]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise TrainingError(f"{path}: unreadable ({type(err).__name__}: {err}), so the shards cannot be checked "
                            "against the ones the run was trained on") from err
    for k, folder in enumerate(folders):
        now = load_manifest(Path(folder))["dataset_sha256"]
        then = recorded[k] if k < len(recorded) else None
        if now != then:
            raise TrainingError(f"cannot resume {run_dir}: the shards in {folder} have dataset_sha256 {now[:12]}…, "
                                f"the run was trained on {str(then)[:12]}… ({path}); rebuild the run's shards or "
                                "start a new run")


class MetricsLog:
    """RUN/metrics.jsonl (one JSON line per logging step) and TensorBoard events when installed."""

    def __init__(self, run_dir: Path, resume_step: int | None) -> None:
        self.path = run_dir / "metrics.jsonl"
        if resume_step is not None and self.path.exists():
            # Lines written after the checkpoint by the interrupted run are replaced by the resumed one.
            kept = [line for line in self.path.read_text().splitlines()
                    if line.strip() and json.loads(line).get("step", 0) <= resume_step]
            atomic_write_bytes(self.path, "".join(line + "\n" for line in kept).encode())
        self._file = open(self.path, "a")
        try:
            from torch.utils.tensorboard import SummaryWriter

            self._tensorboard = SummaryWriter(str(run_dir / "tensorboard"))
        except ImportError:  # tensorboard is an optional extra
            self._tensorboard = None

    def write(self, record: dict[str, Any]) -> None:
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        if self._tensorboard is not None:
            for key, value in record.items():
                if isinstance(value, (int, float)) and key not in ("step", "epoch"):
                    self._tensorboard.add_scalar(key, value, record["step"])

    def close(self) -> None:
        self._file.close()
        if self._tensorboard is not None:
            self._tensorboard.close()


def train_step(forward: nn.Module, batch: TrainBatch, state: ckpt.TrainState, meter: StepMeter,
               config: TrainConfig, runtime: Runtime, log_step: bool) -> None:
    """One optimiser step without a host sync: forward → loss → scaled backward → clip → step → zero_grad.

    A step whose loss is not finite (`meter.skip_flag`) changes no weight and no optimiser state.
    The logged-only terms are computed on logging steps.
    """
    with torch.autocast(runtime.device.type, dtype=runtime.amp_dtype, enabled=runtime.amp_dtype is not None):
        result = forward(batch, weightless_terms=log_step)
    skip = meter.skip_flag(result.total, runtime.distributed)
    # Multiplying by NaN on a skipped step makes the fp16 grad scaler see it skipped too.
    state.scaler.scale(result.total * torch.where(skip > 0, math.nan, 1.0)).backward()
    if config.grad_clip is not None:
        state.scaler.unscale_(state.optimizer)
        nn.utils.clip_grad_norm_([*state.depth_net.parameters(), *state.pose_net.parameters()], config.grad_clip)
    state.optimizer.found_inf = skip  # read by the fused Adam step; the fp16 scaler sets its own
    state.scaler.step(state.optimizer)
    state.scaler.update()
    meter.add({"loss": result.total, **result.terms, **result.health})
    state.optimizer.zero_grad(set_to_none=True)


@dataclass
class TrainSummary:
    run_dir: Path
    step: int
    epoch: int
    stopped_by: str  # "completed" | "max_steps" | "time_limit" | "signal"
    nonfinite_skipped: int
    last_metrics: dict[str, float]


@dataclass
class Run:
    """Everything the loop reads besides the batch: set up once by `setup_run`, used by `on_step_end`."""

    config: TrainConfig
    runtime: Runtime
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
    log: Callable[[str], None]
    start_time: float = field(default_factory=time.monotonic)
    interval_start: float = field(default_factory=time.perf_counter)
    interval_samples: int = 0
    last_metrics: dict[str, float] = field(default_factory=dict)
    validated_step: int | None = None  # a stop right after a scheduled validation does not repeat it

    @property
    def last_path(self) -> Path:
        return ckpt.run_checkpoint_path(self.run_dir)

    @property
    def steps_per_epoch(self) -> int:
        return len(self.loader)

    def is_log_step(self) -> bool:
        """Whether the step about to run is read back: the first, every `log_every`-th and the last one."""
        step = self.state.step + 1
        return step == 1 or step % self.config.log_every == 0 or step == self.total_steps

    def set_learning_rate(self) -> None:
        """The schedule's rate for the step about to run (`training/schedule.py`)."""
        lr = learning_rate(self.config, self.state.step, self.state.epoch, self.total_steps)
        for group in self.state.optimizer.param_groups:
            group["lr"] = lr

    def save_checkpoint(self) -> None:
        if self.runtime.is_main:
            self.state.nonfinite_skipped = int(self.meter.skipped)
            ckpt.save_training(self.last_path, self.state, self.config, self.checkpoint_extras)

    def validate(self) -> dict[str, float]:
        step = self.state.step
        if self.val_dataset is None or not self.runtime.is_main or step == self.validated_step:
            return {}
        self.validated_step = step
        results = validate(self.objective.depth_net, self.val_dataset, self.config, self.runtime,
                           self.run_dir / "val" / f"step_{step:07d}.png")
        if results:
            self.metrics_log.write({"step": step, "epoch": self.state.epoch, **results})
            self.log(f"validation at step {step}: AbsRel {results['val_abs_rel']:.3f}, δ1 {results['val_a1']:.3f} "
                     f"({results['val_images']} images)")
        return results

    def write_log(self) -> None:
        """Read the meter (the one host sync), stop on a tripped guard, write metrics.jsonl and the bar."""
        reading = self.meter.read()
        state, config = self.state, self.config
        if reading.tripped:
            self.save_checkpoint()
            raise TrainingError(f"{config.max_nonfinite} consecutive non-finite losses by step {state.step}; "
                                f"the last good state is in {self.last_path}")
        for line in self.collapse.check(state.step, reading.means):
            if config.on_collapse == "stop":
                self.save_checkpoint()
                raise TrainingError(f"{line} (stopped by --on-collapse stop; the state is in {self.last_path})")
            if self.runtime.is_main:
                self.log(f"warning: {line}")
        if not self.runtime.is_main:
            return
        elapsed = time.perf_counter() - self.interval_start
        self.last_metrics = reading.means
        record = {"step": state.step, "epoch": state.epoch, "lr": state.optimizer.param_groups[0]["lr"],
                  **reading.means, "samples_per_s": self.interval_samples / max(elapsed, 1e-9),
                  "nonfinite_skipped": reading.nonfinite_skipped}
        self.metrics_log.write(record)
        self.bar.set_postfix(loss=f"{reading.means.get('loss', math.nan):.4f}",
                             depth=f"{reading.means.get('depth_median', math.nan):.3g}",
                             samples_s=f"{record['samples_per_s']:.1f}", refresh=False)
        self.interval_samples, self.interval_start = 0, time.perf_counter()

    def on_step_end(self, log_step: bool, batch_size: int, stop: StopFlag) -> str | None:
        """Count the step, then log / checkpoint / validate as scheduled; the reason to stop, if any."""
        state, config, runtime = self.state, self.config, self.runtime
        state.step += 1
        state.batches_done += 1
        self.interval_samples += batch_size * runtime.world_size
        self.bar.update(1)
        if log_step:
            self.write_log()
        if state.step % config.checkpoint_every == 0:
            self.save_checkpoint()
        if config.val_every and state.step % config.val_every == 0:
            self.validate()
        # Under DDP the ranks agree on stopping at logging steps only (an all-reduce each).
        if log_step or not runtime.distributed:
            if _all_ranks_agree(stop.signal is not None, runtime, any_=True):
                return "signal"
            out_of_time = config.time_limit is not None and time.monotonic() - self.start_time > config.time_limit
            if _all_ranks_agree(out_of_time, runtime, any_=True):
                return "time_limit"
        if self.total_steps <= state.step < config.epochs * self.steps_per_epoch:
            return "max_steps"
        return None

    def on_epoch_end(self) -> None:
        """Next epoch: decay the learning rate, checkpoint, validate unless validation is by steps."""
        self.state.epoch, self.state.batches_done = self.state.epoch + 1, 0
        self.save_checkpoint()
        if not self.config.val_every:
            self.validate()


def train(config: TrainConfig, run_dir: Path, resume: bool = False, progress: bool = True,
          log: Callable[[str], None] = print) -> TrainSummary:
    """Train (or resume) a run in `run_dir`; returns when done, at a limit, or after a signal."""
    run = setup_run(config, Path(run_dir), resume, progress, log)
    state = run.state
    stopped_by: str | None = None
    run.objective.train()
    try:
        with StopFlag() as stop:
            while state.epoch < config.epochs and state.step < run.total_steps:
                run.loader.sampler.set_epoch(state.epoch)
                run.loader.sampler.skip(state.batches_done * config.batch_size)
                for batch in run.loader:
                    log_step = run.is_log_step()
                    run.set_learning_rate()
                    train_step(run.forward, prepare_batch(batch, config, run.runtime), state, run.meter, config,
                               run.runtime, log_step)
                    stopped_by = run.on_step_end(log_step, len(batch), stop)
                    if stopped_by is not None:
                        break
                if stopped_by is not None:
                    run.save_checkpoint()
                    break
                run.on_epoch_end()
            if stopped_by in ("max_steps", "time_limit"):
                run.validate()
    finally:
        run.bar.close()
        if run.metrics_log is not None:
            run.metrics_log.close()
    stopped_by = stopped_by or "completed"
    nonfinite = int(run.meter.skipped)
    if run.runtime.is_main:
        message = {"completed": "training complete", "max_steps": f"stopped at --max-steps {config.max_steps}",
                   "time_limit": f"stopped at --time-limit {config.time_limit:g} s" if config.time_limit else "",
                   "signal": "interrupted"}[stopped_by]
        log(f"{message}: step {state.step}, epoch {state.epoch}; checkpoint {run.last_path}"
            + (f"; {nonfinite} non-finite step(s) skipped" if nonfinite else ""))
    return TrainSummary(run.run_dir, state.step, state.epoch, stopped_by, nonfinite, run.last_metrics)


def setup_run(config: TrainConfig, run_dir: Path, resume: bool, progress: bool, log: Callable[[str], None]) -> Run:
    """Check the run folder, open the shards, build networks, optimiser and loader, resume the TrainState."""
    runtime = setup_runtime(config)
    last_path = ckpt.run_checkpoint_path(run_dir)
    if not config.shards:
        raise TrainingError("no shard folder given (indoor-train SHARD_DIR ...)")
    if run_dir.exists() and not run_dir.is_dir():
        raise TrainingError(f"{run_dir}: the run folder (--run) is a file")
    if not resume and last_path.exists():
        raise TrainingError(f"{run_dir} already holds a run; resume it with --resume {run_dir} or choose another --run")
    if config.encoder_weights and not resume and not Path(config.encoder_weights).is_file():
        raise TrainingError(f"{config.encoder_weights}: --encoder-weights file not found")
    checkpoint = ckpt.load(last_path) if resume else None
    if resume:
        _check_same_data(run_dir, config.shards)
    if runtime.is_main:  # what writes killed midway (kill -9, power loss) left behind
        for path in (last_path, run_dir / "config.json", run_dir / "run.json", run_dir / "metrics.jsonl"):
            for stale in remove_stale_temporaries(path):
                log(f"removed {stale}, left by an interrupted write")

    torch.manual_seed(config.seed)
    dataset = ShardDataset([Path(p) for p in config.shards], seed=config.seed, augment=config.augment,
                           augment_config=AugmentConfig(flip_cx=config.flip_cx),
                           num_plane_sets=config.num_plane_sets, num_line_sets=config.num_line_sets,
                           verify=config.verify_shards and runtime.is_main)  # one rank re-hashes; torchrun stops all if it fails
    val_folders = config.val_shards or (config.shards if dataset.has_depth else ())
    val_dataset = (ShardDataset([Path(p) for p in val_folders], seed=config.seed, augment=False,
                                verify=config.verify_shards and bool(config.val_shards))
                   if val_folders else None)
    if val_dataset is not None and not val_dataset.has_depth:
        raise TrainingError(f"validation shards {', '.join(val_folders)} carry no depth (build them with --with-depth)")

    objective = SelfSupervisedObjective(config)
    if config.encoder_weights and checkpoint is None:
        objective.load_encoder_weights(config.encoder_weights)
    # Where the weights of a fine-tuning run came from; a resumed run keeps its checkpoint's record.
    init_record = checkpoint.get("init_from") if checkpoint is not None else None
    if config.init_from and checkpoint is None:
        init_record = ckpt.init_networks(Path(config.init_from), objective.depth_net, objective.pose_net, config)
        if config.encoder_weights and "pose_net" in init_record["networks"]:
            raise TrainingError(f"--encoder-weights has no effect: {config.init_from} replaces both networks")
    if config.compile == "loss":  # SSIM′'s pooling and element-wise maps fused; the networks stay eager
        objective.loss.photometric_error = torch.compile(photometric_error)
    objective.to(runtime.device)
    if runtime.device.type == "cuda" and config.channels_last:
        objective.to(memory_format=torch.channels_last)
    # Fused: its step reads a device flag (`found_inf`) to skip a non-finite step without a host sync.
    optimizer = torch.optim.Adam(objective.parameters(), lr=config.lr, fused=True)
    scaler = torch.amp.GradScaler(runtime.device.type, enabled=runtime.amp_dtype is torch.float16)
    state = ckpt.TrainState(objective.depth_net, objective.pose_net, optimizer, scaler)
    if checkpoint is not None:
        ckpt.load_training(checkpoint, state, last_path)
    model: nn.Module = objective
    if runtime.distributed:
        model = nn.parallel.DistributedDataParallel(
            objective, device_ids=[runtime.device.index] if runtime.device.type == "cuda" else None)

    loader = make_loader(dataset, config.batch_size, shuffle=True, num_workers=config.workers, seed=config.seed,
                         drop_last=True, rank=runtime.rank, world_size=runtime.world_size)
    loader.sampler.set_epoch(0)
    steps_per_epoch = len(loader)
    if steps_per_epoch == 0:
        raise TrainingError(f"{len(dataset)} samples give no full batch of {config.batch_size} per rank")
    total_steps = config.epochs * steps_per_epoch
    if config.max_steps is not None:
        total_steps = min(total_steps, config.max_steps)
    provenance = _dataset_provenance(config.shards)

    metrics_log = None
    amp = str(runtime.amp_dtype).replace("torch.", "") if runtime.amp_dtype else "off"
    if runtime.is_main:
        (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        atomic_write_json(run_dir / "config.json", config.to_dict())
        atomic_write_json(run_dir / "run.json", {**ckpt.provenance(), "shards": provenance, "init_from": init_record,
                                                 "device": str(runtime.device), "world_size": runtime.world_size,
                                                 "amp": amp, "samples": len(dataset),
                                                 "steps_per_epoch": steps_per_epoch, "total_steps": total_steps})
        metrics_log = MetricsLog(run_dir, state.step if checkpoint is not None else None)
        log(f"{len(dataset)} samples, {steps_per_epoch} steps/epoch × {config.epochs} epochs "
            f"(batch {config.batch_size} × {runtime.world_size} rank(s)) on {runtime.device}, amp {amp}"
            + (f"; resuming at step {state.step} (epoch {state.epoch})" if checkpoint is not None else ""))
    bar = tqdm(total=total_steps, initial=state.step, unit="step", disable=not (progress and runtime.is_main),
               dynamic_ncols=True, desc="indoor-train")
    return Run(config=config, runtime=runtime, run_dir=run_dir, state=state, objective=objective,
               forward=torch.compile(model) if config.compile == "all" else model, loader=loader, val_dataset=val_dataset,
               meter=StepMeter(runtime.device, config.max_nonfinite, state.nonfinite_skipped),
               collapse=CollapseDetector(config.residual_blocks + 1),
               metrics_log=metrics_log, bar=bar,
               checkpoint_extras={"dataset_sha256": [p["dataset_sha256"] for p in provenance],
                                  "init_from": init_record},
               total_steps=total_steps, log=log)


def distributed_cleanup() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()

