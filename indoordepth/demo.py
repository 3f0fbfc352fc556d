"""`make demo`: the whole chain end to end on a small synthetic NYU-format world, with a report.

    indoor-prep make-demo → build-shards → build-testset nyu → indoor-train → indoor-eval → report.md

The world is rendered in the exact raw NYUv2 layout (distorted Kinect RGB, little-endian disparity
PGMs, asynchronous timestamps) with exact ground truth, so every stage runs as on the real data.
It is the "learnable" preset: a steady walk (0.5–1 m/s, mostly forward, ≤ 15 °/s of rotation)
through rooms with texture on every surface — the NYU-like preset's rotation-heavy hand-held
motion and plain walls give a pose network trained from random weights nothing it can follow in
a CPU budget (README, "Does it learn?"). The defaults fit about 10 minutes on a 2-core CPU, so
they are CPU-sized, not the paper's: 64 training rooms × 16 frames, every frame with both sources
±6 frames a target (256 samples; many short scenes so that depth has to generalise to unseen
rooms), 24 test images from 4 held-out rooms, 480 steps of batch 4 at 96×64 with Adam 1e-3 (the
paper: 87,840 steps of batch 16 at 320×256 with 1e-4 from ImageNet weights). The report compares
the model with a median-scaled constant depth on the same images.

Usage: python -m indoordepth.demo OUT [--steps N] [--batch-size B] [--image-size WxH]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from indoordepth.cli.eval import main as eval_main
from indoordepth.cli.prep import main as prep_main
from indoordepth.cli.train import main as train_main
from indoordepth.evaluate import evaluate
from indoordepth.report import metrics_table, plot_training
from indoordepth.synthetic.world import PRESETS

DEMO_STEPS = 480
DEMO_BATCH = 4
DEMO_SIZE = "96x64"
DEMO_LR = "1e-3"
DEMO_PRESET = "learnable"
DEMO_FRAMES = 16
DEMO_SOURCE_OFFSET = 6
DEMO_SAMPLING = ["--stride", "1", "--source-offset", str(DEMO_SOURCE_OFFSET)]
PAPER_NYU = {"abs_rel": 0.126, "log10": 0.054, "rmse": 0.494, "a1": 0.845, "a2": 0.965, "a3": 0.991}


class DemoError(Exception):
    """A stage of the demo failed (its command printed why)."""


def run_step(name: str, command, argv: list[str]) -> float:
    """Run one CLI command in-process; returns its seconds, raises DemoError on a non-zero exit."""
    print(f"\n$ {name} {' '.join(argv)}", flush=True)
    start = time.perf_counter()
    code = command(argv)
    if code:
        raise DemoError(f"{name} {argv[0]} failed with exit code {code}")
    return time.perf_counter() - start


@dataclass
class World:
    root: Path
    shards: Path
    testset: Path


def prepare_world(out: Path, timings: dict[str, float], progress: bool = True, world_args: list[str] = ()) -> World:
    """Render the synthetic world, build its shards (with depth) and its NYU-protocol test set."""
    quiet = [] if progress else ["--no-progress"]
    world = World(out / "world", out / "shards", out / "nyu_test.h5")
    # The demo's frame count first: a --frames in world_args comes later and wins.
    timings["make-demo"] = run_step("indoor-prep", prep_main, ["make-demo", str(world.root), "--frames",
                                                               str(DEMO_FRAMES), *world_args, *quiet])
    timings["build-shards"] = run_step("indoor-prep", prep_main, ["build-shards", str(world.root / "raw"),
                                                                  str(world.shards), "--with-depth", *DEMO_SAMPLING,
                                                                  *quiet])
    timings["build-testset"] = run_step("indoor-prep", prep_main, [
        "build-testset", "nyu", "--labeled", str(world.root / "labeled" / "nyu_depth_v2_labeled.mat"),
        "--splits", str(world.root / "labeled" / "splits.mat"), str(world.testset), *quiet])
    timings["preview"] = run_step("indoor-prep", prep_main, ["preview", str(world.shards), "--out",
                                                             str(out / "shards_preview.png")])
    return world


def train_and_evaluate(world: World, run_dir: Path, steps: int, batch_size: int, image_size: str,
                       extra: list[str], timings: dict[str, float], label: str, progress: bool = True) -> dict:
    """Train `steps` steps on the world's shards, then evaluate on its test set; returns the mean metrics."""
    quiet = [] if progress else ["--no-progress"]
    timings[f"train ({label})"] = run_step("indoor-train", train_main, [
        str(world.shards), "--run", str(run_dir), "--image-size", image_size, "--batch-size", str(batch_size),
        "--lr", DEMO_LR, "--max-steps", str(steps), "--workers", "1", "--log-every", "10",
        "--val-every", str(max(steps // 4, 1)), "--val-samples", "16", "--checkpoint-every", str(steps),
        *extra, *quiet])
    eval_dir = run_dir / "eval"
    timings[f"eval ({label})"] = run_step("indoor-eval", eval_main, [str(run_dir), str(world.testset), "--out",
                                                                     str(eval_dir), "--save-vis", "3", *quiet])
    return json.loads((eval_dir / "metrics.json").read_text())["means"]


def constant_baseline(testset: Path) -> dict:
    """Metrics of a constant depth, median-scaled per image like every prediction."""
    result = evaluate(lambda images, K: torch.ones(images.shape[0], 1, *images.shape[2:]), testset, progress=False)
    return result.means


def write_report(out: Path, world: World, trained: dict, constant: dict, args: argparse.Namespace,
                 timings: dict[str, float]) -> Path:
    run_dir = out / "run"
    plot_training(run_dir / "metrics.jsonl", out / "training_curves.png")
    manifest = json.loads((world.shards / "manifest.json").read_text())
    improvement = 1 - trained["abs_rel"] / constant["abs_rel"]
    lines = [
        "# indoordepth demo report", "",
        f"A synthetic NYU-format world (`{world.root}`, preset `{args.preset}`) → shards (every frame with both "
        f"sources a target, sources ±{DEMO_SOURCE_OFFSET} frames) → "
        f"{args.steps} training steps (batch {args.batch_size} at {args.image_size}, Adam {DEMO_LR}, the paper's "
        f"IndoorDepth loss and two residual pose blocks, random initial weights) → the NYUv2 evaluation "
        f"protocol on {world.testset.name}. These are CPU-sized settings (see `indoordepth/demo.py`); the paper "
        "trains 87,840 steps of batch 16 at 320×256 from ImageNet weights.", "",
        "## Depth on the held-out test rooms", "",
        metrics_table([("trained IndoorDepth (this demo)", trained), ("constant depth, median-scaled", constant),
                       ("IndoorDepth on real NYUv2 (paper)", PAPER_NYU)]), "",
        (f"The trained model's AbsRel is {improvement:.0%} lower than the constant baseline's."
         if improvement > 0 else
         f"The trained model's AbsRel is {-improvement:.0%} higher than the constant baseline's: this short run "
         "from random weights has not learnt depth yet (README, \"Does it learn?\")."),
        "The paper row is real NYUv2 after 30 epochs from ImageNet weights, for scale only.", "",
        "Worst and best test images by AbsRel (input | predicted depth | ground truth | error):", "",
        "![worst](run/eval/vis/worst.png)", "", "![best](run/eval/vis/best.png)", "",
        "## Training", "", "![training curves](training_curves.png)", "",
        "## Data", "",
        f"{manifest['totals']['scenes']} scenes, {manifest['totals']['frames']} frames, "
        f"{manifest['totals']['samples']} samples; dataset sha256 `{manifest['dataset_sha256']}`.", "",
        "Samples (source −, target, source +, pseudo-planes, lines, depth):", "",
        "![shards](shards_preview.png)", "",
        "## Time", "", "| stage | seconds |", "|---|---:|",
        *[f"| {name} | {seconds:.1f} |" for name, seconds in timings.items()], "",
    ]
    report = out / "report.md"
    report.write_text("\n".join(lines))
    return report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="demo output folder (replaced)")
    parser.add_argument("--steps", type=int, default=DEMO_STEPS, help="training steps")
    parser.add_argument("--batch-size", type=int, default=DEMO_BATCH, help="training batch size")
    parser.add_argument("--image-size", default=DEMO_SIZE, help="network resolution WxH (multiples of 32)")
    parser.add_argument("--scenes", type=int, default=None, help="training scenes (default: make-demo's)")
    parser.add_argument("--frames", type=int, default=DEMO_FRAMES,
                        help=f"frames per scene (at least 2 × {DEMO_SOURCE_OFFSET} + 1: sources ±{DEMO_SOURCE_OFFSET})")
    parser.add_argument("--preset", choices=PRESETS, default=DEMO_PRESET, help="synthetic world (make-demo --preset)")
    args = parser.parse_args(argv)
    world_args = ["--preset", args.preset, *(["--frames", str(args.frames)] if args.frames != DEMO_FRAMES else []),
                  *(["--scenes", str(args.scenes)] if args.scenes else [])]
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    timings: dict[str, float] = {}
    try:
        world = prepare_world(args.out, timings, world_args=world_args)
        trained = train_and_evaluate(world, args.out / "run", args.steps, args.batch_size, args.image_size, [],
                                     timings, "IndoorDepth")
    except DemoError as err:
        print(f"demo: error: {err}", file=sys.stderr)
        return 1
    constant = constant_baseline(world.testset)
    report = write_report(args.out, world, trained, constant, args, timings)
    print(f"\nAbsRel: trained {trained['abs_rel']:.3f}, constant baseline {constant['abs_rel']:.3f}; "
          f"δ1: {trained['a1']:.3f} vs {constant['a1']:.3f}")
    print(f"report: {report} ({sum(timings.values()):.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
