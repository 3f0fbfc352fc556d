"""`make demo`: the whole chain end to end on a small synthetic NYU-format world, with a report.

    indoor-prep make-demo → build-shards → build-testset nyu → indoor-train → indoor-eval → report.md

The world is rendered in the exact raw NYUv2 layout (distorted Kinect RGB, little-endian disparity
PGMs, asynchronous timestamps) with exact ground truth, so every stage runs as on the real data.
It is make-demo's default world (`indoordepth/synthetic/world.py`): many short walks through
textured rooms, the camera turned 35–55° off the walking direction and panning toward it, and
held-out test rooms. The training settings fit about 10 minutes on a 2-core CPU, install included,
so they are CPU-sized, not the paper's (configs/demo.yaml, with the command line's batch and image
size written to OUT/recipe.json and given to indoor-train as `--config`; docs/learning.md has the
measurements behind each). The demo trains a
fixed number of steps, the same on every machine. The report compares the model with a
median-scaled constant depth and with the layout prior (the per-pixel median of the training
depth maps) on the same images, and the learnt pose with the world's true one; OUT/summary.json
holds the figures.

OUT is a new or empty folder, or an earlier demo's output, which is replaced: the demo knows its own
output by the marker file OUT/.indoordepth-demo it writes first, and by holding nothing it does not
write. Any other folder is refused unless --force (which deletes what it holds); a file or a symbolic
link as OUT is refused. While a demo runs it holds the marker's lock: a second demo into OUT is refused.

Usage: python -m indoordepth.demo OUT [--seed N] [--world-seed N] [--threads N] [--steps N] [--force] ...
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from indoordepth.cli.eval import main as eval_main
from indoordepth.cli.prep import main as prep_main
from indoordepth.cli.train import main as train_main
from indoordepth.config import TrainConfig, parse_size, read_config_file
from indoordepth.demo.report import metrics_table, plot_training, read_metrics
from indoordepth.errors import IndoorDepthError
from indoordepth.evaluate.baselines import constant_baseline, layout_prior
from indoordepth.files import LockHeld, atomic_write_bytes, atomic_write_json, hold_lock
from indoordepth.options import positive_int
from indoordepth.run import checkpoint as ckpt
from indoordepth.synthetic.world import DEFAULT_PRESET, DEMO_SOURCE_OFFSET, PRESETS, demo_build_config
from indoordepth.training.diagnostics import WorldData, read_pose
from indoordepth.training.objective import SelfSupervisedObjective

DEMO_STEPS = 300
# The recipe: the TrainConfig fields where the demo deviates from the paper's defaults, each
# measured (docs/learning.md); a preset that indoor-train's --config also takes.
DEMO_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "demo.yaml"
DEMO_TRAINING: dict[str, Any] = read_config_file(DEMO_CONFIG)
PAPER_NYU = {"abs_rel": 0.126, "log10": 0.054, "rmse": 0.494, "a1": 0.845, "a2": 0.965, "a3": 0.991}
PICK = ("abs_rel", "a1", "rmse", "log10", "log_corr")
# The file by which the demo knows its own output folder: created (and locked for the whole demo) before
# any stage, so that an interrupted demo's folder is known too.
MARKER = ".indoordepth-demo"
# Everything the demo writes directly in OUT, besides the atomic writes' temporaries `.NAME.RANDOM.tmp`.
OUTPUTS = frozenset(
    {
        MARKER,
        "world",
        "shards",
        "nyu_test.h5",
        "nyu_test.json",
        "shards_preview.png",
        "run",
        "run.recipe.json",
        "training_curves.png",
        "report.md",
        "summary.json",
    }
)
SUMMARY_FORMAT = "indoordepth-demo-summary"
# What --force never deletes: the folder holding the code that runs (a checkout, or site-packages).
CODE = Path(__file__).resolve().parents[2]


class DemoError(IndoorDepthError):
    """A stage of the demo failed (its command printed why), or OUT is not a folder the demo may write."""


def _known_output(name: str) -> bool:
    """Whether a demo writes the entry `name` directly in OUT (an output, or an atomic write's temporary)."""
    return name in OUTPUTS or (name.startswith(".") and name.endswith(".tmp"))


def _demo_summary(path: Path) -> bool:
    """Whether `path` is a demo's summary.json: how the output of a demo from before the marker is known."""
    try:
        if path.is_symlink() or not path.is_file() or path.stat().st_size > 1 << 20:
            return False
        summary = json.loads(path.read_bytes())
    except (OSError, ValueError):
        return False
    return isinstance(summary, dict) and summary.get("format") == SUMMARY_FORMAT


def not_demo_output(out: Path, entries: Sequence[str]) -> str | None:
    """Why the folder `out`, holding `entries`, is not an earlier demo's output; None if it is one."""
    foreign = sorted(name for name in entries if not _known_output(name))
    if foreign:
        more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
        return f"it holds {', '.join(foreign[:3])}{more}, which the demo does not write"
    marker = out / MARKER
    if not (marker.is_file() and not marker.is_symlink()) and not _demo_summary(out / "summary.json"):
        return f"it has neither the demo's {MARKER} nor its summary.json"
    return None


def check_out(out: Path, force: bool) -> None:
    """Refuse OUT, one line, where the demo must not write: a symbolic link, a file, or (without `force`) a
    folder holding something that is not an earlier demo's output; with `force`, a folder holding the
    current folder or the code."""
    if out.is_symlink():
        raise DemoError(f"{out}: a symbolic link (to {os.readlink(out)}); give the folder itself")
    if not out.exists():
        return
    if not out.is_dir():
        raise DemoError(f"{out}: not a folder (a file is there); give a new folder or an earlier demo's output")
    try:
        entries = os.listdir(out)
    except OSError as err:
        raise DemoError(f"{out}: cannot list the folder ({err.strerror or err})") from None
    reason = not_demo_output(out, entries) if entries else None
    if reason is None:
        return
    if not force:
        raise DemoError(
            f"{out}: exists and is not an earlier demo's output ({reason}); give a new or empty folder, "
            "or add --force to delete what it holds"
        )
    where = out.resolve()
    for what, path in (("the current folder", Path.cwd().resolve()), (f"the code ({CODE})", CODE)):
        if path.is_relative_to(where):
            raise DemoError(f"{out}: holds {what}, which --force would delete; give another folder")


def _remove(path: Path) -> None:
    """Delete the file, link (never followed) or folder `path`, or DemoError naming what could not be deleted."""
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
    except OSError as err:
        raise DemoError(
            f"{err.filename or path}: cannot delete it ({err.strerror or err}); delete it, or give another folder"
        ) from None


@contextlib.contextmanager
def demo_folder(out: Path, force: bool) -> Iterator[None]:
    """OUT, checked (`check_out`), created, marked and cleared, its marker's lock held for the block: a second
    demo into it is refused."""
    check_out(out, force)
    marker = out / MARKER
    if marker.is_symlink() or marker.is_dir():  # not the demo's: the lock would write through a link
        _remove(marker)
    with contextlib.ExitStack() as stack:
        try:
            stack.enter_context(hold_lock(marker, f"python -m indoordepth.demo (pid {os.getpid()})"))
        except LockHeld as err:
            raise DemoError(
                f"{out}: another demo is writing this folder ({err.holder or 'its pid unknown'}); wait for it "
                "to end, or give another folder"
            ) from None
        for name in sorted(os.listdir(out)):
            if name != MARKER:
                _remove(out / name)
        yield


def run_step(name: str, command: Callable[[list[str]], int], argv: list[str]) -> float:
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

    @classmethod
    def at(cls, out: Path) -> World:
        """Where `prepare_world(out, …)` puts the world, its shards and its test set."""
        return cls(out / "world", out / "shards", out / "nyu_test.h5")

    def exists(self) -> bool:
        return (self.shards / "manifest.json").is_file() and self.testset.is_file()

    def samples(self) -> int:
        return json.loads((self.shards / "manifest.json").read_text())["totals"]["samples"]


def prepare_world(out: Path, timings: dict[str, float], progress: bool = True, world_args: Sequence[str] = ()) -> World:
    """Render the synthetic world, build its shards (with depth) and its NYU-protocol test set."""
    quiet = [] if progress else ["--no-progress"]
    world = World.at(out)
    timings["make-demo"] = run_step("indoor-prep", prep_main, ["make-demo", str(world.root), *world_args, *quiet])
    timings["build-shards"] = run_step(
        "indoor-prep",
        prep_main,
        ["build-shards", str(world.root / "raw"), str(world.shards), "--config", str(demo_build_config()), *quiet],
    )
    timings["build-testset"] = run_step(
        "indoor-prep",
        prep_main,
        [
            "build-testset",
            "nyu",
            "--labeled",
            str(world.root / "labeled" / "nyu_depth_v2_labeled.mat"),
            "--splits",
            str(world.root / "labeled" / "splits.mat"),
            str(world.testset),
            *quiet,
        ],
    )
    timings["preview"] = run_step(
        "indoor-prep", prep_main, ["preview", str(world.shards), "--out", str(out / "shards_preview.png")]
    )
    return world


def epochs_for(steps: int, samples: int, batch_size: int) -> int:
    """Enough epochs for `steps` steps of full batches (the run then stops at --max-steps)."""
    return max(1, math.ceil(steps / max(samples // batch_size, 1)))


def train_and_evaluate(
    world: World,
    run_dir: Path,
    steps: int,
    recipe: dict[str, Any],
    extra: list[str],
    timings: dict[str, float],
    label: str,
    progress: bool = True,
) -> dict:
    """Train exactly `steps` steps on the world's shards with `recipe` (TrainConfig fields, written to
    RUN.recipe.json and given as --config; `extra` options override it), then evaluate on the
    world's test set; returns the mean metrics."""
    quiet = [] if progress else ["--no-progress"]
    recipe_file = run_dir.with_name(run_dir.name + ".recipe.json")
    atomic_write_json(recipe_file, recipe)
    epochs = epochs_for(steps, world.samples(), recipe["batch_size"])
    timings[f"train ({label})"] = run_step(
        "indoor-train",
        train_main,
        [
            str(world.shards),
            "--run",
            str(run_dir),
            "--config",
            str(recipe_file),
            "--max-steps",
            str(steps),
            "--epochs",
            str(epochs),
            "--workers",
            "1",
            "--log-every",
            "10",
            "--val-every",
            str(max(steps // 4, 1)),
            "--val-samples",
            "16",
            "--checkpoint-every",
            str(steps),
            *extra,
            *quiet,
        ],
    )
    eval_dir = run_dir / "eval"
    timings[f"eval ({label})"] = run_step(
        "indoor-eval", eval_main, [str(run_dir), str(world.testset), "--out", str(eval_dir), "--save-vis", "3", *quiet]
    )
    return json.loads((eval_dir / "metrics.json").read_text())["means"]


def baselines(world: World) -> dict[str, dict]:
    """The constant's and the layout prior's mean metrics on the world's test set."""
    return {
        "constant": constant_baseline(world.testset).means,
        "layout_prior": layout_prior([world.shards], world.testset).means,
    }


def last_health(metrics_jsonl: Path) -> dict[str, float]:
    """The training health of the run's last logging step (`training/health.py`): depth range, pose
    and photometric loss per stage. A median-scaled metric alone hides a collapsed scale."""
    logged = [record for record in read_metrics(metrics_jsonl) if "depth_median" in record]
    return (
        {
            key: value
            for key, value in logged[-1].items()
            if key == "step" or key.startswith(("depth_", "pose_", "photometric_", "relative_"))
        }
        if logged
        else {}
    )


def health_line(health: dict[str, float]) -> str:
    """One line: depth p05/median/p95, |t| and rotation per stage, each stage's photometric loss."""
    stages = sorted(int(k.removeprefix("pose_t_stage")) for k in health if k.startswith("pose_t_stage"))

    def by_stage(prefix: str, spec: str) -> str:
        return ", ".join(format(health[f"{prefix}{i}"], spec) for i in stages)

    return (
        f"step {health['step']}: depth {health['depth_p05']:.3g} / {health['depth_median']:.3g} / "
        f"{health['depth_p95']:.3g} m (p05 / median / p95); |t| by stage {by_stage('pose_t_stage', '.3g')}; "
        f"rotation by stage {by_stage('pose_rot_deg_stage', '.2f')} deg; photometric by stage "
        f"{by_stage('photometric_stage', '.3f')} (unwarped {health['photometric_identity']:.3f}); "
        f"relative translation {health['relative_translation']:.3g}"
    )


def pose_against_truth(world: World, run_dir: Path) -> dict[str, float]:
    """The trained pose net's composed transform against the world's exact poses on its first training
    samples (`training/diagnostics.read_pose`, through the trained depth, median-scaled to the truth)."""
    state = ckpt.load(ckpt.run_checkpoint_path(run_dir))
    config = ckpt.checkpoint_config(state, run_dir)
    model = SelfSupervisedObjective(config.model, config.loss)
    model.depth_net.load_state_dict(state["depth_net"])
    model.pose_net.load_state_dict(state["pose_net"])
    description = json.loads((world.root / "world.json").read_text())
    data = WorldData.open(world.shards, description["seed"], description["preset"])
    return read_pose(model.pose_net, data, config, depth_net=model.depth_net).as_dict()


def pose_line(pose: dict[str, float]) -> str:
    return (
        f"translation direction cosine {pose['translation_cosine']:.3f}, rotation error "
        f"{pose['rotation_error_deg']:.2f}° for a true {pose['true_rotation_deg']:.2f}° "
        f"({pose['rotation_error_ratio']:.2f} of it), |t| / |t_true| {pose['translation_ratio']:.2f}"
    )


def write_report(
    out: Path,
    world: World,
    rows: dict[str, dict],
    args: argparse.Namespace,
    timings: dict[str, float],
    pose: dict[str, float],
) -> Path:
    run_dir = out / "run"
    plot_training(run_dir / "metrics.jsonl", out / "training_curves.png")
    manifest = json.loads((world.shards / "manifest.json").read_text())
    trained, constant, prior = rows["trained"], rows["constant"], rows["layout_prior"]
    health = last_health(run_dir / "metrics.jsonl")
    ratio = trained["abs_rel"] / constant["abs_rel"]
    recipe = ", ".join(f"{k} {v}" for k, v in args.recipe.items())
    lines = [
        "# indoordepth demo report",
        "",
        f"A synthetic NYU-format world (`{world.root}`, preset `{args.preset}`, world seed {args.world_seed}) → "
        f"shards (every frame with both sources a target, sources ±{DEMO_SOURCE_OFFSET} frames) → "
        f"{args.steps} training steps (a fixed step count, the same on every machine; "
        f"{timings['train (IndoorDepth)']:.0f} s "
        f"here) from random weights, seed {args.seed}, the paper's IndoorDepth loss and two residual pose blocks, "
        f"with the demo's recipe ({recipe}; `run.recipe.json`) → the NYUv2 evaluation protocol on "
        f"{world.testset.name}. These are CPU-sized settings (see `indoordepth/demo/run.py`); the paper trains 87,840 "
        "steps of batch 16 at 320×256 from ImageNet weights.",
        "",
        "## Depth on the held-out test rooms",
        "",
        metrics_table(
            [
                ("trained IndoorDepth (this demo)", trained),
                ("constant depth, median-scaled", constant),
                ("layout prior (per-pixel median of the training depth)", prior),
                ("IndoorDepth on real NYUv2 (paper)", PAPER_NYU),
            ]
        ),
        "",
        f"The trained model's AbsRel is {ratio:.2f} × the constant baseline's and "
        f"{'below' if trained['abs_rel'] < prior['abs_rel'] else 'not below'} the layout prior's; its depth's "
        f"log correlation with the truth is {trained['log_corr']:.2f} (a constant: 0). "
        "The paper row is real NYUv2 after 30 epochs from ImageNet weights, for scale only.",
        "",
        f"Training health at the end (the networks' own scale; median scaling hides it): {health_line(health)}."
        if health
        else "",
        "",
        f"The learnt pose against the world's exact one (64 training samples, both sources): {pose_line(pose)}.",
        "",
        "Worst and best test images by AbsRel (input | predicted depth | ground truth | error):",
        "",
        "![worst](run/eval/vis/worst.png)",
        "",
        "![best](run/eval/vis/best.png)",
        "",
        "## Training",
        "",
        "![training curves](training_curves.png)",
        "",
        "## Data",
        "",
        f"{manifest['totals']['scenes']} scenes, {manifest['totals']['frames']} frames, "
        f"{manifest['totals']['samples']} samples; dataset sha256 `{manifest['dataset_sha256']}`.",
        "",
        "Samples (source −, target, source +, pseudo-planes, lines, depth):",
        "",
        "![shards](shards_preview.png)",
        "",
        "## Time",
        "",
        "| stage | seconds |",
        "|---|---:|",
        *[f"| {name} | {seconds:.1f} |" for name, seconds in timings.items()],
        "",
    ]
    report = out / "report.md"
    atomic_write_bytes(report, "\n".join(lines).encode())
    return report


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m indoordepth.demo",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
    )
    parser.add_argument("out", type=Path, help="demo output folder: new, empty, or an earlier demo's output (replaced)")
    parser.add_argument("--seed", type=int, default=0, help="training seed (initial weights, shuffle, augmentation)")
    parser.add_argument(
        "--world-seed", type=int, default=0, help="seed of the rendered world (rooms, walks, test rooms)"
    )
    parser.add_argument(
        "--threads",
        type=positive_int,
        default=None,
        help="torch threads (default: torch's, one per core); float32 rounding differs with the count",
    )
    parser.add_argument("--steps", type=int, default=DEMO_STEPS, help="training steps (exactly)")
    parser.add_argument("--batch-size", type=int, default=DEMO_TRAINING["batch_size"], help="training batch size")
    parser.add_argument(
        "--image-size",
        default=f"{DEMO_TRAINING['image_width']}x{DEMO_TRAINING['image_height']}",
        help="network resolution WxH (multiples of 32)",
    )
    parser.add_argument("--scenes", type=positive_int, default=None, help="training scenes (default: make-demo's)")
    parser.add_argument(
        "--preset", choices=PRESETS, default=DEFAULT_PRESET, help="synthetic world (make-demo --preset)"
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="replace OUT even when it is not an earlier demo's output: deletes everything it holds",
    )
    return parser


def demo_recipe(args: argparse.Namespace) -> dict[str, Any]:
    """configs/demo.yaml's recipe with the command line's batch size and image size, checked as a TrainConfig."""
    width, height = parse_size(args.image_size)
    recipe = {**DEMO_TRAINING, "batch_size": args.batch_size, "image_width": width, "image_height": height}
    TrainConfig.of(**recipe)  # a ConfigError names a bad size or batch before any work
    return recipe


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        args.recipe = demo_recipe(args)
    except (IndoorDepthError, ValueError) as err:
        print(f"demo: error: {err}", file=sys.stderr)
        return 1
    if args.steps < 1:
        print(f"demo: error: --steps must be >= 1, got {args.steps}", file=sys.stderr)
        return 1
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    world_args = [
        "--preset",
        args.preset,
        "--seed",
        str(args.world_seed),
        *(["--scenes", str(args.scenes)] if args.scenes is not None else []),
    ]
    try:
        with demo_folder(args.out, args.force):
            run_demo(args, world_args)
    except IndoorDepthError as err:
        print(f"demo: error: {err}", file=sys.stderr)
        return 1
    return 0


def run_demo(args: argparse.Namespace, world_args: list[str]) -> None:
    """Every stage into the prepared folder args.out, then the report and summary."""
    timings: dict[str, float] = {}
    world = prepare_world(args.out, timings, world_args=world_args)
    trained = train_and_evaluate(
        world, args.out / "run", args.steps, args.recipe, ["--seed", str(args.seed)], timings, "IndoorDepth"
    )
    rows = {"trained": trained, **baselines(world)}
    pose = pose_against_truth(world, args.out / "run")
    report = write_report(args.out, world, rows, args, timings, pose)
    summary = {
        "format": SUMMARY_FORMAT,
        "seed": args.seed,
        "world_seed": args.world_seed,
        "threads": torch.get_num_threads(),
        "preset": args.preset,
        "steps": args.steps,
        "batch_size": args.batch_size,
        "image_size": args.image_size,
        "recipe": args.recipe,
        **{name: {k: row[k] for k in PICK} for name, row in rows.items()},
        "abs_rel_vs_constant": trained["abs_rel"] / rows["constant"]["abs_rel"],
        "abs_rel_reduction_vs_constant": 1 - trained["abs_rel"] / rows["constant"]["abs_rel"],
        "log_depth_correlation": trained["log_corr"],
        "training_health": last_health(args.out / "run" / "metrics.jsonl"),
        "pose_vs_truth": pose,
        "seconds": {**timings, "total": sum(timings.values())},
    }
    atomic_write_json(args.out / "summary.json", summary)
    print(f"\nreport: {report}, summary: {args.out / 'summary.json'} ({sum(timings.values()):.0f} s)")
    health = summary["training_health"]
    if health:
        print(f"training health at {health_line(health)}")
    print(f"pose against the truth: {pose_line(pose)}")
    print(
        f"AbsRel: trained {trained['abs_rel']:.3f}, constant baseline {rows['constant']['abs_rel']:.3f}, "
        f"layout prior {rows['layout_prior']['abs_rel']:.3f}"
    )
