"""Training health: the statistics describe what the networks output; the detector names a collapse."""

from __future__ import annotations

import math

import pytest
import torch

from indoordepth.config import TrainConfig
from indoordepth.model.geometry import pose_vector_to_matrix
from indoordepth.model.losses import photometric_error
from indoordepth.model.view_synthesis import ViewSynthesis
from indoordepth.training.health import MAX_RELATIVE_TRANSLATION, CollapseDetector, health_stats, rotation_degrees
from indoordepth.training.schedule import learning_rate


def chain(translation: float, degrees: float, stages: int = 3) -> ViewSynthesis:
    """A pose chain for a batch of 2 whose every stage moves `translation` along x and turns `degrees` about y."""
    axisangle = torch.tensor([[0.0, math.radians(degrees), 0.0]] * 2)
    t = torch.tensor([[translation, 0.0, 0.0]] * 2)
    transform = pose_vector_to_matrix(axisangle, t)
    return ViewSynthesis(transforms=[transform] * stages, synthesized=[torch.zeros(2, 3, 8, 8)] * stages)


def test_health_stats_report_the_depth_quantiles_and_each_stage_s_motion() -> None:
    depth = torch.linspace(1.0, 3.0, 2 * 8 * 8).reshape(2, 1, 8, 8)
    images = torch.rand(3, 2, 3, 8, 8)
    stats = health_stats(
        depth, [chain(0.1, 2.0), chain(0.1, 2.0)], images[0], [images[1], images[2]], photometric_error
    )
    assert stats["depth_median"].item() == pytest.approx(2.0, abs=0.02)
    assert stats["depth_p05"].item() == pytest.approx(1.1, abs=0.02)
    assert stats["depth_p95"].item() == pytest.approx(2.9, abs=0.02)
    for stage in range(3):
        assert stats[f"pose_t_stage{stage}"].item() == pytest.approx(0.1, rel=1e-5)
        assert stats[f"pose_rot_deg_stage{stage}"].item() == pytest.approx(2.0, rel=1e-4)
    # Three stages of 0.1 m (nearly along x: the rotations are small) over per-image medians 1.5 and 2.5.
    assert stats["relative_translation"].item() == pytest.approx(0.3 * (1 / 1.5 + 1 / 2.5) / 2, rel=0.01)
    identity = photometric_error(images[1], images[0]).mean() + photometric_error(images[2], images[0]).mean()
    assert stats["photometric_identity"].item() == pytest.approx(identity.item(), rel=1e-6)


def test_rotation_degrees_of_a_known_turn() -> None:
    R = pose_vector_to_matrix(torch.tensor([[0.0, 0.0, math.radians(30.0)]]), torch.zeros(1, 3))[:, :3, :3]
    assert rotation_degrees(R).item() == pytest.approx(30.0, rel=1e-5)


HEALTHY = {
    "depth_median": 0.6,
    "relative_translation": 0.03,
    "pose_t_stage0": 0.015,
    "photometric_stage0": 0.30,
    "photometric_stage1": 0.26,
    "photometric_stage2": 0.25,
    "photometric_identity": 0.45,
}


def test_a_healthy_run_raises_no_sign_of_collapse() -> None:
    detector = CollapseDetector(num_stages=3)
    for step, depth in ((1, 3.5), (50, 1.2), (100, 0.58)):
        assert detector.check(step, {**HEALTHY, "depth_median": depth}) == []


def test_the_camera_outrunning_the_depth_is_a_collapse_reported_once() -> None:
    detector = CollapseDetector(num_stages=3)
    assert detector.check(1, HEALTHY) == []
    collapsed = {**HEALTHY, "depth_median": 3.1e-4, "relative_translation": 2.9e3}
    lines = detector.check(10, collapsed)
    assert lines and lines[0].startswith("scale collapse at step 10: the pose network moves the camera")
    assert detector.check(20, collapsed) == []  # said once
    assert not 2.9e3 <= MAX_RELATIVE_TRANSLATION


def test_a_depth_scale_that_runs_away_is_a_collapse() -> None:
    detector = CollapseDetector(num_stages=3)
    detector.check(1, {**HEALTHY, "depth_median": 1.27})
    lines = detector.check(40, {**HEALTHY, "depth_median": 2.4e-6})
    assert len(lines) == 1 and "the depth median went from 1.27 to 2.4e-06" in lines[0]


def test_equal_stages_worse_than_no_motion_are_a_collapse() -> None:
    detector = CollapseDetector(num_stages=3)
    plateau = {
        **HEALTHY,
        "photometric_stage0": 0.755,
        "photometric_stage1": 0.754,
        "photometric_stage2": 0.754,
        "photometric_identity": 0.55,
    }
    lines = detector.check(10, plateau)
    assert len(lines) == 1 and "worse than the unwarped" in lines[0]
    # Equal stages about as good as no motion: the first steps with --pose-chain compose (measured at
    # step 20: 0.5687 against 0.5578). Healthy.
    early = {
        **plateau,
        "photometric_stage0": 0.5687,
        "photometric_stage1": 0.5687,
        "photometric_stage2": 0.5687,
        "photometric_identity": 0.5578,
    }
    assert CollapseDetector(num_stages=3).check(20, early) == []


def test_a_non_finite_reading_is_a_collapse() -> None:
    assert CollapseDetector(num_stages=3).check(5, {**HEALTHY, "relative_translation": math.nan}) != []


def test_the_paper_s_schedule_decays_after_epoch_twenty() -> None:
    config = TrainConfig.of(lr=1e-4)
    assert learning_rate(config.optim, 0, 0, 1000) == 1e-4
    assert learning_rate(config.optim, 900, 19, 1000) == 1e-4
    assert learning_rate(config.optim, 901, 20, 1000) == pytest.approx(1e-5)


def test_the_cosine_schedule_warms_up_then_falls_to_lr_times_decay() -> None:
    config = TrainConfig.of(lr=1e-3, lr_schedule="cosine", lr_warmup_steps=10, lr_decay=0.1)
    rates = [learning_rate(config.optim, step, 0, 100) for step in range(100)]
    assert rates[0] == pytest.approx(1e-4) and rates[0] < rates[5] < rates[9]
    assert all(a >= b for a, b in zip(rates[10:], rates[11:], strict=False))
    assert rates[-1] == pytest.approx(1e-4)
