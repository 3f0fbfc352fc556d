"""`make demo`: the whole chain end to end on a small synthetic NYU-format world, with a report.

    indoor-prep make-demo → build-shards → build-testset nyu → indoor-train → indoor-eval → report.md

The world is rendered in the exact raw NYUv2 layout (distorted Kinect RGB, little-endian disparity
PGMs, asynchronous timestamps) with exact ground truth, so every stage runs as on the real data.
It is make-demo's default world (`indoordepth/synthetic/world.py`): many short walks through
textured rooms, the camera turned 35–55° off the walking direction, and held-out test rooms. The
training settings fit about 10 minutes on a 2-core CPU, install included, so they are CPU-sized,
not the paper's (`DEMO_TRAINING`; docs/learning.md has the measurements behind each). The report
compares the model with a median-scaled constant depth and with the layout prior (the per-pixel
median of the training depth maps) on the same images; OUT/summary.json holds the three.

Usage: python -m indoordepth.demo OUT [--seed N] [--world-seed N] [--threads N] [--steps N] ...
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
from indoordepth.errors import IndoorDepthError
from indoordepth.evaluate.baselines import constant_baseline, layout_prior
from indoordepth.files import atomic_write_bytes, atomic_write_json
from indoordepth.report import metrics_table, plot_training, read_metrics
from indoordepth.synthetic.world import DEFAULT_PRESET, DEMO_BUILD_OPTIONS, DEMO_SOURCE_OFFSET, PRESETS

DEMO_STEPS = 300
DEMO_BATCH = 8
DEMO_SIZE = "96x64"
DEMO_LR = "3e-4"
# The recipe's deviations from the paper's defaults, each measured (docs/learning.md).
DEMO_TRAINING = ["--lr", DEMO_LR, "--lr-warmup-steps", "20", "--lr-schedule", "cosine", "--stage-weights", "1,1,1",
                 "--pose-chain", "compose", "--pose-input-downsample", "2"]
PAPER_NYU = {"abs_rel": 0.126, "log10": 0.054, "rmse": 0.494, "a1": 0.845, "a2": 0.965, "a3": 0.991}
PICK = ("abs_rel", "a1", "rmse", "log10")


class DemoError(IndoorDepthError):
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
    timings["make-demo"] = run_step("indoor-prep", prep_main, ["make-demo", str(world.root), *world_args, *quiet])
    timings["build-shards"] = run_step("indoor-prep", prep_main, ["build-shards", str(world.root / "raw"),
                                                                  str(world.shards), *DEMO_BUILD_OPTIONS, *quiet])
    timings["build-testset"] = run_step("indoor-prep", prep_main, [
        "build-testset", "nyu", "--labeled", str(world.root / "labeled" / "nyu_depth_v2_labeled.mat"),
        "--splits", str(world.root / "labeled" / "splits.mat"), str(world.testset), *quiet])
    timings["preview"] = run_step("indoor-prep", prep_main, ["preview", str(world.shards), "--out",
                                                             str(out / "shards_preview.png")])
    return world


def train_and_evaluate(world: World, run_dir: Path, steps: int, batch_size: int, image_size: str,
                       extra: list[str], timings: dict[str, float], label: str, progress: bool = True) -> dict:
    """Train `steps` steps on the world's shards with the demo's recipe (`extra` overrides it), then
    evaluate on its test set; returns the mean metrics."""
    quiet = [] if progress else ["--no-progress"]
    timings[f"train ({label})"] = run_step("indoor-train", train_main, [
        str(world.shards), "--run", str(run_dir), "--image-size", image_size, "--batch-size", str(batch_size),
        *DEMO_TRAINING, "--max-steps", str(steps), "--workers", "1", "--log-every", "10",
        "--val-every", str(max(steps // 4, 1)), "--val-samples", "16", "--checkpoint-every", str(steps),
        *extra, *quiet])
    eval_dir = run_dir / "eval"
    timings[f"eval ({label})"] = run_step("indoor-eval", eval_main, [str(run_dir), str(world.testset), "--out",
                                                                     str(eval_dir), "--save-vis", "3", *quiet])
    return json.loads((eval_dir / "metrics.json").read_text())["means"]


def baselines(world: World) -> dict[str, dict]:
    """The constant's and the layout prior's mean metrics on the world's test set."""
    return {"constant": constant_baseline(world.testset).means,
            "layout_prior": layout_prior([world.shards], world.testset).means}


def last_health(metrics_jsonl: Path) -> dict[str, float]:
    """The training health of the run's last logging step (`training/health.py`): depth range, pose
    and photometric loss per stage. A median-scaled metric alone hides a collapsed scale."""
    logged = [record for record in read_metrics(metrics_jsonl) if "depth_median" in record]
    return {key: value for key, value in logged[-1].items()
            if key == "step" or key.startswith(("depth_", "pose_", "photometric_", "relative_"))} if logged else {}


def health_line(health: dict[str, float]) -> str:
    """One line: depth p05/median/p95, |t| and rotation per stage, each stage's photometric loss."""
    stages = sorted(int(k.removeprefix("pose_t_stage")) for k in health if k.startswith("pose_t_stage"))

    def by_stage(prefix: str, spec: str) -> str:
        return ", ".join(format(health[f"{prefix}{i}"], spec) for i in stages)

    return (f"step {health['step']}: depth {health['depth_p05']:.3g} / {health['depth_median']:.3g} / "
            f"{health['depth_p95']:.3g} m (p05 / median / p95); |t| by stage {by_stage('pose_t_stage', '.3g')}; "
            f"rotation by stage {by_stage('pose_rot_deg_stage', '.2f')} deg; photometric by stage "
            f"{by_stage('photometric_stage', '.3f')} (unwarped {health['photometric_identity']:.3f}); "
            f"relative translation {health['relative_translation']:.3g}")


