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
import dataclasses
import json
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, TypeVar

import torch

from indoordepth.cli import prep
from indoordepth.cli.args import run_command, run_options
from indoordepth.cli.config_options import add_section_options, command_options, options_values
from indoordepth.cli.eval import INTERRUPTED as EVAL_STOPPED
from indoordepth.cli.eval import EvalOptions, evaluate_checkpoint
from indoordepth.cli.prep import INTERRUPTED as PREP_STOPPED
from indoordepth.cli.train import INTERRUPTED as TRAIN_STOPPED
from indoordepth.config import TrainConfig, parse_size, read_config_file, resolve_config
from indoordepth.demo.report import (
    health_line,
    last_health,
    pose_line,
    write_report,
)
from indoordepth.errors import IndoorDepthError
from indoordepth.evaluate.baselines import constant_baseline, layout_prior
from indoordepth.files import LockHeld, atomic_write_json, hold_lock
from indoordepth.options import option, positive_int
from indoordepth.run import checkpoint as ckpt
from indoordepth.studies.diagnostics import WorldData, read_pose
from indoordepth.synthetic.world import DEFAULT_PRESET, PRESETS, WorldParams, demo_build_config
from indoordepth.training.objective import SelfSupervisedObjective
from indoordepth.training.trainer import train

T = TypeVar("T")

DEMO_STEPS = 300
# The recipe: the TrainConfig fields where the demo deviates from the paper's defaults, each
# measured (docs/learning.md); a preset that indoor-train's --config also takes.
DEMO_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "demo.yaml"
DEMO_TRAINING: dict[str, Any] = read_config_file(DEMO_CONFIG)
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
    """Run one CLI command line in-process (a benchmark's step); returns its seconds, raises DemoError on
    a non-zero exit."""
    return _timed(f"{name} {' '.join(argv)}", f"{name} {argv[0]}", partial(command, argv))


def run_stage(prog: str, shown: str, run: Callable[[T], int], options: T, interrupted: str) -> float:
    """Run one command's `run` on `options` through the commands' runner (`run_options`: `prog: error: …`
    lines, exit codes), shown as `shown`; returns its seconds, raises DemoError on a non-zero exit."""
    return _timed(shown, shown, partial(run_options, prog, run, options, interrupted))


def _timed(line: str, name: str, command: Callable[[], int]) -> float:
    """`command()`, after printing `$ line`; its seconds, or DemoError naming `name` on a non-zero exit."""
    print(f"\n$ {line}", flush=True)
    start = time.perf_counter()
    code = command()
    if code:
        raise DemoError(f"{name} failed with exit code {code}")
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


def prepare_world(
    out: Path, timings: dict[str, float], progress: bool = True, params: WorldParams | None = None
) -> World:
    """Render the synthetic world (make-demo's default, or `params`), build its shards (with depth) and its
    NYU-protocol test set."""
    world = World.at(out)
    params = dataclasses.replace(params or WorldParams(), progress=progress)
    timings["make-demo"] = _prep_step("make-demo", partial(prep.make_demo, world.root), params)
    recipe = {"raw_root": world.root / "raw", "out_dir": world.shards, "config": demo_build_config()}
    timings["build-shards"] = _prep_step("build-shards", _build_shards, {**recipe, "progress": progress})
    labeled = world.root / "labeled"
    testset = {"labeled": labeled / "nyu_depth_v2_labeled.mat", "splits": labeled / "splits.mat", "out": world.testset}
    timings["build-testset"] = _prep_step("build-testset", _build_nyu_testset, {**testset, "progress": progress})
    preview = prep.PreviewOptions(out_dir=world.shards, out=out / "shards_preview.png")
    timings["preview"] = _prep_step("preview", prep.preview, preview)
    return world


def _prep_step(name: str, run: Callable[[T], int], options: T) -> float:
    """The indoor-prep subcommand `name`'s step (`run_stage`)."""
    return run_stage(f"indoor-prep {name}", f"indoor-prep {name}", run, options, PREP_STOPPED)


def _build_shards(given: dict[str, Any]) -> int:
    """build-shards with the flat `given` values over those of its --config file (`given["config"]`)."""
    return prep.build(options_values(given["config"], given, prep.BUILD_SECTIONS))


