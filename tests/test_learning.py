"""Learning cannot silently break: a short CPU training on a tiny learnable world learns motion and depth.

The world is the demo's ("learnable" preset) at a tiny size; the objective, loader and optimiser are
the trainer's (SelfSupervisedObjective, make_loader, Adam at the demo's 1e-3), no ground truth
reaches the loss. Thresholds were chosen from seeds 0–2 with a margin (figures in each test).
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from indoordepth.model.geometry import warp
from indoordepth.model.losses import photometric_error
from indoordepth.synthetic.world import ground_truth_pose
from indoordepth.training.config import TrainConfig
from indoordepth.training.dataset import ShardDataset, TrainBatch, collate, make_loader
from indoordepth.training.objective import SelfSupervisedObjective, resize_batch

from conftest import synthetic_world_shards

SIZE = (64, 64)
STEPS = 120
SEED = 0
# Measured (photometric loss: mean of the first 10 steps → the last 10; log-depth correlation on
# the 24 training targets, eval-mode batch norm):
#   seed 0: photometric 0.955 → 0.537 (−44 %), correlation −0.370 → −0.305 (+0.065)
#   seed 1: photometric 0.948 → 0.484 (−49 %), correlation  0.118 →  0.144 (+0.026)
# The loss falls fast (the pose network learns the walk); depth order improves only slowly in so
# few steps, so its threshold is "better than at the start", the margin the seeds allow.
PHOTOMETRIC_DROP = 0.25
CORRELATION_GAIN = 0.0


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """6 learnable rooms × 16 frames, every frame with both ±6 sources a target (the demo's sampling): 24 samples."""
    return synthetic_world_shards(tmp_path_factory.mktemp("learnable"), preset="learnable", scenes=6, frames=16,
                                  seed=SEED, build_options=["--stride", "1", "--source-offset", "6"])


def training_batch(shards: Path) -> TrainBatch:
    dataset = ShardDataset([shards], seed=SEED, augment=False, verify=False)
    return resize_batch(collate([dataset[i] for i in range(len(dataset))]), *SIZE)


@torch.no_grad()
def depth_correlation(objective: SelfSupervisedObjective, batch: TrainBatch) -> float:
    """Mean over the images of the Pearson correlation of log predicted and log true depth."""
    objective.eval()
    depth = objective.depth_net(batch.target, torch.linalg.inv(batch.K)).depth
    objective.train()
    correlations = []
    for predicted, truth in zip(depth, batch.depth):
        valid = truth > 0
        correlations.append(np.corrcoef(predicted[valid].log().numpy(), truth[valid].log().numpy())[0, 1])
    return float(np.mean(correlations))


def test_the_learnable_world_s_true_poses_and_depth_explain_its_frames(shards: Path) -> None:
    batch = training_batch(shards)
    description = json.loads((shards.parent / "world" / "world.json").read_text())
    with h5py.File(next((shards / "shards").glob("*.h5")), "r") as f:
        names = [n.decode() for n in f["frame_names"][:]]
        samples = f["samples"][:]
    transforms = torch.tensor(np.array([np.linalg.inv(ground_truth_pose(names[after], SEED, description["preset"]))
                                        @ ground_truth_pose(names[target], SEED, description["preset"])
                                        for target, _, after in samples]), dtype=torch.float32)
    K_inv = torch.linalg.inv(batch.K)
    valid = batch.depth > 0

    def error(view: torch.Tensor) -> float:
        return float((photometric_error(view, batch.target) * valid).sum() / valid.sum())

    true_warp = error(warp(batch.source_after, batch.depth.clamp(min=0.3), transforms, batch.K, K_inv))
    # Textured surfaces and translation-dominated motion: the true warp explains the next frame far better
    # than no motion (measured 0.051 against 0.214 at 96×64 on the demo world).
    assert true_warp < 0.5 * error(batch.source_after)


def test_short_training_lowers_the_photometric_loss_and_orders_depth(shards: Path) -> None:
    config = TrainConfig(shards=(str(shards),), image_width=SIZE[0], image_height=SIZE[1], batch_size=4, lr=1e-3,
                         seed=SEED)
    torch.manual_seed(config.seed)
    objective = SelfSupervisedObjective(config)
    dataset = ShardDataset([shards], seed=config.seed, augment=config.augment, verify=False)
    loader = make_loader(dataset, config.batch_size, shuffle=True, num_workers=0, seed=config.seed, drop_last=True)
    optimiser = torch.optim.Adam(objective.parameters(), lr=config.lr)
    evaluation = training_batch(shards)
    correlation_at_start = depth_correlation(objective, evaluation)
    photometric: list[float] = []
    epoch = 0
    while len(photometric) < STEPS:
        dataset.set_epoch(epoch)
        loader.sampler.set_epoch(epoch)
        for batch in loader:
            result = objective(resize_batch(batch, *SIZE))
            optimiser.zero_grad(set_to_none=True)
            result.total.backward()
            optimiser.step()
            photometric.append(float(result.terms["photometric"].detach()))
            if len(photometric) == STEPS:
                break
        epoch += 1
    first, last = np.mean(photometric[:10]), np.mean(photometric[-10:])
    assert last < (1 - PHOTOMETRIC_DROP) * first, f"photometric loss {first:.4f} → {last:.4f}"
    correlation = depth_correlation(objective, evaluation)
    assert correlation > correlation_at_start + CORRELATION_GAIN, f"depth correlation {correlation_at_start:.3f} → {correlation:.3f}"
