"""Does the self-supervised model learn depth? The demo's recipe against the floors: seeds, rooms, and the curve.

Every trained row is the full model (DepthNet + PoseNet with two residual pose blocks, random
initial weights, the demo's recipe `indoordepth.demo.run.DEMO_TRAINING`) trained for exactly `--steps`
steps by `indoordepth.demo.run.train_and_evaluate` and scored with the NYUv2 protocol (per-image median
scaling) on held-out test rooms. No ground truth reaches a trained row's loss. Every row carries the
run's health (the last logging step: depth p05/median/p95, |t| and rotation per stage, photometric
per stage and unwarped) and its pose against the world's exact one.

  seeds study (`--study seeds`, the demo's world, world seeds `--world-seeds`)
    world{W}_seed{S}_threads{T}   training seed S with T torch threads: `make demo` itself for (0, 0, 2)

  rooms study (`--study rooms`: `--room-frames` frames a room, 64 rooms rendered once)
    rooms{N}             trained on the first N rooms only, for --rooms (1 4 16 64): AbsRel on its
                         own training frames (the run's last validation on its shards, with the
                         constant's on the same frames) and on the held-out rooms

  curve study (`--study curve`, world seed 0, training seed 0, `--curve-steps` steps, read every
  `--curve-every` steps)
    full                 the full model (one run, its checkpoints kept and each evaluated)
    known_poses          DepthNet through the true poses (`studies/diagnostics.py`)
    supervised           DepthNet on the true depth
    → `--plot` PNG (test AbsRel against steps, the constant and the layout prior as lines) and the
      ratio (full model's gain over the constant) / (supervised gain) at each reading

Prints one JSON object; the commands' own lines go to stderr. With `--out DIR` the worlds and
finished rows are kept and a rerun skips them. Run:
`.venv/bin/python benchmarks/learning.py --study seeds|rooms|curve [--out DIR]` (a row is about
the demo's training time: 8–9 minutes on 2 idle cores).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

from indoordepth.cli.prep import main as prep_main
from indoordepth.config import TrainConfig
from indoordepth.demo.report import last_health, line_chart, read_metrics
from indoordepth.demo.run import (
    DEMO_STEPS,
    DEMO_TRAINING,
    World,
    pose_against_truth,
    prepare_world,
    run_step,
    train_and_evaluate,
)
from indoordepth.evaluate import evaluate
from indoordepth.evaluate.baselines import constant_baseline, layout_prior
from indoordepth.inference.disparity import network_disparity
from indoordepth.model.depth_net import DepthNet
from indoordepth.pictures import write_png
from indoordepth.run import checkpoint as ckpt
from indoordepth.studies.diagnostics import WorldData, depth_supervised, depth_through_true_poses
from indoordepth.synthetic.world import WorldParams, demo_build_config

PICK = ("abs_rel", "a1", "rmse", "log10", "log_corr")


def picked(metrics: dict) -> dict:
    return {k: metrics[k] for k in PICK}


def trained_row(
    world: World, run_dir: Path, steps: int, extra: dict[str, Any], threads: int, timings: dict[str, float]
) -> dict:
    """Train and evaluate one row (reused when run_dir already holds its evaluation), with its health
    and its pose against the truth."""
    metrics = run_dir / "eval" / "metrics.json"
    if not metrics.is_file():
        torch.set_num_threads(threads)
        train_and_evaluate(world, run_dir, steps, DEMO_TRAINING, extra, timings, run_dir.name, progress=False)
    row = picked(json.loads(metrics.read_text())["means"])
    validations = [line for line in read_metrics(run_dir / "metrics.jsonl") if "val_abs_rel" in line]
    if validations:
        row["train_abs_rel"] = validations[-1]["val_abs_rel"]
    row["health"] = last_health(run_dir / "metrics.jsonl")
    row["pose_vs_truth"] = pose_against_truth(world, run_dir)
    return row


def world_in(folder: Path, params: WorldParams, timings: dict[str, float]) -> World:
    world = World.at(folder)
    return world if world.exists() else prepare_world(folder, timings, progress=False, params=params)


def floors(world: World) -> dict[str, dict]:
    return {
        "layout_prior": picked(layout_prior([world.shards], world.testset).means),
        "constant": picked(constant_baseline(world.testset).means),
    }


def seeds_study(out: Path, args: argparse.Namespace, timings: dict[str, float]) -> dict[str, dict]:
    rows = {}
    for world_seed in args.world_seeds:
        folder = out / f"world{world_seed}"
        world = world_in(folder, WorldParams(seed=world_seed), timings)
        for threads in args.threads:
            for seed in args.seeds:
                name = f"world{world_seed}_seed{seed}_threads{threads}"
                rows[name] = trained_row(world, folder / name, args.steps, {"seed": seed}, threads, timings)
        for name, row in floors(world).items():
            rows[f"world{world_seed}_{name}"] = row
    for name, row in rows.items():
        constant = rows[f"{name.split('_')[0]}_constant"]["abs_rel"]
        row["vs_constant"] = row["abs_rel"] / constant
    return rows


def rooms_study(out: Path, args: argparse.Namespace, timings: dict[str, float]) -> dict[str, dict]:
    folder = out / "rooms_world0"
    world = world_in(folder, WorldParams(scenes=max(args.rooms), frames=args.room_frames), timings)
    rows = floors(world)
    for count in args.rooms:
        shards = folder / f"shards_{count}rooms"
        if not (shards / "manifest.json").is_file():
            names = folder / f"rooms_{count}.txt"
            names.write_text("".join(f"synthetic_{i:04d}\n" for i in range(1, count + 1)))
            timings[f"build-shards ({count} rooms)"] = run_step(
                "indoor-prep",
                prep_main,
                [
                    "build-shards",
                    str(world.root / "raw"),
                    str(shards),
                    "--scenes",
                    str(names),
                    "--config",
                    str(demo_build_config()),
                    "--no-progress",
                ],
            )
        subset = World(world.root, shards, world.testset)
        row = trained_row(
            subset,
            folder / f"rooms{count}",
            args.steps,
            {"seed": 0, "val_samples": 64, "val_shards": (str(shards),)},
            max(args.threads),
            timings,
        )
        row["train_constant_abs_rel"] = constant_on_shards(shards)
        rows[f"rooms{count}"] = row
    for row in rows.values():
        row["vs_constant"] = row["abs_rel"] / rows["constant"]["abs_rel"]
    return rows


def constant_on_shards(shards: Path) -> float:
    """The median-scaled constant's AbsRel on the first 64 training targets (what the run's validation scores)."""
    from indoordepth.training.dataset import ShardDataset

    dataset = ShardDataset([shards], seed=0, augment=False, verify=False)
    errors = []
    for i in range(min(len(dataset), 64)):
        depth = dataset[i].depth
        gt = depth[(depth > 0.01) & (depth < 10)]
        errors.append(((gt.median() - gt).abs() / gt).mean().item())
    return sum(errors) / len(errors)


def test_metrics(depth_net: torch.nn.Module, world: World, size: tuple[int, int]) -> dict[str, float]:
    was_training = depth_net.training
    depth_net.eval()
    result = evaluate(
        lambda images, K: network_disparity(depth_net, images, K, network_size=size), world.testset, progress=False
    )
    depth_net.train(was_training)
    return picked(result.means)


def curve_study(out: Path, args: argparse.Namespace, timings: dict[str, float]) -> dict[str, dict]:
    folder = out / "world0"
    world = world_in(folder, WorldParams(seed=0), timings)
    size = (DEMO_TRAINING["image_width"], DEMO_TRAINING["image_height"])
    read_at = list(range(args.curve_every, args.curve_steps + 1, args.curve_every))
    run_dir = folder / f"curve_full_{args.curve_steps}"
    torch.set_num_threads(max(args.threads))
    if not (run_dir / "eval" / "metrics.json").is_file():
        started = time.perf_counter()
        train_and_evaluate(
            world,
            run_dir,
            args.curve_steps,
            DEMO_TRAINING,
            {"seed": 0, "keep_checkpoints": True, "checkpoint_every": args.curve_every},
            timings,
            "curve full",
            progress=False,
        )
        timings["full"] = time.perf_counter() - started
    full = {}
    for step in read_at:
        state = ckpt.load(ckpt.kept_checkpoint_path(run_dir, step))
        net = DepthNet(TrainConfig().model.num_layers)
        net.load_state_dict(state["depth_net"])
        full[step] = test_metrics(net, world, size)
    description = json.loads((world.root / "world.json").read_text())
    data = WorldData.open(world.shards, description["seed"], description["preset"])
    config = TrainConfig.of(
        **{k: v for k, v in DEMO_TRAINING.items() if not k.startswith("pose_") and k not in ("stage_weights",)},
        residual_blocks=0,
    )
    rows = {"full": {"readings": full}}
    for name, run in (("known_poses", depth_through_true_poses), ("supervised", depth_supervised)):
        started = time.perf_counter()
        rows[name] = {
            "readings": run(data, config, args.curve_steps, read_at, lambda net: test_metrics(net, world, size))
        }
        timings[name] = time.perf_counter() - started
    rows.update(floors(world))
    constant, prior = rows["constant"]["abs_rel"], rows["layout_prior"]["abs_rel"]
    for step in read_at:
        full_gain = constant - rows["full"]["readings"][step]["abs_rel"]
        supervised_gain = constant - rows["supervised"]["readings"][step]["abs_rel"]
        rows["full"]["readings"][step]["gain_over_supervised_gain"] = full_gain / supervised_gain
    if args.plot:
        series = {
            label: [(step, rows[name]["readings"][step]["abs_rel"]) for step in read_at]
            for name, label in (
                ("full", "full model"),
                ("known_poses", "through the true poses"),
                ("supervised", "supervised"),
            )
        }
        series["constant (median-scaled)"] = [(0, constant), (args.curve_steps, constant)]
        series["layout prior"] = [(0, prior), (args.curve_steps, prior)]
        write_png(args.plot, line_chart(series, "test AbsRel (held-out rooms, NYUv2 protocol)", (760, 420)))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--study", choices=("seeds", "rooms", "curve"), required=True)
    parser.add_argument("--steps", type=int, default=DEMO_STEPS, help="training steps of every seeds/rooms row")
    parser.add_argument("--world-seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--threads", type=int, nargs="+", default=[2, 1])
    parser.add_argument("--rooms", type=int, nargs="+", default=[1, 4, 16, 64])
    parser.add_argument("--room-frames", type=int, default=12, help="frames a room in the rooms study")
    parser.add_argument("--curve-steps", type=int, default=1200)
    parser.add_argument("--curve-every", type=int, default=150)
    parser.add_argument("--plot", type=Path, default=None, help="the curve study's PNG (e.g. docs/learning_curve.png)")
    parser.add_argument("--out", type=Path, default=None, help="keep the worlds and runs here (default: a temp dir)")
    args = parser.parse_args()
    start = time.perf_counter()
    timings: dict[str, float] = {}
    study = {"seeds": seeds_study, "rooms": rooms_study, "curve": curve_study}[args.study]
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(sys.stderr):
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        rows = study(out, args, timings)
    print(
        json.dumps(
            {
                "benchmark": "learning",
                "study": args.study,
                "steps": args.steps,
                "recipe": DEMO_TRAINING,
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
