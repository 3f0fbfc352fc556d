"""Where does a short CPU run lose depth? Each part of the self-supervised model, in the same budget.

On the synthetic world every pose and depth is known, so the model can be taken apart. Every row
trains for `--steps` steps of the demo's batch, size and learning rate, from random weights, on the
demo world's shards, and is scored on its held-out test rooms (NYUv2 protocol, median scaling):

  supervised     DepthNet trained on the ground-truth depth (scale-invariant log loss, λ = 0.85):
                 the most this network learns of these rooms in the budget.
  known_poses    DepthNet trained by the IndoorDepth loss (SSIM′ photometric, smoothness, plane,
                 line) through the ground-truth poses instead of a PoseNet. A loss-sign, K or
                 warp-direction bug fails here; "train_abs_rel" is its depth on training frames.
  pose_net       PoseNet (no residual blocks) trained by the photometric loss through the
                 ground-truth depth: its rotation error against the true rotation between the
                 frames (predicting no motion scores exactly the true rotation).
  pose_net_supervised  the same PoseNet fitted directly to the ground-truth poses (squared error
                 of [R | t]): whether the network can learn motion at all in the budget.
  layout_prior   no network: the per-pixel median of the training depth maps, each divided by its median.
  constant       a median-scaled constant depth.

Prints one JSON object. Run: `.venv/bin/python benchmarks/learning_diagnostics.py [--steps N]
[--preset learnable|nyu-like]` (~15 min on 2 cores at the defaults).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import torch
from torch import Tensor

from indoordepth.demo import DEMO_BATCH, DEMO_LR, DEMO_SIZE, DEMO_STEPS, World, prepare_world
from indoordepth.evaluate import evaluate
from indoordepth.evaluate.baselines import constant_baseline, layout_prior
from indoordepth.inference import network_disparity
from indoordepth.model.geometry import backproject, warp
from indoordepth.model.losses import LossFrames, photometric_error
from indoordepth.model.view_synthesis import ViewSynthesis, synthesize_views
from indoordepth.synthetic.world import DEFAULT_PRESET, PRESETS, ground_truth_pose
from indoordepth.training.config import TrainConfig
from indoordepth.training.batch import TrainBatch, collate, resize_batch
from indoordepth.training.dataset import ShardDataset, make_loader
from indoordepth.training.health import rotation_degrees
from indoordepth.training.objective import SelfSupervisedObjective

@dataclass
class Setup:
    """What every row shares: the (augmented) training set, the same without augmentation, the test set,
    the ground-truth transforms of every sample (before, after) and the training budget."""

    dataset: ShardDataset
    plain: ShardDataset
    testset: Path
    transforms: tuple[Tensor, Tensor]
    config: TrainConfig
    steps: int
    batch_size: int
    lr: float

    @property
    def size(self) -> tuple[int, int]:
        return self.config.data.image_width, self.config.data.image_height


MIRROR = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))  # x ↦ −x: a pose seen in flipped images
EVAL_TRAIN_SAMPLES = 64
POSE_EVAL_SAMPLES = 64


def ground_truth_transforms(dataset: ShardDataset, seed: int, preset: str) -> tuple[Tensor, Tensor]:
    """T_{t→s} (N, 4, 4) of every sample's source before and after, in the dataset's sample order."""
    before, after = [], []
    for reader in dataset.readers:
        with h5py.File(reader.path, "r") as f:
            names = [n.decode() for n in f["frame_names"][:]]
            for t, b, a in f["samples"][:]:
                pose = {i: ground_truth_pose(names[i], seed, preset) for i in (t, b, a)}
                before.append(np.linalg.inv(pose[b]) @ pose[t])
                after.append(np.linalg.inv(pose[a]) @ pose[t])
    return torch.tensor(np.array(before), dtype=torch.float32), torch.tensor(np.array(after), dtype=torch.float32)


def batch_transforms(table: Tensor, batch: TrainBatch) -> Tensor:
    """The ground-truth transforms of a batch, mirrored where its samples are flipped."""
    transforms = table[batch.index]
    return torch.where(batch.flipped[:, None, None], MIRROR @ transforms @ MIRROR, transforms)


def train_steps(params: Iterable[Tensor], loss_fn: Callable[[TrainBatch], Tensor], setup: Setup) -> float:
    """Adam on loss_fn over shuffled, augmented batches for the budget; returns the mean loss of the last 20 steps."""
    loader = make_loader(setup.dataset, setup.batch_size, shuffle=True, num_workers=0, seed=setup.config.runtime.seed,
                         drop_last=True)
    optimiser = torch.optim.Adam(params, lr=setup.lr)
    losses: list[float] = []
    epoch = 0
    while len(losses) < setup.steps:
        setup.dataset.set_epoch(epoch)
        loader.sampler.set_epoch(epoch)
        for batch in loader:
            loss = loss_fn(resize_batch(batch, *setup.size))
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            losses.append(loss.item())
            if len(losses) == setup.steps:
                break
        epoch += 1
    return float(np.mean(losses[-20:]))


def depth_metrics(depth_net: torch.nn.Module, setup: Setup, final_loss: float) -> dict[str, float]:
    """Test-set AbsRel and δ1, AbsRel on training frames, and the final training loss."""
    depth_net.eval()
    result = evaluate(lambda images, K: network_disparity(depth_net, images, K, network_size=setup.size),
                      setup.testset, progress=False)
    depth_net.train()
    return {"abs_rel": result.means["abs_rel"], "a1": result.means["a1"],
            "train_abs_rel": train_frames_abs_rel(depth_net, setup), "final_loss": final_loss}


def first_plain_batch(setup: Setup, count: int) -> TrainBatch:
    return resize_batch(collate([setup.plain[i] for i in range(min(count, len(setup.plain)))]), *setup.size)


@torch.no_grad()
def train_frames_abs_rel(depth_net: torch.nn.Module, setup: Setup) -> float:
    """Median-scaled AbsRel on the first training targets (no augmentation), where depth is known."""
    depth_net.eval()
    batch = first_plain_batch(setup, EVAL_TRAIN_SAMPLES)
    depth = depth_net(batch.target, torch.linalg.inv(batch.K)).depth
    errors = []
    for pred, gt in zip(depth, batch.depth):
        valid = gt > 0
        pred, gt = pred[valid], gt[valid]
        pred = pred * (gt.median() / pred.median())
        errors.append(((pred - gt).abs() / gt).mean().item())
    depth_net.train()
    return float(np.mean(errors))


def supervised(setup: Setup) -> dict:
    torch.manual_seed(setup.config.runtime.seed)
    model = SelfSupervisedObjective(setup.config)

    def loss_fn(batch: TrainBatch) -> Tensor:
        depth = model.depth_net(batch.target_aug, torch.linalg.inv(batch.K)).depth
        valid = batch.depth > 0
        log_ratio = torch.log(depth[valid].clamp(min=1e-3)) - torch.log(batch.depth[valid])
        return (log_ratio ** 2).mean() - 0.85 * log_ratio.mean() ** 2

    return depth_metrics(model.depth_net, setup, train_steps(model.depth_net.parameters(), loss_fn, setup))


def known_poses(setup: Setup) -> dict:
    torch.manual_seed(setup.config.runtime.seed)
    model = SelfSupervisedObjective(setup.config)

    def loss_fn(batch: TrainBatch) -> Tensor:
        K_inv = torch.linalg.inv(batch.K)
        depth = model.depth_net(batch.target_aug, K_inv)
        frames = LossFrames(target=batch.target, sources=(batch.source_before, batch.source_after),
                            plane_keysets=batch.plane_keysets, line_keysets=batch.line_keysets,
                            plane_valid=batch.plane_valid, line_valid=batch.line_valid)
        transforms = [batch_transforms(table, batch) for table in setup.transforms]
        chains = [ViewSynthesis(transforms=[T], synthesized=[warp(source, depth.depth, T, batch.K, K_inv)])
                  for source, T in zip(frames.sources, transforms)]
        return model.loss(frames, depth, chains, backproject(depth.depth, K_inv)).total

    return depth_metrics(model.depth_net, setup, train_steps(model.depth_net.parameters(), loss_fn, setup))


def pose_net(setup: Setup) -> dict:
    torch.manual_seed(setup.config.runtime.seed)
    model = SelfSupervisedObjective(setup.config)

    def synthesized(batch: TrainBatch, source: Tensor, source_aug: Tensor, before: bool) -> Tensor:
        K_inv = torch.linalg.inv(batch.K)
        points = backproject(batch.depth.clamp(min=0.5), K_inv)
        chain = synthesize_views(model.pose_net, batch.target_aug, source_aug, points, batch.K,
                                 setup.config.model.pose_chain, source_colour=source, source_before=before)
        return chain.synthesized[-1]

    def loss_fn(batch: TrainBatch) -> Tensor:
        valid = (batch.depth > 0).float()
        return sum((photometric_error(synthesized(batch, s, s_aug, before), batch.target) * valid).mean()
                   for s, s_aug, before in ((batch.source_before, batch.source_before_aug, True),
                                            (batch.source_after, batch.source_after_aug, False)))

    return pose_errors(model.pose_net, setup, train_steps(model.pose_net.parameters(), loss_fn, setup))


def pose_net_supervised(setup: Setup) -> dict:
    torch.manual_seed(setup.config.runtime.seed)
    model = SelfSupervisedObjective(setup.config)

    def loss_fn(batch: TrainBatch) -> Tensor:
        return sum(((model.pose_net(batch.target_aug, source, 0, before)
                     - batch_transforms(table, batch))[:, :3] ** 2).mean()
                   for source, table, before in zip((batch.source_before_aug, batch.source_after_aug),
                                                    setup.transforms, (True, False)))

    return pose_errors(model.pose_net, setup, train_steps(model.pose_net.parameters(), loss_fn, setup))


@torch.no_grad()
def pose_errors(net: torch.nn.Module, setup: Setup, final_loss: float) -> dict[str, float]:
    """Rotation error (degrees) and translation-direction cosine of the target→later-source pose on the
    first training samples, against the true rotation (the error of predicting no motion)."""
    net.eval()
    batch = first_plain_batch(setup, POSE_EVAL_SAMPLES)
    predicted = net(batch.target, batch.source_after, 0, source_before=False)
    truth = batch_transforms(setup.transforms[1], batch)
    error = rotation_degrees(predicted[:, :3, :3].transpose(1, 2) @ truth[:, :3, :3])
    cosine = torch.nn.functional.cosine_similarity(predicted[:, :3, 3], truth[:, :3, 3], dim=1)
    net.train()
    return {"true_rotation_deg": rotation_degrees(truth[:, :3, :3]).mean().item(),
            "rotation_error_deg": error.mean().item(), "translation_direction_cosine": cosine.mean().item(),
            "final_loss": final_loss}


ROWS = {"supervised": supervised, "known_poses": known_poses, "pose_net": pose_net,
        "pose_net_supervised": pose_net_supervised}


def diagnostic_rows(world: World, steps: int, batch_size: int, size: tuple[int, int], lr: float,
                    timings: dict[str, float], names: tuple[str, ...] = ("known_poses", "supervised")) -> dict[str, dict]:
    """The named rows (see the module docstring) on a prepared world, each in the same budget."""
    description = json.loads((world.root / "world.json").read_text())
    config = TrainConfig.of(image_width=size[0], image_height=size[1], residual_blocks=0)
    dataset = ShardDataset([world.shards], seed=config.runtime.seed, verify=False)
    setup = Setup(dataset, ShardDataset([world.shards], seed=config.runtime.seed, augment=False, verify=False),
                  world.testset, ground_truth_transforms(dataset, description["seed"], description["preset"]),
                  config, steps, batch_size, lr)
    rows = {}
    for name in names:
        started = time.perf_counter()
        rows[name] = ROWS[name](setup)
        timings[name] = time.perf_counter() - started
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=DEMO_STEPS, help="training steps of each row")
    parser.add_argument("--batch-size", type=int, default=DEMO_BATCH)
    parser.add_argument("--image-size", default=DEMO_SIZE)
    parser.add_argument("--lr", type=float, default=float(DEMO_LR))
    parser.add_argument("--preset", choices=PRESETS, default=DEFAULT_PRESET, help="synthetic world")
    parser.add_argument("--out", type=Path, default=None, help="keep the world here (default: a temp dir)")
    args = parser.parse_args()
    size = tuple(int(v) for v in args.image_size.split("x"))
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        timings: dict[str, float] = {}
        world = prepare_world(out, timings, progress=False, world_args=["--preset", args.preset])
        rows = diagnostic_rows(world, args.steps, args.batch_size, size, args.lr, timings, tuple(ROWS))
        pick = ("abs_rel", "a1", "rmse", "log10")
        rows["layout_prior"] = {k: layout_prior([world.shards], world.testset).means[k] for k in pick}
        rows["constant"] = {k: constant_baseline(world.testset).means[k] for k in pick}
    for name in ("supervised", "known_poses", "layout_prior"):
        rows[name]["abs_rel_reduction_vs_constant"] = 1 - rows[name]["abs_rel"] / rows["constant"]["abs_rel"]
    print(json.dumps({"benchmark": "learning_diagnostics", "preset": args.preset, "steps": args.steps,
                      "batch_size": args.batch_size, "image_size": args.image_size, "lr": args.lr,
                      "cores": os.cpu_count(), **rows, "seconds": {**timings, "total": time.perf_counter() - start}},
                     indent=1))


if __name__ == "__main__":
    main()
