"""Learning cannot silently break: a collapse is caught, and each half of the model learns alone.

The collapse probe's world is the oblique walk, the others the demo's, at a tiny size. The collapse
runs go through the trainer (`train`); the pose network and the depth network are then each
trained alone against the world's exact depth or poses (`studies/diagnostics.py`). Thresholds
were chosen from measured runs with a margin (figures beside each test).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.runs import train_config
from helpers.worlds import synthetic_world_shards
from indoordepth.config import TrainConfig
from indoordepth.demo.run import DEMO_TRAINING
from indoordepth.evaluate.metrics import compute_depth_metrics, log_correlation
from indoordepth.inference.model_file import load_depth_net
from indoordepth.studies.diagnostics import WorldData, depth_through_true_poses, pose_through_true_depth
from indoordepth.synthetic.world import DEFAULT_PRESET, demo_build_config
from indoordepth.training.batch import collate, resize_batch
from indoordepth.training.dataset import ShardDataset
from indoordepth.training.trainer import TrainingError, TrainSummary, train

pytestmark = pytest.mark.slow

DEMO_BUILD = ["--config", str(demo_build_config()), "--workers", "1"]
WALKS_DEPTH_STEPS = 200
FULL_MODEL_STEPS = 150
MIN_LOG_CORRELATION = 0.3
MAX_ABS_REL_VS_CONSTANT = 0.95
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
    """2 oblique-walk rooms × 6 frames 0.2 s apart, sources ±1 frame: 8 samples (the collapse probe)."""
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
    config = train_config(two_rooms, lr=2e-3, max_steps=20, on_collapse="stop", **TINY)
    with pytest.raises(TrainingError, match=r"scale collapse at step (5|10): .*stopped by --on-collapse stop"):
        train(config, tmp_path / "run", progress=False, log=lambda line: None)
    assert (tmp_path / "run" / "checkpoints" / "last.pt").is_file()


@pytest.fixture(scope="module")
def paper_lr_run(two_rooms: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[TrainSummary, list[str], Path]:
    """20 steps of the two rooms at the paper's learning rate, 1e-4: (summary, log lines, run folder)."""
    lines: list[str] = []
    run = tmp_path_factory.mktemp("paper_lr") / "run"
    config = train_config(two_rooms, lr=1e-4, max_steps=20, on_collapse="stop", **TINY)
    return train(config, run, progress=False, log=lines.append), lines, run


def logged(run: Path) -> list[dict[str, float]]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def test_the_paper_s_learning_rate_trains_the_same_rooms_without_a_sign_of_collapse(
    paper_lr_run: tuple[TrainSummary, list[str], Path],
) -> None:
    # Measured (96×64, one thread): the loss 1.58 → 1.25 over 20 steps, relative translation
    # 0.0003 → 0.049 (the truth ≈ 0.07), depth median 5.06 → 0.73; the detector stays quiet.
    summary, lines, run = paper_lr_run
    assert summary.stopped_by == "max_steps" and not [line for line in lines if "collapse" in line]
    assert 0 < summary.last_metrics["relative_translation"] < 0.2
    losses = [line["loss"] for line in logged(run) if "loss" in line]
    assert losses[-1] < 0.9 * losses[0], losses


@pytest.mark.xfail(
    strict=True,
    reason="measured at step 20: validation log correlation -0.62 (AbsRel 0.366); 20 steps train the loss, not "
    "the depth's order",
)
def test_the_paper_s_learning_rate_orders_the_two_rooms_depth_like_the_truth_in_20_steps(
    paper_lr_run: tuple[TrainSummary, list[str], Path],
) -> None:
    _, _, run = paper_lr_run
    validation = [line for line in logged(run) if "val_log_corr" in line]
    assert validation and validation[-1]["val_log_corr"] >= MIN_LOG_CORRELATION, validation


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


