"""Training throughput: samples/s of the full training step (the real `indoor-train` loop) and of the loader alone.

Prints one JSON object with, per device (CPU; CUDA when present) and precision (CUDA: AMP bf16 and
off), the mean samples/s of the training loop over the timed steps (from the run's metrics.jsonl:
data loading, forward, backward, Adam step), and the loader's samples/s with the same workers.
Shards are built in a temporary folder from the real frames in tests/data. The paper's figure is
≈ 43 samples/s on one 2080Ti; the goal on one H100 is ≥ 500 samples/s with the loader never the
bottleneck. Run: `.venv/bin/python benchmarks/train_throughput.py [--cpu-batch 2] [--cuda-batch 16]`.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import sys
import tempfile
import time
from pathlib import Path

import torch
from loader_throughput import build_shards

from indoordepth.config import TrainConfig
from indoordepth.training.dataset import ShardDataset, make_loader
from indoordepth.training.trainer import train


def loader_rate(shards: Path, batch: int, workers: int, batches: int) -> float:
    dataset = ShardDataset([shards], seed=0, verify=False)
    loader = make_loader(dataset, batch, shuffle=True, num_workers=workers, seed=0, drop_last=True)
    seen, start, epoch = 0, None, 0
    while seen < (batches + 2) * batch:
        loader.sampler.set_epoch(epoch)
        for b in loader:
            if start is None and seen >= 2 * batch:  # after warm-up (worker start)
                start, counted = time.perf_counter(), 0
            seen += len(b)
            if start is not None:
                counted += len(b)
            if seen >= (batches + 2) * batch:
                break
        epoch += 1
    return counted / (time.perf_counter() - start)


def train_rate(
    shards: Path, device: str, amp: str, batch: int, steps: int, warmup: int, workers: int, residual_blocks: int
) -> dict:
    with tempfile.TemporaryDirectory() as run:
        config = TrainConfig.of(
            shards=(str(shards),),
            device=device,
            amp=amp,
            batch_size=batch,
            workers=workers,
            max_steps=warmup + steps,
            log_every=1,
            verify_shards=False,
            residual_blocks=residual_blocks,
            checkpoint_every=10**9,
        )
        start = time.perf_counter()
        train(config, Path(run), progress=False, log=lambda _: None)
        wall = time.perf_counter() - start
        lines = [json.loads(line) for line in (Path(run) / "metrics.jsonl").read_text().splitlines()]
    timed = [row["samples_per_s"] for row in lines if "loss" in row][warmup:]
    peak = torch.cuda.max_memory_allocated() / 2**20 if device.startswith("cuda") else None
    return {
        "device": device,
        "amp": amp,
        "batch_size": batch,
        "residual_blocks": residual_blocks,
        "timed_steps": len(timed),
        "samples_per_s": sum(timed) / len(timed),
        "wall_s_including_setup": wall,
        "peak_cuda_memory_mib": peak,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--cpu-batch", type=int, default=2, help="batch size on the CPU")
    parser.add_argument("--cuda-batch", type=int, default=16, help="batch size on CUDA")
    parser.add_argument("--steps", type=int, default=3, help="timed steps per configuration")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps first")
    parser.add_argument("--workers", type=int, default=min(8, os.cpu_count() or 1), help="loader workers")
    parser.add_argument("--residual-blocks", type=int, default=2)
    parser.add_argument("--skip-cpu", action="store_true", help="only CUDA (on a GPU machine)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        shards = build_shards(Path(tmp), scenes=4, frames_per_scene=40)
        runs = []
        if not args.skip_cpu:
            runs.append(
                train_rate(
                    shards, "cpu", "off", args.cpu_batch, args.steps, args.warmup, args.workers, args.residual_blocks
                )
            )
        if torch.cuda.is_available():
            for amp in ("bf16", "off"):
                torch.cuda.reset_peak_memory_stats()
                runs.append(
                    train_rate(
                        shards,
                        "cuda",
                        amp,
                        args.cuda_batch,
                        args.steps,
                        args.warmup,
                        args.workers,
                        args.residual_blocks,
                    )
                )
        loader = {
            f"batch_{b}": loader_rate(shards, b, args.workers, batches=8)
            for b in sorted({args.cpu_batch, args.cuda_batch})
        }
    print(
        json.dumps(
            {
                "benchmark": "train_throughput",
                "torch": torch.__version__,
                "cores": os.cpu_count(),
                "cuda_device": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
                "cpu": platform.processor() or platform.machine(),
                "workers": args.workers,
                "train": runs,
                "loader_samples_per_s": loader,
                "paper_samples_per_s_2080ti": 43,
                "goal_samples_per_s_h100": 500,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    # Stopped by SIGTERM (timeout, a cancelled job), exit as Ctrl-C would: the `with` blocks remove the scratch.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    main()