def write_report(out: Path, world: World, rows: dict[str, dict], args: argparse.Namespace,
                 timings: dict[str, float]) -> Path:
    run_dir = out / "run"
    plot_training(run_dir / "metrics.jsonl", out / "training_curves.png")
    manifest = json.loads((world.shards / "manifest.json").read_text())
    trained, constant, prior = rows["trained"], rows["constant"], rows["layout_prior"]
    health = last_health(run_dir / "metrics.jsonl")
    improvement = 1 - trained["abs_rel"] / constant["abs_rel"]
    lines = [
        "# indoordepth demo report", "",
        f"A synthetic NYU-format world (`{world.root}`, preset `{args.preset}`, world seed {args.world_seed}) → "
        f"shards (every frame with both sources a target, sources ±{DEMO_SOURCE_OFFSET} frames) → "
        f"{args.steps} training steps (batch {args.batch_size} at {args.image_size}, seed {args.seed}, "
        f"`{' '.join(DEMO_TRAINING)}`, the paper's IndoorDepth loss and two residual pose blocks, random "
        f"initial weights) → the NYUv2 evaluation protocol on {world.testset.name}. These are CPU-sized "
        "settings (see `indoordepth/demo.py`); the paper trains 87,840 steps of batch 16 at 320×256 from "
        "ImageNet weights.", "",
        "## Depth on the held-out test rooms", "",
        metrics_table([("trained IndoorDepth (this demo)", trained), ("constant depth, median-scaled", constant),
                       ("layout prior (per-pixel median of the training depth)", prior),
                       ("IndoorDepth on real NYUv2 (paper)", PAPER_NYU)]), "",
        (f"The trained model's AbsRel is {improvement:.0%} lower than the constant baseline's"
         if improvement > 0 else
         f"The trained model's AbsRel is {-improvement:.0%} higher than the constant baseline's"),
        f"and {'below' if trained['abs_rel'] < prior['abs_rel'] else 'not below'} the layout prior's. "
        "The paper row is real NYUv2 after 30 epochs from ImageNet weights, for scale only.", "",
        f"Training health at the end (the networks' own scale; median scaling hides it): "
        f"{health_line(health)}." if health else "", "",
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
    atomic_write_bytes(report, "\n".join(lines).encode())
    return report


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", type=Path, help="demo output folder (replaced)")
    parser.add_argument("--seed", type=int, default=0, help="training seed (initial weights, shuffle, augmentation)")
    parser.add_argument("--world-seed", type=int, default=0, help="seed of the rendered world (rooms, walks, test rooms)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch threads (default: torch's, one per core); float32 rounding differs with the count")
    parser.add_argument("--steps", type=int, default=DEMO_STEPS, help="training steps")
    parser.add_argument("--batch-size", type=int, default=DEMO_BATCH, help="training batch size")
    parser.add_argument("--image-size", default=DEMO_SIZE, help="network resolution WxH (multiples of 32)")
    parser.add_argument("--scenes", type=int, default=None, help="training scenes (default: make-demo's)")
    parser.add_argument("--preset", choices=PRESETS, default=DEFAULT_PRESET, help="synthetic world (make-demo --preset)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    world_args = ["--preset", args.preset, "--seed", str(args.world_seed),
                  *(["--scenes", str(args.scenes)] if args.scenes else [])]
    if args.out.exists():
        shutil.rmtree(args.out)
    args.out.mkdir(parents=True)
    timings: dict[str, float] = {}
    try:
        world = prepare_world(args.out, timings, world_args=world_args)
        trained = train_and_evaluate(world, args.out / "run", args.steps, args.batch_size, args.image_size,
                                     ["--seed", str(args.seed)], timings, "IndoorDepth")
    except DemoError as err:
        print(f"demo: error: {err}", file=sys.stderr)
        return 1
    rows = {"trained": trained, **baselines(world)}
    report = write_report(args.out, world, rows, args, timings)
    summary = {"format": "indoordepth-demo-summary", "seed": args.seed, "world_seed": args.world_seed,
               "threads": torch.get_num_threads(), "preset": args.preset, "steps": args.steps,
               "batch_size": args.batch_size, "image_size": args.image_size, "training_options": DEMO_TRAINING,
               **{name: {k: row[k] for k in PICK} for name, row in rows.items()},
               "abs_rel_reduction_vs_constant": 1 - trained["abs_rel"] / rows["constant"]["abs_rel"],
               "training_health": last_health(args.out / "run" / "metrics.jsonl"),
               "seconds": {**timings, "total": sum(timings.values())}}
    atomic_write_json(args.out / "summary.json", summary)
    print(f"\nreport: {report}, summary: {args.out / 'summary.json'} ({sum(timings.values()):.0f} s)")
    health = summary["training_health"]
    if health:
        print(f"training health at {health_line(health)}")
    print(f"AbsRel: trained {trained['abs_rel']:.3f}, constant baseline {rows['constant']['abs_rel']:.3f}, "
          f"layout prior {rows['layout_prior']['abs_rel']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
