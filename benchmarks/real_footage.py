"""Does the self-supervised model learn depth from real footage? Each part alone, then the whole, on 7-Scenes.

A 7-Scenes sequence (ROOT: frame-NNNNNN.color.jpg, .depth.png and .pose.txt, camera-to-world 4×4,
beside each other; camera-intrinsics.txt) is split by frame number: `--train A:B` frames become
training shards built with the Kinect depth (`indoor-prep build-shards --source 7scenes
--with-depth`, for the supervised ceiling, the layout prior and the pose readings), `--test A:B`
frames a sequence test set (`indoor-prep build-testset sequence`, every `--every`-th frame). The
splits are folders of symlinks under the work folder: no frame is copied.

At equal steps `--steps`, read every `--read-every` steps, each row is scored on the test frames
(the sequence protocol: 0.01 < gt < 10 m, per-image median scaling) against two floors:

  supervised    DepthNet trained on the Kinect depth (`diagnostics.depth_supervised`)
  known_poses   DepthNet trained by the IndoorDepth loss through the sequence's own poses
                (`diagnostics.depth_through_true_poses`)
  pose          PoseNet trained through the Kinect depth (`diagnostics.pose_through_true_depth`):
                its rotation and translation against the poses, no test score
  full          the full self-supervised model, `indoor-train SHARDS --config CONFIG` (its checkpoints
                kept and each scored, with the run's logged health at that step and its pose against
                the sequence's, `diagnostics.read_pose` through the trained depth)
  constant, layout_prior   a median-scaled constant; the training depth's per-pixel median map

Each row's health at a reading: for supervised and known_poses the depth p05 / median / p95 in the
model's own scale on the first training targets; for full the run's logged health at that step
(the batch's depth p05 / median / p95, |t| and rotation per stage, photometric loss per stage and
unwarped) and its pose against the sequence's (translation cosine, rotation error). `gain_over_supervised_gain` is (the
constant's AbsRel − the row's) / (the constant's − the supervised row's) at the same step.

Prints one JSON object; the commands' own lines go to stderr. With `--out DIR` the splits, shards,
test set and finished rows are kept (a row under a hash of everything it depends on) and a rerun
skips them. `--plot PNG` draws test AbsRel against steps; `--pictures DIR` writes the full model's
worst and best test images (real_footage_worst.jpg, real_footage_best.jpg). Run:
`.venv/bin/python benchmarks/real_footage.py ../shared/realdata/7scenes_redkitchen --source 7scenes
--train 0:600 --test 600:700 --steps 300 --source-offset 4 --out /tmp/real_footage --plot
docs/real_footage_curve.png --pictures docs` (docs/learning.md; configs/footage.yaml's recipe on its
`--stride 2 --source-offset 4` shards; the four rows take about 11 minutes of two idle cores: full 5,
supervised 1.5, known_poses 1.5, pose 2.6).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import signal
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from indoordepth.cli.prep import main as prep_main
from indoordepth.cli.train import main as train_main
from indoordepth.config import TrainConfig, parse_size, read_config_file
from indoordepth.demo.report import line_chart, read_metrics
from indoordepth.demo.run import epochs_for, run_step
from indoordepth.evaluate import evaluate
from indoordepth.evaluate.baselines import constant_baseline, layout_prior
from indoordepth.files import atomic_write_json
from indoordepth.inference.disparity import network_disparity
from indoordepth.model.depth_net import DepthNet
from indoordepth.pictures import write_png
from indoordepth.run import checkpoint as ckpt
from indoordepth.studies.diagnostics import (
    WorldData,
    depth_supervised,
    depth_through_true_poses,
    pose_through_true_depth,
    read_pose,
)
from indoordepth.training.objective import SelfSupervisedObjective

ROOT_DIR = Path(__file__).resolve().parents[1]
PICK = ("abs_rel", "a1", "rmse", "log10", "log_corr")
ROWS = ("supervised", "known_poses", "pose", "full")
POSE_SUFFIX = ".pose.txt"
COLOUR_SUFFIX = ".color."
JPEG_QUALITY = 80
CURVES = (("full", "full model"), ("known_poses", "through the recorded poses"), ("supervised", "supervised"))


def picked(metrics: dict) -> dict:
    return {k: metrics[k] for k in PICK}


def frame_range(text: str) -> range:
    """'A:B' → range(A, B) of frame numbers."""
    start, stop = (int(part) for part in text.split(":"))
    return range(start, stop)


def split_folder(root: Path, frames: range, folder: Path) -> Path:
    """`folder` mirroring ROOT with symlinks: its top-level files (the intrinsics) and, in each sequence
    folder, the files of the frames numbered in `frames` (frame-NNNNNN.*)."""
    for pose in sorted(root.rglob(f"frame-*{POSE_SUFFIX}")):
        number = int(pose.name.removeprefix("frame-").removesuffix(POSE_SUFFIX))
        if number not in frames:
            continue
        for file in pose.parent.glob(pose.name.removesuffix(POSE_SUFFIX) + ".*"):
            link = folder / file.relative_to(root)
            link.parent.mkdir(parents=True, exist_ok=True)
            if not link.is_symlink():
                link.symlink_to(file.resolve())
    for file in root.iterdir():
        if file.is_file() and not (folder / file.name).is_symlink():
            (folder / file.name).symlink_to(file.resolve())
    return folder


def sequence_pose(root: Path) -> Callable[[str], np.ndarray]:
    """A shard frame name (`frames/frame-000123.color.jpg`, relative to ROOT) → the camera-to-world 4×4
    pose in the `.pose.txt` beside its colour file."""

    def pose_of(name: str) -> np.ndarray:
        stem = name.split(COLOUR_SUFFIX)[0]
        return np.loadtxt(root / (stem + POSE_SUFFIX)).reshape(4, 4)

    return pose_of


def depth_health(depth_net: DepthNet, data: WorldData, size: tuple[int, int]) -> dict[str, float]:
    """The depth's p05 / median / p95 in the model's own scale on the first training targets."""
    was_training = depth_net.training
    depth_net.eval()
    with torch.no_grad():
        batch = data.measured_batch(size)
        depth = depth_net(batch.target, torch.linalg.inv(batch.K)).depth
    depth_net.train(was_training)
    p05, median, p95 = torch.quantile(depth.flatten(), torch.tensor([0.05, 0.5, 0.95]))
    return {"depth_p05": float(p05), "depth_median": float(median), "depth_p95": float(p95)}


def test_metrics(
    depth_net: torch.nn.Module, testset: Path, size: tuple[int, int], out_dir: Path | None = None
) -> dict[str, float]:
    """The depth net on the test frames at network size `size` (W, H); with `out_dir`, its worst and best
    images too (vis/worst.png, vis/best.png)."""
    was_training = depth_net.training
    depth_net.eval()
    result = evaluate(
        lambda images, K: network_disparity(depth_net, images, K, network_size=size),
        testset,
        progress=False,
        out_dir=out_dir,
        save_vis=2 if out_dir is not None else 0,
        replace=True,
    )
    depth_net.train(was_training)
    return picked(result.means)


class Footage:
    """The splits, shards and test set of one benchmark, in its work folder."""

    def __init__(self, args: argparse.Namespace, work: Path, timings: dict[str, float]) -> None:
        self.args = args
        self.train_root = split_folder(args.root, frame_range(args.train), work / f"train_{args.train}")
        self.shards = work / f"shards_{args.train}_stride{args.stride}_offset{args.source_offset}"
        self.testset = work / f"test_{args.test}_every{args.every}.h5"
        if not (self.shards / "manifest.json").is_file():
            timings["build-shards"] = run_step(
                "indoor-prep",
                prep_main,
                [
                    "build-shards",
                    "--source",
                    args.source,
                    str(self.train_root),
                    str(self.shards),
                    "--with-depth",
                    "--stride",
                    args.stride,
                    "--source-offset",
                    args.source_offset,
                    "--no-progress",
                ],
            )
        if not self.testset.is_file():
            timings["build-testset"] = run_step(
                "indoor-prep",
                prep_main,
                [
                    "build-testset",
                    "sequence",
                    "--source",
                    args.source,
                    str(args.root),
                    str(self.testset),
                    "--every",
                    str(args.every),
                    "--frames",
                    args.test,
                    "--no-progress",
                ],
            )
        self.data = WorldData.with_poses(self.shards, sequence_pose(self.train_root))

    def samples(self) -> int:
        return json.loads((self.shards / "manifest.json").read_text())["totals"]["samples"]


def recipe(args: argparse.Namespace) -> dict[str, Any]:
    """The config file's fields, the image size and seed of the command line over them."""
    values = read_config_file(args.config)
    if args.image_size:
        values["image_width"], values["image_height"] = parse_size(args.image_size)
    return values | {"seed": args.seed}


