"""`indoor-train`: the training loop — shards → loader → objective → Adam → checkpoint → validation.

One explicit step (forward → loss → scaled backward → clip → step → update → zero_grad), on
CUDA with mixed precision and channels_last where a GPU exists, on the CPU otherwise, and on
several GPUs or machines under torchrun (DDP; rank 0 alone logs and writes checkpoints). The step
(`train_step`) never waits for the device: loss sums and the non-finite guard stay there
(`training/meter.py`) and are read on logging steps.
"""

from __future__ import annotations

import json
import math
import os
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from tqdm import tqdm

from indoordepth.evaluate.metrics import compute_depth_metrics, median_scale
from indoordepth.pipeline.manifest import load_manifest
from indoordepth.pipeline.preview import colour_depth
from indoordepth.provenance import atomic_write_bytes, atomic_write_json, remove_stale_temporaries, sha256_file
from indoordepth.training import checkpoint as ckpt
from indoordepth.training.augment import AugmentConfig
from indoordepth.training.config import TrainConfig
from indoordepth.training.dataset import IMAGE_FIELDS, ShardDataset, TrainBatch, make_loader
from indoordepth.training.meter import StepMeter
from indoordepth.training.objective import SelfSupervisedObjective, resize_batch


class TrainingError(Exception):
    """A run that cannot start or must stop (bad input, a foreign run folder, diverged losses)."""


@dataclass
class Runtime:
    device: torch.device
    amp_dtype: torch.dtype | None
    rank: int = 0
    world_size: int = 1
    distributed: bool = False

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def setup_runtime(config: TrainConfig) -> Runtime:
    """Device, precision and (under torchrun) the process group."""
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if config.device == "auto":
        device = torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    else:
        device = torch.device(config.device)
        if device.type == "cuda" and not torch.cuda.is_available():
            raise TrainingError("--device cuda asked for, but no CUDA device is available")
        if device.type == "cuda" and distributed and device.index is None:
            device = torch.device(f"cuda:{local_rank}")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if distributed and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    world_size = dist.get_world_size() if distributed else 1
    amp = config.amp
    if amp == "auto":
        amp = ("bf16" if torch.cuda.is_bf16_supported() else "fp16") if device.type == "cuda" else "off"
    amp_dtype = {"bf16": torch.bfloat16, "fp16": torch.float16, "off": None}[amp]
    if amp_dtype is torch.float16 and device.type != "cuda":
        raise TrainingError("--amp fp16 needs a CUDA device (use bf16 or off on the CPU)")
    return Runtime(device, amp_dtype, rank, world_size, distributed)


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


def _prepare(batch: TrainBatch, config: TrainConfig, runtime: Runtime) -> TrainBatch:
    batch = resize_batch(batch.to(runtime.device), config.image_width, config.image_height)
    if runtime.device.type == "cuda" and config.channels_last:
        batch = TrainBatch(**{**batch.__dict__, **{name: getattr(batch, name).contiguous(memory_format=torch.channels_last)
                                                   for name in IMAGE_FIELDS}})
    return batch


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


@torch.no_grad()
def validate(depth_net: nn.Module, dataset: ShardDataset, config: TrainConfig, runtime: Runtime,
             png: Path | None) -> dict[str, float]:
    """Depth metrics (median-scaled, valid = 0 < gt < 10 m) on the first `config.val_samples` samples, and a PNG strip."""
    depth_net.eval()
    loader = make_loader(dataset, batch_size=min(config.batch_size, 8, config.val_samples), shuffle=False, num_workers=0,
                         seed=config.seed, drop_last=False)
    loader.sampler.set_epoch(0)
    rows, strip = [], []
    for batch in loader:
        batch = _prepare(batch, config, runtime)
        with torch.autocast(runtime.device.type, dtype=runtime.amp_dtype, enabled=runtime.amp_dtype is not None):
            pred = depth_net(batch.target, torch.linalg.inv(batch.K)).depth.float()
        for i in range(len(batch)):
            gt = batch.depth[i, 0].cpu().numpy()
            p = pred[i, 0].cpu().numpy()
            valid = (gt > 0) & (gt < 10)
            if valid.sum() < 10:
                continue
            scaled = np.clip(p[valid] * median_scale(gt[valid], p[valid]), 1e-3, 10)
            rows.append(compute_depth_metrics(gt[valid], scaled))
            if len(strip) < 4:
                image = (batch.target[i].permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8)
                strip.append(np.concatenate([image, colour_depth(np.where(gt > 0, p * median_scale(gt[valid], p[valid]), 0)),
                                             colour_depth(gt)], axis=1))
        if len(rows) >= config.val_samples:
            break
    depth_net.train()
    if png is not None and strip:
        import cv2

        ok, encoded = cv2.imencode(".png", np.concatenate(strip, axis=0)[..., ::-1])
        if ok:
            atomic_write_bytes(png, encoded.tobytes())
    if not rows:
        return {}
    return {f"val_{k}": float(np.mean([r[k] for r in rows])) for k in rows[0]} | {"val_images": len(rows)}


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
    meter.add({"loss": result.total, **result.terms})
    state.optimizer.zero_grad(set_to_none=True)


