"""Learning cannot silently break: a collapse is caught, and the model fits one room's frames.

The collapse probe's world is the oblique walk, the others the demo's, at a tiny size; training runs
through the trainer (`train`) and no ground truth reaches the loss, except where a part of the model
is trained alone against the world's exact poses or depth (`training/diagnostics.py`). Thresholds were chosen
from measured seeds with a margin (figures at each constant).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import synthetic_world_shards
from indoordepth.cli.train import main as train_cli
from indoordepth.demo import DEMO_TRAINING
from indoordepth.evaluate.metrics import compute_depth_metrics, log_correlation
from indoordepth.synthetic.world import DEFAULT_PRESET, DEMO_BUILD_OPTIONS
from indoordepth.training import checkpoint
from indoordepth.training.batch import collate, resize_batch
from indoordepth.training.config import TrainConfig
from indoordepth.training.dataset import ShardDataset
from indoordepth.training.diagnostics import WorldData, pose_through_true_depth
from indoordepth.training.objective import SelfSupervisedObjective
from indoordepth.training.trainer import TrainingError, train

DEMO_BUILD = [option for option in DEMO_BUILD_OPTIONS if option != "--with-depth"] + ["--workers", "1"]
ROOM_FRAMES = 14
OVERFIT_STEPS = 100
MIN_LOG_CORRELATION = 0.5
POSE_STEPS = 100
MIN_TRANSLATION_COSINE = 0.95
TRANSLATION_RATIO = (0.6, 1.3)
PHOTOMETRIC_VS_UNWARPED = 0.8
TINY = dict(
    image_width=96,
    image_height=64,
    batch_size=4,
    workers=0,
    log_every=5,
    verify_shards=False,
    val_every=1000,
    val_samples=4,
    seed=0,
)


@pytest.fixture(scope="module")
def two_rooms(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """2 oblique-walk rooms × 6 frames 0.2 s apart, sources ±1 frame: 8 samples (the issue's collapse probe)."""
    return synthetic_world_shards(
        tmp_path_factory.mktemp("two_rooms"),
        preset="oblique",
        scenes=2,
        frames=6,
        seed=0,
        build_options=DEMO_BUILD,
        frame_step=6,
        render_step=2,
    )


def test_the_detector_stops_a_run_whose_scale_collapses_at_lr_2e_3(two_rooms: Path, tmp_path: Path) -> None:
    # Measured (96×64, two threads): at step 5 the camera moves 481× the median depth between frames
    # and the depth median has fallen from 5.06 to 0.003 (at 3e-3: 4e3× at step 5; at 1e-3 this run
    # collapses or not by the float rounding of the first steps).
    config = TrainConfig.of(shards=(str(two_rooms),), lr=2e-3, max_steps=20, on_collapse="stop", **TINY)
    with pytest.raises(TrainingError, match=r"scale collapse at step (5|10): .*stopped by --on-collapse stop"):
        train(config, tmp_path / "run", progress=False, log=lambda line: None)
    assert (tmp_path / "run" / "checkpoints" / "last.pt").is_file()


def test_the_paper_s_learning_rate_trains_the_same_rooms_without_a_sign_of_collapse(
    two_rooms: Path, tmp_path: Path
) -> None:
    # Measured: relative translation 0.0003 → 0.029 over 20 steps (the truth ≈ 0.07), depth median 5.06 → 1.02.
    lines: list[str] = []
    config = TrainConfig.of(shards=(str(two_rooms),), lr=1e-4, max_steps=20, on_collapse="stop", **TINY)
    summary = train(config, tmp_path / "run", progress=False, log=lines.append)
    assert summary.stopped_by == "max_steps" and not [line for line in lines if "collapse" in line]
    assert 0 < summary.last_metrics["relative_translation"] < 0.2


@pytest.fixture(scope="module")
def one_room(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One room of the demo's world × ROOM_FRAMES frames 0.2 s apart, sources ±1 frame."""
    return synthetic_world_shards(
        tmp_path_factory.mktemp("one_room"),
        preset=DEFAULT_PRESET,
        scenes=1,
        frames=ROOM_FRAMES,
        seed=0,
        build_options=DEMO_BUILD,
        frame_step=6,
        render_step=2,
    )


def test_the_demo_recipe_overfits_one_room_depth_ordered_like_the_truth_and_better_than_a_constant(
    one_room: Path, tmp_path: Path
) -> None:
    """Overfit first: the demo's recipe on one room's 12 samples (docs/learning.md, "One room, then many").

    On the room's own frames, without augmentation, a working model orders the depth like the
    truth and beats a median-scaled constant. A collapse fails the run (stop).
    """
    run = tmp_path / "run"
    recipe = tmp_path / "recipe.json"
    recipe.write_text(json.dumps({**DEMO_TRAINING, "image_width": 64, "image_height": 64, "batch_size": 4}))
    assert (
        train_cli(
            [
                str(one_room),
                "--run",
                str(run),
                "--config",
                str(recipe),
                "--max-steps",
                str(OVERFIT_STEPS),
                "--epochs",
                "1000",
                "--workers",
                "0",
                "--log-every",
                "10",
                "--val-every",
                str(OVERFIT_STEPS),
                "--no-verify-shards",
                "--no-progress",
                "--seed",
                "0",
                "--on-collapse",
                "stop",
            ]
        )
        == 0
    )
    state = checkpoint.load(run / "checkpoints" / "last.pt")
    config = checkpoint.checkpoint_config(state, run)
    depth_net = SelfSupervisedObjective(config).eval().depth_net
    depth_net.load_state_dict(state["depth_net"])
    dataset = ShardDataset([one_room], seed=0, augment=False, verify=False)
    batch = resize_batch(collate([dataset[i] for i in range(len(dataset))]), 64, 64)
    with torch.no_grad():
        depth = depth_net(batch.target, torch.linalg.inv(batch.K)).depth
    model, constant, correlation = [], [], []
    for predicted, true in zip(depth, batch.depth, strict=True):
        valid = true > 0
        predicted, true = predicted[valid].double().numpy(), true[valid].double().numpy()
        model.append(compute_depth_metrics(true, predicted * np.median(true) / np.median(predicted))["abs_rel"])
        constant.append(compute_depth_metrics(true, np.full_like(true, np.median(true)))["abs_rel"])
        correlation.append(log_correlation(true, predicted))
    assert np.mean(correlation) >= MIN_LOG_CORRELATION, np.mean(correlation)
    assert np.mean(model) < np.mean(constant), (np.mean(model), np.mean(constant))


@pytest.fixture(scope="module")
def walks(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """16 walks of the demo's world × 3 frames 0.2 s apart: 16 samples."""
    return synthetic_world_shards(
        tmp_path_factory.mktemp("walks"),
        preset=DEFAULT_PRESET,
        scenes=16,
        frames=3,
        seed=0,
        build_options=DEMO_BUILD,
        frame_step=6,
        render_step=2,
    )


def test_the_demo_s_pose_net_alone_finds_the_motion_through_the_true_depth_in_100_steps(walks: Path) -> None:
    """PoseNet alone (the demo's pose options, no residual block) trained by the photometric loss
    through the true depth: the camera's motion found in the first 100 steps (docs/learning.md)."""
    config = TrainConfig.of(**DEMO_TRAINING, residual_blocks=0, stage_weights=(1.0,), seed=0)
    data = WorldData.open(walks, world_seed=0, preset=DEFAULT_PRESET)
    readings = pose_through_true_depth(data, config, steps=POSE_STEPS, read_at=(POSE_STEPS,))[POSE_STEPS]
    assert readings["translation_cosine"] >= MIN_TRANSLATION_COSINE, readings
    assert TRANSLATION_RATIO[0] <= readings["translation_ratio"] <= TRANSLATION_RATIO[1], readings
    assert readings["photometric"] < PHOTOMETRIC_VS_UNWARPED * readings["photometric_unwarped"], readings
