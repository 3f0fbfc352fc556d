"""Does the self-supervised model learn depth? Every row on the same held-out test rooms, in the demo's budget.

On the learnable synthetic world (`make-demo --preset learnable`, the demo's) each row trains for
`--steps` steps of the demo's batch, size, learning rate and sampling, from random weights, and is
scored on the world's held-out test rooms (NYUv2 protocol, per-image median scaling):

  indoordepth_seed0, indoordepth_seed1   the full model (DepthNet + PoseNet with 2 residual pose
                     blocks, the IndoorDepth loss, the authors' temporal pose input order), two seeds
  indoordepth_target_first               the same, seed 0, with the target-first pose input order
  plnet              the PLNet baseline: --residual-blocks 0 --ssim-k 1
  known_poses        DepthNet trained by the same loss through the ground-truth poses (the ceiling of
                     the pose network's part; benchmarks/learning_diagnostics.py)
  supervised         DepthNet trained on the ground-truth depth (the ceiling of the network in the budget)
  layout_prior       no network: the per-pixel median of the training depth maps
  constant           a median-scaled constant depth

No ground truth reaches the self-supervised rows' loss. Then the NYU-like world (`--preset
nyu-like`, hand-held rotation-heavy motion, low-texture walls), with the same settings: the full
model, PLNet, the layout prior and the constant (`--no-nyu-like` skips it).

Target: the full model's AbsRel at least 30 % below the constant's and below the layout prior's,
for both seeds, on the learnable world. Prints one JSON object; writes `--png` (training curves of
every trained row: photometric loss and validation AbsRel on training rooms).
Run: `.venv/bin/python benchmarks/learning.py [--steps N] [--rows ...] [--out DIR] [--png learning_curves.png]`
(about 50 minutes on 2 cores at the defaults). With `--out DIR`, a rerun reuses the worlds and every
row already trained with the same settings, so rows can also be run in separate processes.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from learning_diagnostics import diagnostic_rows, layout_prior  # noqa: E402

from indoordepth.demo import (  # noqa: E402
    DEMO_BATCH,
    DEMO_LR,
    DEMO_SIZE,
    DEMO_STEPS,
    World,
    constant_baseline,
    prepare_world,
    train_and_evaluate,
)
from indoordepth.report import read_metrics, write_curves  # noqa: E402
from indoordepth.training.dataset import ShardDataset  # noqa: E402

PICK = ("abs_rel", "a1", "rmse", "log10")


OPTIONS = {"indoordepth_seed0": {"seed": 0}, "indoordepth_seed1": {"seed": 1},
           "indoordepth_target_first": {"seed": 0, "pose_input_order": "target-first"},
           "plnet": {"seed": 0, "residual_blocks": 0, "ssim_k": 1.0}}
DIAGNOSTIC = ("known_poses", "supervised")
ROWS = (*OPTIONS, *DIAGNOSTIC)


def finished_run(run_dir: Path, expected: dict) -> dict | None:
    """The metrics of a run already trained and evaluated with the same settings (a rerun skips it)."""
    metrics, config = run_dir / "eval" / "metrics.json", run_dir / "config.json"
    if not (metrics.is_file() and config.is_file()):
        return None
    saved = json.loads(config.read_text())
    if any(saved.get(key) != value for key, value in expected.items()):
        return None
    return json.loads(metrics.read_text())["means"]


def self_supervised_rows(world: World, out: Path, names: list[str], args: argparse.Namespace,
                         weights: list[str], timings: dict[str, float]) -> dict[str, dict]:
    """Train and evaluate each named self-supervised row; returns name → metrics."""
    width, height = (int(v) for v in args.image_size.split("x"))
    rows = {}
    for name in names:
        options = {"residual_blocks": 2, "ssim_k": 5.0, "pose_input_order": "temporal", **OPTIONS[name]}
        expected = {**options, "max_steps": args.steps, "batch_size": args.batch_size, "image_width": width,
                    "image_height": height, "lr": float(DEMO_LR),
                    "encoder_weights": str(args.encoder_weights) if weights else None}
        metrics = finished_run(out / name, expected)
        if metrics is None:
            flags = [item for key, value in options.items() for item in (f"--{key.replace('_', '-')}", str(value))]
            metrics = train_and_evaluate(world, out / name, args.steps, args.batch_size, args.image_size,
                                         [*flags, *weights], timings, name, progress=False)
        rows[name] = {k: metrics[k] for k in PICK}
    return rows


def world_of(folder: Path, preset: str, timings: dict[str, float]) -> World:
    """The world in `folder`: built by an earlier run of this benchmark, else rendered and prepared now."""
    world = World(folder / "world", folder / "shards", folder / "nyu_test.h5")
    built = (world.root / "world.json").is_file() and (world.shards / "manifest.json").is_file() and world.testset.is_file()
    if built and json.loads((world.root / "world.json").read_text()).get("preset") == preset:
        return world
    return prepare_world(folder, timings, progress=False, world_args=["--preset", preset])


def baselines(world: World) -> dict[str, dict]:
    constant = constant_baseline(world.testset)
    prior = layout_prior(ShardDataset([world.shards], seed=0, verify=False), world.testset)
    return {"layout_prior": prior, "constant": {k: constant[k] for k in PICK}}


def with_reductions(rows: dict[str, dict]) -> dict[str, dict]:
    """Each row plus its AbsRel reduction against the constant (positive = better than the constant)."""
    constant = rows["constant"]["abs_rel"]
    return {name: {**row, "abs_rel_reduction_vs_constant": 1 - row["abs_rel"] / constant}
            for name, row in rows.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=DEMO_STEPS, help="training steps of every trained row")
    parser.add_argument("--batch-size", type=int, default=DEMO_BATCH)
    parser.add_argument("--image-size", default=DEMO_SIZE)
    parser.add_argument("--encoder-weights", type=Path, default=None,
                        help="torchvision resnet18 ImageNet state dict (.pth) for both encoders (default: random init)")
    parser.add_argument("--rows", nargs="+", choices=ROWS, default=list(ROWS),
                        help="learnable-world rows to train (the baselines are always computed)")
    parser.add_argument("--no-nyu-like", action="store_true", help="skip the NYU-like world's rows")
    parser.add_argument("--out", type=Path, default=None, help="keep the worlds and runs here (default: a temp dir)")
    parser.add_argument("--png", type=Path, default=Path("learning_curves.png"), help="training curves picture")
    args = parser.parse_args()
    weights = ["--encoder-weights", str(args.encoder_weights)] if args.encoder_weights else []
    start = time.perf_counter()
    timings: dict[str, float] = {}
    report: dict = {"benchmark": "learning", "steps": args.steps, "batch_size": args.batch_size,
                    "image_size": args.image_size, "lr": float(DEMO_LR), "cores": os.cpu_count(),
                    "encoder_weights": str(args.encoder_weights) if args.encoder_weights else None}
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        learnable = world_of(out / "learnable", "learnable", timings)
        trained = [name for name in args.rows if name in OPTIONS]
        rows = self_supervised_rows(learnable, out / "learnable", trained, args, weights, timings)
        size = tuple(int(v) for v in args.image_size.split("x"))
        diagnostics = tuple(name for name in args.rows if name in DIAGNOSTIC)
        if diagnostics:
            rows |= diagnostic_rows(learnable, args.steps, args.batch_size, size, float(DEMO_LR), timings, diagnostics)
        rows |= baselines(learnable)
        report["learnable"] = with_reductions(rows)
        curves = {name: read_metrics(out / "learnable" / name / "metrics.jsonl") for name in trained}
        if not args.no_nyu_like:
            nyu_like = world_of(out / "nyu_like", "nyu-like", timings)
            rows = self_supervised_rows(nyu_like, out / "nyu_like", ["indoordepth_seed0", "plnet"], args, weights,
                                        timings)
            report["nyu_like"] = with_reductions(rows | baselines(nyu_like))
            curves["nyu-like indoordepth_seed0"] = read_metrics(out / "nyu_like" / "indoordepth_seed0" / "metrics.jsonl")
        write_curves(curves, args.png)
    full = [report["learnable"][name] for name in ("indoordepth_seed0", "indoordepth_seed1") if name in report["learnable"]]
    report["target"] = {
        "abs_rel_reduction_vs_constant": 0.30,
        "met": len(full) == 2 and all(row["abs_rel_reduction_vs_constant"] >= 0.30
                                      and row["abs_rel"] < report["learnable"]["layout_prior"]["abs_rel"] for row in full)}
    report["png"] = str(args.png)
    report["seconds"] = {**timings, "total": time.perf_counter() - start}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