def room_scores(depth_net: torch.nn.Module, shards: Path) -> dict[str, float]:
    """The depth net on the room's own frames (no augmentation): mean median-scaled AbsRel, the
    constant's, and the log correlation with the truth."""
    depth_net.eval()
    dataset = ShardDataset([shards], seed=0, augment=False, verify=False)
    batch = collate([dataset[i] for i in range(len(dataset))])
    batch = resize_batch(batch, DEMO_TRAINING["image_width"], DEMO_TRAINING["image_height"])
    assert batch.depth is not None
    with torch.no_grad():
        depth = depth_net(batch.target, torch.linalg.inv(batch.K)).depth
    depth_net.train()
    model, constant, correlation = [], [], []
    for predicted, true in zip(depth, batch.depth, strict=True):
        valid = true > 0
        predicted, true = predicted[valid].double().numpy(), true[valid].double().numpy()
        model.append(compute_depth_metrics(true, predicted * np.median(true) / np.median(predicted))["abs_rel"])
        constant.append(compute_depth_metrics(true, np.full_like(true, np.median(true)))["abs_rel"])
        correlation.append(log_correlation(true, predicted))
    return {
        "abs_rel": float(np.mean(model)),
        "constant": float(np.mean(constant)),
        "log_corr": float(np.mean(correlation)),
    }


def test_the_depth_net_through_the_true_poses_of_16_walks_orders_their_depth_like_the_truth(walks: Path) -> None:
    """The depth half of the model alone (docs/learning.md, "One room, then many"): the demo's
    DepthNet and the paper's IndoorDepth loss, warped by the 16 walks' exact poses for 200 steps.
    On the walks' own frames it orders the depth like the truth and beats a median-scaled
    constant (measured with the demo's flat depth start: log correlation 0.52, AbsRel 0.147 against
    0.185; at 100 steps 0.34 and 0.165)."""
    config = TrainConfig.of(**{**DEMO_TRAINING, "batch_size": 4, "seed": 0})
    data = WorldData.open(walks, world_seed=0, preset=DEFAULT_PRESET)
    scores = depth_through_true_poses(
        data, config, WALKS_DEPTH_STEPS, (WALKS_DEPTH_STEPS,), lambda net: room_scores(net, walks)
    )[WALKS_DEPTH_STEPS]
    assert scores["log_corr"] >= MIN_LOG_CORRELATION, scores
    assert scores["abs_rel"] < MAX_ABS_REL_VS_CONSTANT * scores["constant"], scores


def test_the_full_model_on_16_walks_orders_their_depth_like_the_truth(walks: Path, tmp_path: Path) -> None:
    """The whole model with the demo's recipe (its flat depth start included), trained by `train`
    on the 16 walks for 150 steps, pose network and all: on the walks' own frames it orders the
    depth like the truth and beats a median-scaled constant (measured: log correlation 0.38, AbsRel
    0.168 against the constant's 0.185; one room alone is not reached, docs/learning.md section 3)."""
    config = train_config(walks, **{**DEMO_TRAINING, **TINY, "max_steps": FULL_MODEL_STEPS, "epochs": 1000})
    summary = train(config, tmp_path / "run", progress=False, log=lambda line: None)
    assert summary.step == FULL_MODEL_STEPS
    depth_net, _, _ = load_depth_net(tmp_path / "run" / "checkpoints" / "last.pt")
    scores = room_scores(depth_net, walks)
    assert scores["log_corr"] >= MIN_LOG_CORRELATION, scores
    assert scores["abs_rel"] < MAX_ABS_REL_VS_CONSTANT * scores["constant"], scores


def test_the_demo_s_pose_net_alone_finds_the_motion_through_the_true_depth_in_100_steps(walks: Path) -> None:
    """PoseNet alone (the demo's pose options, no residual block) trained by the photometric loss
    through the true depth: the camera's motion found in the first 100 steps (docs/learning.md)."""
    config = TrainConfig.of(**{**DEMO_TRAINING, "residual_blocks": 0, "stage_weights": (1.0,), "seed": 0})
    data = WorldData.open(walks, world_seed=0, preset=DEFAULT_PRESET)
    readings = pose_through_true_depth(data, config, steps=POSE_STEPS, read_at=(POSE_STEPS,))[POSE_STEPS]
    assert readings["translation_cosine"] >= MIN_TRANSLATION_COSINE, readings
    assert TRANSLATION_RATIO[0] <= readings["translation_ratio"] <= TRANSLATION_RATIO[1], readings
    assert readings["photometric"] < PHOTOMETRIC_VS_UNWARPED * readings["photometric_unwarped"], readings
