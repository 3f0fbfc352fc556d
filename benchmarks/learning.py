"""Does the self-supervised model learn depth? The demo's recipe against the floors, across seeds and rooms.

Every trained row is the full model (DepthNet + PoseNet with two residual pose blocks, random
initial weights, the demo's recipe `indoordepth.demo.DEMO_TRAINING`) trained for `--steps` steps
and scored with the NYUv2 protocol (per-image median scaling) on held-out test rooms:

  seeds study (`--study seeds`, the demo's world: `make-demo` defaults, world seed `--world-seed`)
    seed{S}_threads{T}   training seed S with T torch threads, for --seeds × --threads
    paper_recipe         the paper's optimisation and loss at the demo's batch, size and steps
                         (Adam 1e-4, no warm-up, the step schedule, rewarp, stage weights 0,1,1,
                         the smoothness, plane and line terms; seed 0)
    layout_prior, constant   no network (indoordepth/evaluate/baselines.py)

  rooms study (`--study rooms`: `--room-frames` frames a room, 64 rooms rendered once)
    rooms{N}             trained on the first N rooms only, for --rooms (1 4 16 64): AbsRel on its
                         own training frames ("train_abs_rel", the run's last validation on its
                         shards, with the constant's on the same frames) and on the held-out rooms

No ground truth reaches a trained row's loss. Prints one JSON object (every row with its AbsRel
reduction against the constant). With `--out DIR` the worlds and finished rows are kept and a
rerun skips them. Run: `.venv/bin/python benchmarks/learning.py --study seeds|rooms [--out DIR]`
(about 7 minutes a row on 2 idle cores at the defaults).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import torch

from indoordepth.cli.prep import main as prep_main
from indoordepth.demo import DEMO_BATCH, DEMO_SIZE, DEMO_STEPS, World, prepare_world, run_step, train_and_evaluate
from indoordepth.evaluate.baselines import constant_baseline, layout_prior
from indoordepth.report import read_metrics
from indoordepth.synthetic.world import DEMO_BUILD_OPTIONS

PICK = ("abs_rel", "a1", "rmse", "log10")
# The paper's settings for every option the demo's recipe changes (the demo's --lr-warmup-steps,
# --lr-schedule, --stage-weights, --pose-chain, --pose-input-downsample and loss weights).
PAPER_RECIPE = ["--lr", "1e-4", "--lr-warmup-steps", "0", "--lr-schedule", "step", "--stage-weights", "0,1,1",
                "--pose-chain", "rewarp", "--pose-input-downsample", "1", "--smoothness-weight", "0.2",
                "--plane-weight", "2.0", "--line-weight", "0.5"]


def picked(metrics: dict) -> dict:
    return {k: metrics[k] for k in PICK}


def trained_row(world: World, run_dir: Path, args: argparse.Namespace, extra: list[str], threads: int,
                timings: dict[str, float]) -> dict:
    """Train and evaluate one row (reused when run_dir already holds its evaluation)."""
    metrics = run_dir / "eval" / "metrics.json"
    if not metrics.is_file():
        torch.set_num_threads(threads)
        train_and_evaluate(world, run_dir, args.steps, args.batch_size, args.image_size, extra, timings,
                           run_dir.name, progress=False)
    row = picked(json.loads(metrics.read_text())["means"])
    validations = [line for line in read_metrics(run_dir / "metrics.jsonl") if "val_abs_rel" in line]
    if validations:
        row["train_abs_rel"] = validations[-1]["val_abs_rel"]
    return row


def world_in(folder: Path, world_args: list[str], timings: dict[str, float]) -> World:
    world = World(folder / "world", folder / "shards", folder / "nyu_test.h5")
    if (world.shards / "manifest.json").is_file() and world.testset.is_file():
        return world
    return prepare_world(folder, timings, progress=False, world_args=world_args)


def seeds_study(out: Path, args: argparse.Namespace, timings: dict[str, float]) -> dict[str, dict]:
    world = world_in(out / f"world{args.world_seed}", ["--seed", str(args.world_seed)], timings)
    rows = {}
    for threads in args.threads:
        for seed in args.seeds:
            name = f"seed{seed}_threads{threads}"
            rows[name] = trained_row(world, out / f"world{args.world_seed}" / name, args, ["--seed", str(seed)],
                                     threads, timings)
    if not args.no_paper_recipe:
        rows["paper_recipe"] = trained_row(world, out / f"world{args.world_seed}" / "paper_recipe", args,
                                           ["--seed", "0", *PAPER_RECIPE], max(args.threads), timings)
    rows["layout_prior"] = picked(layout_prior([world.shards], world.testset).means)
    rows["constant"] = picked(constant_baseline(world.testset).means)
    return rows


def rooms_study(out: Path, args: argparse.Namespace, timings: dict[str, float]) -> dict[str, dict]:
    folder = out / f"rooms_world{args.world_seed}"
    world = world_in(folder, ["--seed", str(args.world_seed), "--scenes", str(max(args.rooms)),
                              "--frames", str(args.room_frames)], timings)
    rows = {"constant": picked(constant_baseline(world.testset).means)}
    for count in args.rooms:
        shards = folder / f"shards_{count}rooms"
        if not (shards / "manifest.json").is_file():
            names = folder / f"rooms_{count}.txt"
            names.write_text("".join(f"synthetic_{i:04d}\n" for i in range(1, count + 1)))
            timings[f"build-shards ({count} rooms)"] = run_step("indoor-prep", prep_main, [
                "build-shards", str(world.root / "raw"), str(shards), "--scenes", str(names), *DEMO_BUILD_OPTIONS,
                "--no-progress"])
        subset = World(world.root, shards, world.testset)
        row = trained_row(subset, folder / f"rooms{count}", args,
                          ["--seed", "0", "--val-samples", "64", "--val-shards", str(shards)], max(args.threads),
                          timings)
        row["train_constant_abs_rel"] = constant_on_shards(shards)
        rows[f"rooms{count}"] = row
    return rows


def constant_on_shards(shards: Path) -> float:
    """The median-scaled constant's AbsRel on the first 64 training targets (what the run's validation scores)."""
    from indoordepth.training.dataset import ShardDataset

    dataset = ShardDataset([shards], seed=0, augment=False, verify=False)
    errors = []
    for i in range(min(len(dataset), 64)):
        depth = dataset[i].depth
        valid = (depth > 0.01) & (depth < 10)
        gt = depth[valid]
        errors.append(((gt.median() - gt).abs() / gt).mean().item())
    return sum(errors) / len(errors)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--study", choices=("seeds", "rooms"), required=True)
    parser.add_argument("--steps", type=int, default=DEMO_STEPS, help="training steps of every trained row")
    parser.add_argument("--batch-size", type=int, default=DEMO_BATCH)
    parser.add_argument("--image-size", default=DEMO_SIZE)
    parser.add_argument("--world-seed", type=int, default=0)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--threads", type=int, nargs="+", default=[2, 1])
    parser.add_argument("--no-paper-recipe", action="store_true", help="skip the paper_recipe row")
    parser.add_argument("--rooms", type=int, nargs="+", default=[1, 4, 16, 64])
    parser.add_argument("--room-frames", type=int, default=12, help="frames a room in the rooms study")
    parser.add_argument("--out", type=Path, default=None, help="keep the worlds and runs here (default: a temp dir)")
    args = parser.parse_args()
    start = time.perf_counter()
    timings: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        rows = (seeds_study if args.study == "seeds" else rooms_study)(out, args, timings)
    constant = rows["constant"]["abs_rel"]
    for row in rows.values():
        row["abs_rel_reduction_vs_constant"] = 1 - row["abs_rel"] / constant
    print(json.dumps({"benchmark": "learning", "study": args.study, "world_seed": args.world_seed,
                      "steps": args.steps, "batch_size": args.batch_size, "image_size": args.image_size,
                      "cores": os.cpu_count(), "rows": rows,
                      "seconds": {**timings, "total": time.perf_counter() - start}}, indent=1))


if __name__ == "__main__":
    main()