def diagnostic_row(name: str, footage: Footage, config: TrainConfig, read_at: list[int]) -> dict:
    """One of the parts alone (supervised, known_poses, pose), read at read_at."""
    size = (config.data.image_width, config.data.image_height)
    if name == "pose":
        return {"readings": pose_through_true_depth(footage.data, config, footage.args.steps, read_at)}
    run = depth_supervised if name == "supervised" else depth_through_true_poses
    readings = run(
        footage.data,
        config,
        footage.args.steps,
        read_at,
        lambda net: test_metrics(net, footage.testset, size) | depth_health(net, footage.data, size),
    )
    return {"readings": readings}


def full_row(footage: Footage, values: dict[str, Any], run_dir: Path, read_at: list[int]) -> dict:
    """The full model trained by indoor-train, each kept checkpoint scored, with the run's health then
    and its pose against the sequence's; the last one's evaluation (worst and best test images) in
    RUN/test."""
    args = footage.args
    recipe_file = run_dir.with_name(run_dir.name + ".recipe.json")
    atomic_write_json(recipe_file, values)
    if not ckpt.run_checkpoint_path(run_dir).is_file():
        run_step(
            "indoor-train",
            train_main,
            [
                str(footage.shards),
                "--run",
                str(run_dir),
                "--config",
                str(recipe_file),
                "--max-steps",
                str(args.steps),
                "--epochs",
                str(epochs_for(args.steps, footage.samples(), values["batch_size"])),
                "--workers",
                "1",
                "--log-every",
                "10",
                "--val-every",
                str(args.read_every),
                "--val-samples",
                "16",
                "--keep-checkpoints",
                "--checkpoint-every",
                str(args.read_every),
                "--no-progress",
            ],
        )
    logged = {record["step"]: record for record in read_metrics(run_dir / "metrics.jsonl") if "depth_median" in record}
    readings = {}
    for step in read_at:
        state = ckpt.load(ckpt.kept_checkpoint_path(run_dir, step))
        config = ckpt.checkpoint_config(state, run_dir)
        model = SelfSupervisedObjective(config.model, config.loss)
        model.depth_net.load_state_dict(state["depth_net"])
        model.pose_net.load_state_dict(state["pose_net"])
        size = (config.data.image_width, config.data.image_height)
        health = {
            key: value
            for key, value in logged.get(step, {}).items()
            if key.startswith(("depth_", "pose_", "photometric_", "relative_"))
        }
        readings[step] = {
            **test_metrics(model.depth_net, footage.testset, size, run_dir / "test" if step == read_at[-1] else None),
            "health": health,
            "pose_vs_truth": read_pose(model.pose_net, footage.data, config, depth_net=model.depth_net).as_dict(),
        }
    return {"readings": readings}


