"""Where does a short CPU run lose depth? Each part of the self-supervised model alone, in the demo's budget.

On the synthetic world every pose and depth is known, so the model can be taken apart
(`indoordepth/studies/diagnostics.py`). Every row trains from random weights on the demo world's
shards at the demo's batch, size and learning-rate schedule (warm-up, cosine over the row's steps),
logs its readings at `--read-at` steps, and prints them:

  pose_net             PoseNet trained by the photometric loss through the ground-truth depth:
                       translation-direction cosine, rotation error (and its ratio to the true
                       rotation: predicting no motion scores 1), |t| / |t_true|, and the photometric
                       error against the true pose's and the unwarped one's; one row per --seeds.
  pose_net_supervised  the same PoseNet fitted to the ground-truth transforms.
  known_poses          DepthNet through the ground-truth poses with the IndoorDepth loss: test
                       AbsRel (NYUv2 protocol, median scaling, held-out rooms) at each reading.
  known_poses_photometric  the same with the photometric loss only (no smoothness, plane, line).
  known_poses_paper_pixel  the same with the paper's weights and --smoothness-per-paper-pixel (α_sm
                       scaled by width / 320, so a pixel step weighs as at the paper's 320×256).
  supervised           DepthNet trained on the ground-truth depth (scale-invariant log loss).
  layout_prior, constant   no network (indoordepth/evaluate/baselines.py).

The pose rows take the demo's pose options (`indoordepth.demo`'s recipe) unless --paper-pose is
given (Monodepth2's output scales, the pose net seeing flipped frames, one learning rate).

    .venv/bin/python benchmarks/learning_diagnostics.py --rows pose_net --seeds 0 1 2 --steps 200
    .venv/bin/python benchmarks/learning_diagnostics.py --rows known_poses supervised --steps 300

Prints one JSON object; `--out DIR` keeps the world (a rerun reuses it).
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

import torch

from indoordepth.config import TrainConfig, parse_size
from indoordepth.demo.run import DEMO_STEPS, DEMO_TRAINING, World, prepare_world
from indoordepth.evaluate import evaluate
from indoordepth.evaluate.baselines import constant_baseline, layout_prior
from indoordepth.inference.disparity import network_disparity
from indoordepth.model.depth_net import DepthNet
from indoordepth.studies.diagnostics import (
    WorldData,
    depth_supervised,
    depth_through_true_poses,
    pose_supervised,
    pose_through_true_depth,
)
from indoordepth.synthetic.world import WorldParams

PICK = ("abs_rel", "a1", "log_corr")
DEMO_POSE_OPTIONS = {k: v for k, v in DEMO_TRAINING.items() if k.startswith("pose_")}
SCHEDULE = ("lr_warmup_steps", "lr_schedule")  # every row follows the demo's
POSE_ROWS = {"pose_net": pose_through_true_depth, "pose_net_supervised": pose_supervised}
DEPTH_LOSS = {
    "known_poses": {},
    "known_poses_photometric": {"smoothness_weight": 0.0, "plane_weight": 0.0, "line_weight": 0.0},
    "known_poses_paper_pixel": {"smoothness_per_paper_pixel": True},
    "supervised": {},
}


def test_reader(testset: Path, size: tuple[int, int]):
    """read(depth_net) → the test set's picked means, the network in eval mode for the reading."""

    def read(depth_net: DepthNet) -> dict[str, float]:
        depth_net.eval()
        result = evaluate(
            lambda images, K: network_disparity(depth_net, images, K, network_size=size), testset, progress=False
        )
        depth_net.train()
        return {k: result.means[k] for k in PICK}

    return read


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--rows", nargs="+", default=["pose_net", "known_poses", "supervised"], choices=[*POSE_ROWS, *DEPTH_LOSS]
    )
    parser.add_argument("--steps", type=int, default=DEMO_STEPS, help="training steps of each row")
    parser.add_argument(
        "--read-at",
        type=int,
        nargs="+",
        default=None,
        help="steps at which to read (default: 25 50 100 200 and the last)",
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds of the pose rows")
    parser.add_argument("--batch-size", type=int, default=DEMO_TRAINING["batch_size"])
    parser.add_argument("--image-size", default=f"{DEMO_TRAINING['image_width']}x{DEMO_TRAINING['image_height']}")
    parser.add_argument("--lr", type=float, default=DEMO_TRAINING["lr"], help="Adam rate of the depth rows")
    parser.add_argument("--paper-pose", action="store_true", help="the pose rows with the paper's pose options")
    parser.add_argument("--world-seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--out", type=Path, default=None, help="keep the world here (default: a temp dir)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    read_at = sorted(set(args.read_at or [s for s in (25, 50, 100, 200) if s < args.steps] + [args.steps]))
    size = parse_size(args.image_size)
    start = time.perf_counter()
    # The commands' and evaluations' lines go to stderr: stdout is the JSON.
    with tempfile.TemporaryDirectory() as tmp, contextlib.redirect_stdout(sys.stderr):
        out = args.out or Path(tmp)
        timings: dict[str, float] = {}
        world = World.at(out)
        if not world.exists():
            world = prepare_world(out, timings, progress=False, params=WorldParams(seed=args.world_seed))
        description = json.loads((world.root / "world.json").read_text())
        data = WorldData.open(world.shards, description["seed"], description["preset"])
        base = dict(
            image_width=size[0],
            image_height=size[1],
            batch_size=args.batch_size,
            lr=args.lr,
            **{k: DEMO_TRAINING[k] for k in SCHEDULE},
        )
        pose_options = {} if args.paper_pose else DEMO_POSE_OPTIONS
        rows: dict[str, dict] = {}
        for name in args.rows:
            started = time.perf_counter()
            if name in POSE_ROWS:
                for seed in args.seeds:
                    config = TrainConfig.of(**base, residual_blocks=0, seed=seed, **pose_options)
                    rows[f"{name}_seed{seed}"] = {"readings": POSE_ROWS[name](data, config, args.steps, read_at)}
            else:
                config = TrainConfig.of(**base, residual_blocks=0, **DEPTH_LOSS[name])
                run = depth_supervised if name == "supervised" else depth_through_true_poses
                rows[name] = {"readings": run(data, config, args.steps, read_at, test_reader(world.testset, size))}
            timings[name] = time.perf_counter() - started
        constant = constant_baseline(world.testset).means
        rows["layout_prior"] = {k: layout_prior([world.shards], world.testset).means[k] for k in PICK}
        rows["constant"] = {k: constant[k] for k in PICK}
    for row in rows.values():
        for reading in row.get("readings", {}).values():
            if "abs_rel" in reading:
                reading["vs_constant"] = reading["abs_rel"] / constant["abs_rel"]
    print(
        json.dumps(
            {
                "benchmark": "learning_diagnostics",
                "world_seed": args.world_seed,
                "steps": args.steps,
                "batch_size": args.batch_size,
                "image_size": args.image_size,
                "depth_lr": args.lr,
                "pose_options": pose_options,
                "threads": torch.get_num_threads(),
                "cores": os.cpu_count(),
                "rows": rows,
                "seconds": {**timings, "total": time.perf_counter() - start},
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    # Stopped by SIGTERM (timeout, a cancelled job), exit as Ctrl-C would: the `with` blocks remove the scratch.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    main()
