"""The demo's training step on the CPU, before and after its speed-ups, side by side in one run.

The step is the trainer's (`SelfSupervisedObjective` forward, backward, fused Adam) with the demo's
recipe (`indoordepth.demo.run.DEMO_TRAINING`: 96×64, batch 8, two residual pose blocks, compose, pose
input ÷2) on real batches of a synthetic world's shards. Variants, each in a fresh process:

  before        every convolution through oneDNN (nn.Conv2d; `SMALL_MAP_POSITIONS = 0`)
  after         tiny output maps as one matrix product (`indoordepth/model/conv.py`): the default
  compile_loss  `after` with --compile loss (the photometric error map compiled)
  compile_all   `after` with --compile all (the whole objective compiled)
  loop_before   the whole training loop (`train`: the loader with the demo's one worker, logging
                every 10 steps, no validation or checkpoint) with every convolution through oneDNN
                and each batch resized to 96×64 after the colour jitter (the loader working at 320×256)
  loop_after    the same loop as the demo runs it: matrix-product convolutions and each sample
                resized before the jitter (`ShardDataset(size=)`, the loader working at 96×64)

Each step variant prints the median, min and max step time over --steps timed steps (after
--warmup steps; a compiled variant's first step, the compilation, is reported apart) and the
first step's loss, so that every variant is checked equal to float32 rounding; a loop variant
prints the seconds a step over --loop-steps steps, start-up included. --profile adds torch.profiler's top
operators of the `before` and `after` steps. Prints one JSON object.

    .venv/bin/python benchmarks/demo_step.py --world demo_out [--threads 2] [--profile]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import signal
import statistics
import sys
import time
from pathlib import Path

import torch

VARIANTS = {
    "before": {"small_map": 0, "compile": "off"},
    "after": {"small_map": None, "compile": "off"},
    "compile_loss": {"small_map": None, "compile": "loss"},
    "compile_all": {"small_map": None, "compile": "all"},
    "loop_before": {"small_map": 0, "sized_samples": False},
    "loop_after": {"small_map": None, "sized_samples": True},
}


def time_loop(name: str, shards: str, threads: int, steps: int, queue: multiprocessing.Queue) -> None:
    import tempfile

    import indoordepth.model.conv as conv
    import indoordepth.training.setup as setup
    from indoordepth.config import TrainConfig
    from indoordepth.demo.run import DEMO_TRAINING
    from indoordepth.training.trainer import train

    torch.set_num_threads(threads)
    variant = VARIANTS[name]
    if variant["small_map"] is not None:
        conv.SMALL_MAP_POSITIONS = variant["small_map"]
    if not variant["sized_samples"]:  # the loader at the shards' size; prepare_batch resizes the batch
        dataset = setup.ShardDataset
        setup.ShardDataset = lambda *args, size=None, **kwargs: dataset(*args, **kwargs)
    config = TrainConfig.of(
        **DEMO_TRAINING,
        shards=(shards,),
        max_steps=steps,
        epochs=10**4,
        workers=1,
        log_every=10,
        val_every=10**6,
        checkpoint_every=10**6,
        verify_shards=False,
    )
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        summary = train(config, Path(tmp) / "run", progress=False, log=lambda line: None)
        seconds = time.perf_counter() - started
    queue.put({"loop_s_per_step": seconds / steps, "steps": steps, "last_loss": summary.last_metrics["loss"]})


def time_variant(
    name: str, shards: str, threads: int, steps: int, warmup: int, profile: bool, queue: multiprocessing.Queue
) -> None:
    import indoordepth.model.conv as conv
    from indoordepth.config import TrainConfig
    from indoordepth.demo.run import DEMO_TRAINING
    from indoordepth.training.batch import collate, resize_batch
    from indoordepth.training.dataset import ShardDataset
    from indoordepth.training.objective import SelfSupervisedObjective
    from indoordepth.training.setup import parameter_groups

    torch.set_num_threads(threads)
    variant = VARIANTS[name]
    if variant["small_map"] is not None:
        conv.SMALL_MAP_POSITIONS = variant["small_map"]
    config = TrainConfig.of(**DEMO_TRAINING, compile=variant["compile"])
    size = (config.data.image_width, config.data.image_height)
    dataset = ShardDataset([Path(shards)], seed=0, verify=False)
    batch_size = config.optim.batch_size
    batches = [
        resize_batch(collate([dataset[(i * batch_size + j) % len(dataset)] for j in range(batch_size)]), *size)
        for i in range(4)
    ]
    torch.manual_seed(0)
    objective = SelfSupervisedObjective(config.model, config.loss)
    forward = torch.compile(objective) if variant["compile"] == "all" else objective
    optimiser = torch.optim.Adam(parameter_groups(objective, config.optim), lr=config.optim.lr, fused=True)

    def step(i: int) -> float:
        result = forward(batches[i % len(batches)], weightless_terms=False)
        result.total.backward()
        optimiser.step()
        optimiser.zero_grad(set_to_none=True)
        return result.total.item()

    started = time.perf_counter()
    first_loss = step(0)
    first_step = time.perf_counter() - started
    for i in range(1, warmup):
        step(i)
    times = []
    for i in range(steps):
        started = time.perf_counter()
        step(i)
        times.append(time.perf_counter() - started)
    result = {
        "first_loss": first_loss,
        "first_step_s": first_step,
        "median_s": statistics.median(times),
        "min_s": min(times),
        "max_s": max(times),
    }
    if profile:
        from torch.profiler import ProfilerActivity
        from torch.profiler import profile as profiler

        with profiler(activities=[ProfilerActivity.CPU]) as prof:
            for i in range(3):
                step(i)
        averages = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)[:12]
        total = sum(e.self_cpu_time_total for e in prof.key_averages())
        result["profile_top_ops"] = [
            {
                "op": e.key,
                "share": round(e.self_cpu_time_total / total, 3),
                "ms_per_step": round(e.self_cpu_time_total / 3e3, 1),
            }
            for e in averages
        ]
    queue.put(result)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--world", type=Path, required=True, help="a demo folder (its shards/), e.g. demo_out")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=20, help="timed steps of each variant")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--loop-steps", type=int, default=60, help="steps of each loop variant")
    parser.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    parser.add_argument("--profile", action="store_true")
    args = parser.parse_args()
    shards = args.world / "shards"
    if not (shards / "manifest.json").is_file():
        sys.exit(f"{shards}: no shards (run `make demo` or give --world a demo folder)")
    context = multiprocessing.get_context("spawn")
    rows = {}
    for name in args.variants:
        queue = context.Queue()
        if name.startswith("loop_"):
            process = context.Process(target=time_loop, args=(name, str(shards), args.threads, args.loop_steps, queue))
        else:
            process = context.Process(
                target=time_variant,
                args=(
                    name,
                    str(shards),
                    args.threads,
                    args.steps,
                    args.warmup,
                    args.profile and name in ("before", "after"),
                    queue,
                ),
            )
        process.start()
        rows[name] = queue.get()
        process.join()
        print(f"{name}: {rows[name]}", file=sys.stderr, flush=True)
    steps = {name: row for name, row in rows.items() if "median_s" in row}
    reference = steps.get("before", next(iter(steps.values()), None))
    for row in steps.values():
        row["speedup_vs_before"] = reference["median_s"] / row["median_s"]
        row["first_loss_rel_diff"] = abs(row["first_loss"] - reference["first_loss"]) / abs(reference["first_loss"])
    if "loop_before" in rows and "loop_after" in rows:
        rows["loop_after"]["speedup_vs_loop_before"] = (
            rows["loop_before"]["loop_s_per_step"] / rows["loop_after"]["loop_s_per_step"]
        )
    print(
        json.dumps(
            {
                "benchmark": "demo_step",
                "threads": args.threads,
                "cores": os.cpu_count(),
                "torch": torch.__version__,
                "rows": rows,
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    # Stopped by SIGTERM (timeout, a cancelled job), exit as Ctrl-C would: the `with` blocks remove the scratch.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    main()