@dataclass
class TrainSummary:
    run_dir: Path
    step: int
    epoch: int
    stopped_by: str  # "completed" | "max_steps" | "time_limit" | "signal"
    nonfinite_skipped: int
    last_metrics: dict[str, float]


def train(config: TrainConfig, run_dir: Path, resume: bool = False, progress: bool = True,
          log: Callable[[str], None] = print) -> TrainSummary:
    """Train (or resume) a run in `run_dir`; returns when done, at a limit, or after a signal."""
    run_dir = Path(run_dir)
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
    state = ckpt.load(last_path) if resume else None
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
    if config.encoder_weights and state is None:
        objective.load_encoder_weights(config.encoder_weights)
    # Where the weights of a fine-tuning run came from; a resumed run keeps its checkpoint's record.
    init_record = state.get("init_from") if state is not None else None
    if config.init_from and state is None:
        init_record = ckpt.init_networks(Path(config.init_from), objective.depth_net, objective.pose_net, config)
        if config.encoder_weights and "pose_net" in init_record["networks"]:
            raise TrainingError(f"--encoder-weights has no effect: {config.init_from} replaces both networks")
    objective.to(runtime.device)
    if runtime.device.type == "cuda" and config.channels_last:
        objective.to(memory_format=torch.channels_last)
    # Fused: its step reads a device flag (`found_inf`) to skip a non-finite step without a host sync.
    optimizer = torch.optim.Adam(objective.parameters(), lr=config.lr, fused=True)
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optimizer, list(config.lr_decay_epochs), config.lr_decay)
    scaler = torch.amp.GradScaler(runtime.device.type, enabled=runtime.amp_dtype is torch.float16)
    train_state = ckpt.TrainState(objective.depth_net, objective.pose_net, optimizer, scheduler, scaler)
    if state is not None:
        ckpt.load_training(state, train_state, last_path)
    epoch, batches_done, step = train_state.epoch, train_state.batches_done, train_state.step
    nonfinite_total = train_state.nonfinite_skipped
    model: nn.Module = objective
    if runtime.distributed:
        model = nn.parallel.DistributedDataParallel(
            objective, device_ids=[runtime.device.index] if runtime.device.type == "cuda" else None)
    forward = torch.compile(model) if config.compile else model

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
    if runtime.is_main:
        (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
        atomic_write_json(run_dir / "config.json", config.to_dict())
        atomic_write_json(run_dir / "run.json", {**ckpt.provenance(), "shards": provenance, "init_from": init_record,
                                                 "device": str(runtime.device), "world_size": runtime.world_size,
                                                 "amp": str(runtime.amp_dtype).replace("torch.", "") if runtime.amp_dtype else "off",
                                                 "samples": len(dataset), "steps_per_epoch": steps_per_epoch,
                                                 "total_steps": total_steps})
        metrics_log = MetricsLog(run_dir, step if state is not None else None)
        log(f"{len(dataset)} samples, {steps_per_epoch} steps/epoch × {config.epochs} epochs "
            f"(batch {config.batch_size} × {runtime.world_size} rank(s)) on {runtime.device}, "
            f"amp {str(runtime.amp_dtype).replace('torch.', '') if runtime.amp_dtype else 'off'}"
            + (f"; resuming at step {step} (epoch {epoch})" if state is not None else ""))

    def save_checkpoint(at_epoch: int, at_batches: int) -> None:
        if not runtime.is_main:
            return
        train_state.epoch, train_state.batches_done, train_state.step = at_epoch, at_batches, step
        train_state.nonfinite_skipped = int(meter.skipped)
        ckpt.save_training(last_path, train_state, config,
                           {"dataset_sha256": [p["dataset_sha256"] for p in provenance], "init_from": init_record})

    def run_validation() -> dict[str, float]:
        if val_dataset is None or not runtime.is_main:
            return {}
        results = validate(objective.depth_net, val_dataset, config, runtime, run_dir / "val" / f"step_{step:07d}.png")
        if results:
            metrics_log.write({"step": step, "epoch": epoch, **results})
            log(f"validation at step {step}: AbsRel {results['val_abs_rel']:.3f}, δ1 {results['val_a1']:.3f} "
                f"({results['val_images']} images)")
        return results

    start_time = time.monotonic()
    stopped_by = "completed"
    meter = StepMeter(runtime.device, config.max_nonfinite, nonfinite_total)
    interval_start, interval_samples = time.perf_counter(), 0
    last_metrics: dict[str, float] = {}
    bar = tqdm(total=total_steps, initial=step, unit="step", disable=not (progress and runtime.is_main),
               dynamic_ncols=True, desc="indoor-train")
    objective.train()
    try:
        with StopFlag() as stop:
            while epoch < config.epochs and step < total_steps and stopped_by == "completed":
                loader.sampler.set_epoch(epoch)
                loader.sampler.skip(batches_done * config.batch_size)
                for batch in loader:
                    # Values are read back from the device on logging steps only.
                    log_step = (step + 1) % config.log_every == 0 or step + 1 == total_steps
                    batch = _prepare(batch, config, runtime)
                    train_step(forward, batch, train_state, meter, config, runtime, log_step)
                    batches_done += 1
                    step += 1
                    interval_samples += len(batch) * runtime.world_size
                    bar.update(1)
                    if log_step:
                        reading = meter.read()
                        if reading.tripped:
                            save_checkpoint(epoch, batches_done)
                            raise TrainingError(f"{config.max_nonfinite} consecutive non-finite losses by step {step}; "
                                                f"the last good state is in {last_path}")
                    if runtime.is_main and log_step:
                        elapsed = time.perf_counter() - interval_start
                        last_metrics = reading.means
                        record = {"step": step, "epoch": epoch, "lr": optimizer.param_groups[0]["lr"],
                                  **last_metrics, "samples_per_s": interval_samples / max(elapsed, 1e-9),
                                  "nonfinite_skipped": reading.nonfinite_skipped}
                        metrics_log.write(record)
                        bar.set_postfix(loss=f"{last_metrics.get('loss', math.nan):.4f}",
                                        samples_s=f"{record['samples_per_s']:.1f}", refresh=False)
                        interval_samples, interval_start = 0, time.perf_counter()
                    if step % config.checkpoint_every == 0:
                        save_checkpoint(epoch, batches_done)
                    if config.val_every and step % config.val_every == 0:
                        run_validation()
                    out_of_time = config.time_limit is not None and time.monotonic() - start_time > config.time_limit
                    # Under DDP the ranks agree on stopping at logging steps only (an all-reduce each).
                    may_stop = log_step or not runtime.distributed
                    if may_stop and _all_ranks_agree(stop.signal is not None, runtime, any_=True):
                        stopped_by = "signal"
                    elif may_stop and _all_ranks_agree(out_of_time, runtime, any_=True):
                        stopped_by = "time_limit"
                    elif step >= total_steps and step < config.epochs * steps_per_epoch:
                        stopped_by = "max_steps"
                    if stopped_by != "completed":
                        break
                if stopped_by != "completed":
                    save_checkpoint(epoch, batches_done)
                    break
                epoch, batches_done = epoch + 1, 0
                scheduler.step()
                save_checkpoint(epoch, batches_done)
                if not config.val_every:
                    run_validation()
            if stopped_by in ("max_steps", "time_limit"):
                run_validation()
    finally:
        bar.close()
        if metrics_log is not None:
            metrics_log.close()
    nonfinite_total = int(meter.skipped)
    if runtime.is_main:
        message = {"completed": "training complete", "max_steps": f"stopped at --max-steps {config.max_steps}",
                   "time_limit": f"stopped at --time-limit {config.time_limit:g} s" if config.time_limit else "",
                   "signal": "interrupted"}[stopped_by]
        log(f"{message}: step {step}, epoch {epoch}; checkpoint {last_path}"
            + (f"; {nonfinite_total} non-finite step(s) skipped" if nonfinite_total else ""))
    return TrainSummary(run_dir, step, epoch, stopped_by, nonfinite_total, last_metrics)


def distributed_cleanup() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()

