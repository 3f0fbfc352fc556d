"""`make demo` end to end on a tiny world: every stage runs, the report and summary name the figures."""

from __future__ import annotations

import json

import pytest

from indoordepth.config import TrainConfig, read_config_file, resolve_config
from indoordepth.demo.run import DEMO_CONFIG, DEMO_TRAINING, epochs_for, main


@pytest.mark.slow
def test_demo_runs_every_stage_and_writes_the_report_and_summary(tmp_path, capsys):
    out = tmp_path / "demo"
    assert (
        main(
            [
                str(out),
                "--scenes",
                "2",
                "--steps",
                "2",
                "--batch-size",
                "2",
                "--image-size",
                "64x64",
                "--seed",
                "3",
                "--world-seed",
                "5",
            ]
        )
        == 0
    )
    report = (out / "report.md").read_text()
    assert "constant depth, median-scaled" in report and "IndoorDepth on real NYUv2 (paper)" in report
    assert "layout prior" in report
    for picture in ("training_curves.png", "shards_preview.png", "run/eval/vis/worst.png", "run/eval/vis/best.png"):
        assert (out / picture).is_file(), picture
        assert f"]({picture})" in report
    metrics = json.loads((out / "run" / "eval" / "metrics.json").read_text())
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seed"] == 3 and summary["world_seed"] == 5 and summary["steps"] == 2
    assert summary["trained"]["abs_rel"] == metrics["means"]["abs_rel"]
    assert (
        summary["abs_rel_reduction_vs_constant"] == 1 - summary["trained"]["abs_rel"] / summary["constant"]["abs_rel"]
    )
    # A median-scaled constant on these rooms is off by tens of percent, never by ten times.
    assert 0.01 < summary["constant"]["abs_rel"] < 1 and 0.01 < summary["layout_prior"]["abs_rel"] < 1
    # The learning figure comes with the run's health: depth range, pose and loss per stage.
    health = summary["training_health"]
    assert health["step"] == 2 and 0 < health["depth_p05"] <= health["depth_median"] <= health["depth_p95"]
    assert {f"photometric_stage{i}" for i in range(3)} <= set(health) and "Training health at the end" in report
    assert summary["log_depth_correlation"] == metrics["means"]["log_corr"] and "log correlation" in report
    pose = summary["pose_vs_truth"]  # the learnt pose against the world's exact one
    assert (
        -1 <= pose["translation_cosine"] <= 1
        and pose["true_rotation_deg"] > 0
        and "against the world's exact" in report
    )
    assert json.loads((out / "run.recipe.json").read_text())["image_width"] == 64
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == (
        f"AbsRel: trained {summary['trained']['abs_rel']:.3f}, constant baseline "
        f"{summary['constant']['abs_rel']:.3f}, layout prior {summary['layout_prior']['abs_rel']:.3f}"
    )


def test_the_demo_gives_its_runs_enough_epochs_for_every_step_asked() -> None:
    # 256 samples of batch 8 are 32 steps an epoch: 1200 steps need 38 epochs (30, the paper's, stop at 960).
    assert epochs_for(1200, 256, 8) == 38 and epochs_for(2, 2, 2) == 2 and epochs_for(5, 1, 8) == 5


def test_the_demos_recipe_is_a_preset_that_indoor_train_takes() -> None:
    recipe = read_config_file(DEMO_CONFIG)
    assert recipe == DEMO_TRAINING and DEMO_CONFIG.name == "demo.yaml"
    config = resolve_config(DEMO_CONFIG)
    assert config == TrainConfig.of(**DEMO_TRAINING)
    assert (config.data.image_width, config.optim.batch_size, config.model.pose_chain) == (96, 8, "compose")
