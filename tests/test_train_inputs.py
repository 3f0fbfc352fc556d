"""indoor-train: sizes the network can take, a resume only from the run's own checkpoint and only with steps
left to train, and log lines that never continue the progress bar's line."""

from __future__ import annotations

import io
import shutil
import sys
from pathlib import Path

import pytest

from helpers.runs import TINY_TRAIN, TINY_TRAIN_FIELDS, tiny_config
from helpers.shards import TINY_BUILD
from indoordepth.cli.prep import main as prep_cli
from indoordepth.cli.train import main as train_cli
from indoordepth.cli.train import parse as train_parse
from indoordepth.cli.train_options import config_overrides
from indoordepth.config import TrainConfig, config_from_dict
from indoordepth.run import checkpoint as ckpt
from indoordepth.training.objective import SelfSupervisedObjective
from indoordepth.training.runtime import setup_placement
from indoordepth.training.setup import build_train_state

OPTIONS = [*TINY_TRAIN, "--no-verify-shards"]


def error_line(capsys: pytest.CaptureFixture) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("indoor-train: error: "), err
    return err.removeprefix("indoor-train: error: ")


def records(run: Path) -> dict[str, bytes]:
    return {name: (run / name).read_bytes() for name in ("config.json", "run.json", "metrics.jsonl")}


@pytest.fixture(scope="module")
def trained(tiny_raw_root: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """A two-step run on shards with depth (validated when it stops), trained with the progress bar on; the run
    folder (read only: copy it to change it) and what the command wrote, stdout and stderr in one stream."""
    folder = tmp_path_factory.mktemp("trained")
    assert prep_cli(["build-shards", str(tiny_raw_root), str(folder / "shards"), "--with-depth", *TINY_BUILD]) == 0
    terminal = io.StringIO()  # both streams, interleaved as on a terminal
    streams = sys.stdout, sys.stderr
    sys.stdout = sys.stderr = terminal
    try:
        assert train_cli([str(folder / "shards"), "--run", str(folder / "run"), *OPTIONS, "--max-steps", "2"]) == 0
    finally:
        sys.stdout, sys.stderr = streams
    return folder / "run", terminal.getvalue()


@pytest.mark.slow
def test_a_line_logged_while_the_progress_bar_is_drawn_starts_a_line_of_its_own(trained: tuple[Path, str]) -> None:
    _, written = trained
    before, found, _ = written.partition("validation at step 2: AbsRel ")
    assert found, written
    assert before.endswith(("\r", "\n")), repr(before[-80:])  # the bar's line was cleared first


@pytest.mark.parametrize("max_steps", ["2", "1"])
def test_resume_with_max_steps_at_or_below_the_runs_step_is_refused_not_reported_complete(
    trained: tuple[Path, str], max_steps: str, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "run"
    shutil.copytree(trained[0], run)
    before = records(run)
    assert train_cli(["--resume", str(run), "--max-steps", max_steps, "--no-progress"]) == 1
    assert error_line(capsys) == (
        f"cannot resume {run}: it is at step 2, and --max-steps {max_steps} stops it there; give a larger --max-steps"
    )
    assert "training complete" not in capsys.readouterr().out
    assert records(run) == before  # run.json's total_steps untouched


@pytest.mark.slow
def test_resume_of_a_run_that_trained_every_epoch_says_so(
    trained: tuple[Path, str], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "run"
    shutil.copytree(trained[0], run)
    state = ckpt.load(ckpt.run_checkpoint_path(run))
    state.update(epoch=30, batches_done=0)  # as the last epoch's end writes it
    ckpt.save(ckpt.run_checkpoint_path(run), state)
    assert train_cli(["--resume", str(run), "--max-steps", "1000", "--no-progress"]) == 1
    assert error_line(capsys) == (
        f"{run} has trained all its 30 epochs (step 2): nothing left to resume; give a larger --epochs to train on"
    )


@pytest.mark.slow
def test_resume_refuses_a_checkpoint_of_another_run_and_leaves_the_records_as_they_were(
    trained: tuple[Path, str], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "run"
    shutil.copytree(trained[0], run)
    path = ckpt.run_checkpoint_path(run)
    own = ckpt.load(path)
    # What another run, with a residual pose block, on the same shards writes at its first checkpoint.
    other = config_from_dict(own["config"]).replace(residual_blocks=1, stage_weights=(0.0, 1.0))
    objective = SelfSupervisedObjective(other.model, other.loss)
    state = build_train_state(objective, other.optim, setup_placement("cpu", "auto"), None)
    state.step = 1
    ckpt.save_training(path, state, other, {"dataset_sha256": own["dataset_sha256"], "init_from": None})
    before = records(run)
    assert train_cli(["--resume", str(run), "--max-steps", "4", "--no-progress"]) == 1
    err = error_line(capsys)
    assert err.startswith(f"{path} and the records of {run} differ in residual_blocks (checkpoint: 1, config.json: 0)")
    assert err.endswith(
        f"put back this run's own, or start a new run from its weights with --init-from {path} --run NEW"
    )
    assert records(run) == before


@pytest.mark.parametrize("size", ["32x32", "64x32"])
def test_an_image_size_whose_deepest_feature_map_is_below_2x2_is_refused_naming_the_smallest(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, size: str
) -> None:
    assert (
        train_cli(
            [
                str(tiny_shards),
                "--run",
                str(tmp_path / "run"),
                *OPTIONS,
                "--image-size",
                size,
                "--max-steps",
                "1",
                "--no-progress",
            ]
        )
        == 1
    )
    assert error_line(capsys) == (
        f"--image-size {size}: each side must be a multiple of 32 and at least 64 (the "
        "deepest feature map, 1/32 of the image, must be 2x2 or more); the smallest size is "
        "64x64, e.g. 320x256, 160x128"
    )
    assert not (tmp_path / "run").exists()


def test_an_image_size_larger_than_the_shards_is_refused(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert (
        train_cli(
            [
                str(tiny_shards),
                "--run",
                str(tmp_path / "run"),
                *OPTIONS,
                "--image-size",
                "352x256",
                "--max-steps",
                "1",
                "--no-progress",
            ]
        )
        == 1
    )
    assert error_line(capsys) == (
        "--image-size 352x256 is larger than the shards' 320x256: every sample would be "
        "upsampled, adding no detail; give 320x256 or smaller (e.g. 160x128)"
    )
    assert not (tmp_path / "run").exists()


def test_the_tiny_runs_flags_and_its_train_config_are_the_same_run() -> None:
    given = config_overrides(train_parse(["shards", "--run", "run", *TINY_TRAIN]))
    assert given == {"shards": ("shards",), **TINY_TRAIN_FIELDS}
    assert tiny_config("shards") == TrainConfig.of(**given)