def digest(key: dict[str, Any]) -> str:
    """A short hash of what a row depends on."""
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:12]


def int_keys(mapping: dict[str, Any]) -> dict[Any, Any]:
    """A row read back from JSON: its steps' keys as ints again."""
    return {int(k) if k.isdigit() else k: v for k, v in mapping.items()}


def as_jpeg(png: Path, jpg: Path) -> None:
    """The evaluation's image grid (PNG) as a JPEG of about 100 KB."""
    cv2.imwrite(str(jpg), cv2.imread(str(png)), [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])


def plot(rows: dict[str, dict], read_at: list[int], steps: int, png: Path) -> None:
    series = {
        label: [(step, rows[name]["readings"][step]["abs_rel"]) for step in read_at]
        for name, label in CURVES
        if name in rows
    }
    for name, label in (("constant", "constant (median-scaled)"), ("layout_prior", "layout prior")):
        series[label] = [(0, rows[name]["abs_rel"]), (steps, rows[name]["abs_rel"])]
    write_png(png, line_chart(series, "test AbsRel, 7-Scenes redkitchen frames 600-699", (760, 420)))


def study(work: Path, args: argparse.Namespace, timings: dict[str, float]) -> dict[str, dict]:
    footage = Footage(args, work, timings)
    values = recipe(args)
    config = TrainConfig.of(**values)
    read_at = list(range(args.read_every, args.steps + 1, args.read_every))
    key = {"recipe": values, "steps": args.steps, "read_at": read_at, "shards": footage.shards.name}
    key |= {"testset": footage.testset.name, "threads": args.threads}
    rows: dict[str, dict] = {
        "constant": picked(constant_baseline(footage.testset).means),
        "layout_prior": picked(layout_prior([footage.shards], footage.testset).means),
    }
    tags = {name: f"{name}_{digest(key | {'row': name})}" for name in args.rows}
    for name, tag in tags.items():
        started = time.perf_counter()
        path = work / "rows" / f"{tag}.json"
        if path.is_file():
            rows[name] = json.loads(path.read_text(), object_hook=int_keys)
        else:
            if name == "full":
                rows[name] = full_row(footage, values, work / tag, read_at)
            else:
                rows[name] = diagnostic_row(name, footage, config, read_at)
            atomic_write_json(path, rows[name])
        timings[name] = time.perf_counter() - started
    constant = rows["constant"]["abs_rel"]
    for name in ("full", "known_poses"):
        if name in rows and "supervised" in rows:
            for step in read_at:
                supervised_gain = constant - rows["supervised"]["readings"][step]["abs_rel"]
                gain = constant - rows[name]["readings"][step]["abs_rel"]
                rows[name]["readings"][step]["gain_over_supervised_gain"] = gain / supervised_gain
    for name in ("full", "known_poses", "supervised"):
        for reading in rows.get(name, {}).get("readings", {}).values():
            reading["vs_constant"] = reading["abs_rel"] / constant
    if args.plot:
        plot(rows, read_at, args.steps, args.plot)
    if args.pictures and "full" in rows:
        args.pictures.mkdir(parents=True, exist_ok=True)
        for which in ("worst", "best"):
            as_jpeg(work / tags["full"] / "test" / "vis" / f"{which}.png", args.pictures / f"real_footage_{which}.jpg")
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("root", type=Path, help="the 7-Scenes sequence (frame-NNNNNN.* files, camera-intrinsics.txt)")
    parser.add_argument("--source", choices=("7scenes",), required=True, help="the footage's layout")
    parser.add_argument("--train", default="0:600", help="training frames A:B")
    parser.add_argument("--test", default="600:700", help="test frames A:B")
    parser.add_argument("--every", type=int, default=1, help="every N-th test frame")
    parser.add_argument("--steps", type=int, default=300, help="training steps of every row")
    parser.add_argument("--read-every", type=int, default=100, help="read every row every N steps")
    parser.add_argument("--config", type=Path, default=ROOT_DIR / "configs" / "footage.yaml")
    parser.add_argument("--image-size", default=None, help="WxH over the config's")
    parser.add_argument("--stride", default="2", help="build-shards --stride (frames, or seconds as 0.1s)")
    parser.add_argument("--source-offset", default="4", help="build-shards --source-offset (frames, 0.33s or auto)")
    parser.add_argument("--rows", nargs="+", choices=ROWS, default=list(ROWS))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--plot", type=Path, default=None, help="the curve PNG (e.g. docs/real_footage_curve.png)")
    parser.add_argument("--pictures", type=Path, default=None, help="folder for the full model's worst/best JPEGs")
    parser.add_argument("--out", type=Path, default=None, help="keep splits, shards and rows (default: a temp dir)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(sys.stderr):
        work = args.out or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        rows = study(work, args, timings)
    print(
        json.dumps(
            {
                "benchmark": "real_footage",
                "root": str(args.root),
                "train": args.train,
                "test": args.test,
                "stride": args.stride,
                "source_offset": args.source_offset,
                "steps": args.steps,
                "recipe": recipe(args),
                "cores": os.cpu_count(),
                "rows": rows,
                "seconds": {**timings, "total": time.perf_counter() - start},
            },
            indent=1,
            default=float,
        )
    )


if __name__ == "__main__":
    # Stopped by SIGTERM (timeout, a cancelled job), exit as Ctrl-C would: the `with` blocks remove the scratch.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    main()