def _build_nyu_testset(given: dict[str, Any]) -> int:
    """build-testset nyu with the flat `given` values."""
    return prep.build_testset("nyu", options_values(None, given, prep.NYU_TESTSET_SECTIONS))


def epochs_for(steps: int, samples: int, batch_size: int) -> int:
    """Enough epochs for `steps` steps of full batches (the run then stops at --max-steps)."""
    return max(1, math.ceil(steps / max(samples // batch_size, 1)))


def train_and_evaluate(
    world: World,
    run_dir: Path,
    steps: int,
    recipe: dict[str, Any],
    extra: dict[str, Any],
    timings: dict[str, float],
    label: str,
    progress: bool = True,
) -> dict:
    """Train exactly `steps` steps on the world's shards with `recipe` (TrainConfig fields, written to
    RUN.recipe.json and read as indoor-train's --config; `extra` fields override it), then evaluate on
    the world's test set; returns the mean metrics."""
    recipe_file = run_dir.with_name(run_dir.name + ".recipe.json")
    atomic_write_json(recipe_file, recipe)
    epochs = epochs_for(steps, world.samples(), recipe["batch_size"])
    schedule = {"max_steps": steps, "epochs": epochs, "workers": 1, "log_every": 10, "val_every": max(steps // 4, 1)}
    overrides = {"shards": (str(world.shards),), **schedule, "val_samples": 16, "checkpoint_every": steps, **extra}
    config = resolve_config(recipe_file, overrides)
    timings[f"train ({label})"] = run_stage(
        "indoor-train", f"indoor-train {world.shards}", partial(_train, run_dir, progress), config, TRAIN_STOPPED
    )
    eval_dir = run_dir / "eval"
    scoring = EvalOptions(checkpoint=run_dir, testset=world.testset, out=eval_dir, save_vis=3, no_progress=not progress)
    timings[f"eval ({label})"] = run_stage(
        "indoor-eval", f"indoor-eval {run_dir}", evaluate_checkpoint, scoring, EVAL_STOPPED
    )
    return json.loads((eval_dir / "metrics.json").read_text())["means"]


def _train(run_dir: Path, progress: bool, config: TrainConfig) -> int:
    """A new training run of `config` in `run_dir`, exiting as indoor-train does (130 when a signal stopped it)."""
    summary = train(config, run_dir, progress=progress)
    return 0 if summary.stopped_by != "signal" else 130


def baselines(world: World) -> dict[str, dict]:
    """The constant's and the layout prior's mean metrics on the world's test set."""
    return {
        "constant": constant_baseline(world.testset).means,
        "layout_prior": layout_prior([world.shards], world.testset).means,
    }


def pose_against_truth(world: World, run_dir: Path) -> dict[str, float]:
    """The trained pose net's composed transform against the world's exact poses on its first training
    samples (`studies/diagnostics.read_pose`, through the trained depth, median-scaled to the truth)."""
    state = ckpt.load(ckpt.run_checkpoint_path(run_dir))
    config = ckpt.checkpoint_config(state, run_dir)
    model = SelfSupervisedObjective(config.model, config.loss)
    model.depth_net.load_state_dict(state["depth_net"])
    model.pose_net.load_state_dict(state["pose_net"])
    description = json.loads((world.root / "world.json").read_text())
    data = WorldData.open(world.shards, description["seed"], description["preset"])
    return read_pose(model.pose_net, data, config, depth_net=model.depth_net).as_dict()


@dataclass(frozen=True)
class DemoOptions:
    """What the demo renders and trains, and where it writes."""

    out: Path = option(
        help="demo output folder: new, empty, or an earlier demo's output (replaced)", flag="out", output=True
    )
    seed: int = option(0, help="training seed (initial weights, shuffle, augmentation)")
    world_seed: int = option(0, help="seed of the rendered world (rooms, walks, test rooms)")
    threads: int | None = option(
        None,
        help="torch threads (default: torch's, one per core); float32 rounding differs with the count",
        argtype=positive_int,
    )
    steps: int = option(DEMO_STEPS, help="training steps (exactly)")
    batch_size: int = option(DEMO_TRAINING["batch_size"], help="training batch size")
    image_size: str = option(
        f"{DEMO_TRAINING['image_width']}x{DEMO_TRAINING['image_height']}",
        help="network resolution WxH (multiples of 32)",
    )
    scenes: int | None = option(None, help="training scenes (default: make-demo's)", argtype=positive_int)
    preset: str = option(DEFAULT_PRESET, help="synthetic world (make-demo --preset)", choices=PRESETS)
    force: bool = option(
        False, help="replace OUT even when it is not an earlier demo's output: deletes everything it holds"
    )

    def recipe(self) -> dict[str, Any]:
        """configs/demo.yaml's recipe with this batch size and image size, checked as a TrainConfig."""
        try:
            width, height = parse_size(self.image_size)
        except ValueError as err:
            raise DemoError(str(err)) from None
        recipe = {**DEMO_TRAINING, "batch_size": self.batch_size, "image_width": width, "image_height": height}
        TrainConfig.of(**recipe)  # a ConfigError names a bad size or batch before any work
        return recipe

    def world(self) -> WorldParams:
        """make-demo's world with this preset, seed and (where given) scenes."""
        params = WorldParams(preset=self.preset, seed=self.world_seed)
        return params if self.scenes is None else dataclasses.replace(params, scenes=self.scenes)


def build_parser() -> argparse.ArgumentParser:
    """The demo's parser: one option per `DemoOptions` field (argparse's own usage errors, exit 2)."""
    parser = argparse.ArgumentParser(
        prog="python -m indoordepth.demo",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
    )
    add_section_options(parser, {"demo": DemoOptions}, defaults_in_help=False)
    return parser


def main(argv: list[str] | None = None) -> int:
    """python -m indoordepth.demo: a user error is one line `demo: error: …` and exit 1 (`run_command`)."""
    return run_command("demo", build_parser().parse_args, demo_command, argv)


def demo_command(args: argparse.Namespace) -> int:
    """The demo of the parsed command line: its options checked, then every stage into OUT (`run_demo`)."""
    options = command_options(args, "demo", DemoOptions)
    options.recipe()  # a bad size or batch is named before any work
    if options.steps < 1:
        raise DemoError(f"--steps must be >= 1, got {options.steps}")
    if options.threads is not None:
        torch.set_num_threads(options.threads)
    with demo_folder(options.out, options.force):
        run_demo(options, options.world())
    return 0


def run_demo(options: DemoOptions, world_params: WorldParams) -> None:
    """Every stage into the prepared folder options.out, then the report and summary."""
    timings: dict[str, float] = {}
    recipe = options.recipe()
    world = prepare_world(options.out, timings, params=world_params)
    run_dir = options.out / "run"
    trained = train_and_evaluate(world, run_dir, options.steps, recipe, {"seed": options.seed}, timings, "IndoorDepth")
    rows = {"trained": trained, **baselines(world)}
    pose = pose_against_truth(world, run_dir)
    # The report reads the options as the namespace a parsed command line is.
    report_args = argparse.Namespace(**dataclasses.asdict(options), recipe=recipe)
    report = write_report(options.out, world, rows, report_args, timings, pose)
    summary = {
        "format": SUMMARY_FORMAT,
        "seed": options.seed,
        "world_seed": options.world_seed,
        "threads": torch.get_num_threads(),
        "preset": options.preset,
        "steps": options.steps,
        "batch_size": options.batch_size,
        "image_size": options.image_size,
        "recipe": recipe,
        **{name: {k: row[k] for k in PICK} for name, row in rows.items()},
        "abs_rel_vs_constant": trained["abs_rel"] / rows["constant"]["abs_rel"],
        "abs_rel_reduction_vs_constant": 1 - trained["abs_rel"] / rows["constant"]["abs_rel"],
        "log_depth_correlation": trained["log_corr"],
        "training_health": last_health(options.out / "run" / "metrics.jsonl"),
        "pose_vs_truth": pose,
        "seconds": {**timings, "total": sum(timings.values())},
    }
    atomic_write_json(options.out / "summary.json", summary)
    print(f"\nreport: {report}, summary: {options.out / 'summary.json'} ({sum(timings.values()):.0f} s)")
    health = summary["training_health"]
    if health:
        print(f"training health at {health_line(health)}")
    print(f"pose against the truth: {pose_line(pose)}")
    print(
        f"AbsRel: trained {trained['abs_rel']:.3f}, constant baseline {rows['constant']['abs_rel']:.3f}, "
        f"layout prior {rows['layout_prior']['abs_rel']:.3f}"
    )
