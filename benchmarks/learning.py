"""Does training learn depth? Train on the synthetic demo world for a fixed number of steps and evaluate.

Prints one JSON object with AbsRel and δ1 on the held-out test rooms (NYUv2 protocol, median
scaling) of (a) the full IndoorDepth model, (b) the same steps with `--residual-blocks 0
--ssim-k 1` (the PLNet baseline), (c) a median-scaled constant depth. Expected: (a) clearly below
(c) — at least 30 % lower AbsRel in the demo budget — and better with more steps.
Run: `.venv/bin/python benchmarks/learning.py [--steps 360] [--encoder-weights resnet18.pth] [--out DIR]`
(~20 min on 2 cores at the defaults).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

from indoordepth.demo import DEMO_BATCH, DEMO_SIZE, DEMO_STEPS, constant_baseline, prepare_world, train_and_evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--steps", type=int, default=DEMO_STEPS, help="training steps of each model")
    parser.add_argument("--batch-size", type=int, default=DEMO_BATCH)
    parser.add_argument("--image-size", default=DEMO_SIZE)
    parser.add_argument("--encoder-weights", type=Path, default=None,
                        help="torchvision resnet18 ImageNet state dict (.pth) for both encoders (default: random init)")
    parser.add_argument("--out", type=Path, default=None, help="keep the world and runs here (default: a temp dir)")
    args = parser.parse_args()
    weights = ["--encoder-weights", str(args.encoder_weights)] if args.encoder_weights else []
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        timings: dict[str, float] = {}
        start = time.perf_counter()
        world = prepare_world(out, timings, progress=False)
        full = train_and_evaluate(world, out / "indoordepth", args.steps, args.batch_size, args.image_size, weights,
                                  timings, "IndoorDepth", progress=False)
        plnet = train_and_evaluate(world, out / "plnet", args.steps, args.batch_size, args.image_size,
                                   ["--residual-blocks", "0", "--ssim-k", "1", *weights], timings, "PLNet",
                                   progress=False)
        constant = constant_baseline(world.testset)
    pick = ("abs_rel", "a1", "rmse", "log10")
    report = {
        "benchmark": "learning", "steps": args.steps, "batch_size": args.batch_size, "image_size": args.image_size,
        "cores": os.cpu_count(), "encoder_weights": str(args.encoder_weights) if args.encoder_weights else None,
        "indoordepth": {k: full[k] for k in pick}, "plnet_baseline": {k: plnet[k] for k in pick},
        "constant_baseline": {k: constant[k] for k in pick},
        "abs_rel_reduction_vs_constant": 1 - full["abs_rel"] / constant["abs_rel"],
        "plnet_abs_rel_reduction_vs_constant": 1 - plnet["abs_rel"] / constant["abs_rel"],
        "goal_abs_rel_reduction_vs_constant": 0.30,
        "seconds": {**timings, "total": time.perf_counter() - start},
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
