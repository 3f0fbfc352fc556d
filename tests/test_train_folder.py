"""indoor-train as a new user tries it: one live training per folder, no mixed metrics, a full disk,
resuming from another folder, and messages that name the option."""

from __future__ import annotations

import errno
import json
from pathlib import Path

import pytest

from helpers.folders import read_only_folder
from helpers.paths import CONFIGS
from helpers.runs import TINY_TRAIN
from indoordepth.cli.train import main as train_cli
from indoordepth.run import checkpoint as ckpt
from indoordepth.run import folder as run_folder
from indoordepth.run.folder import run_folder_lock

# Tiny but real: 64×64, batch 2 (8 samples: 4 steps an epoch), no residual pose block, every step logged.
OPTIONS = [*TINY_TRAIN, "--log-every", "1", "--no-progress", "--no-verify-shards"]


def error_line(capsys: pytest.CaptureFixture) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("indoor-train: error: "), err
    return err


def metrics(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_a_second_training_into_a_live_run_folder_is_refused(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "run"
    with run_folder_lock(run):  # a training holding the folder
        assert train_cli([str(tiny_shards), "--run", str(run), *OPTIONS, "--max-steps", "1"]) == 1
        assert "another training is running in this folder (pid" in error_line(capsys)
    assert not (run / "metrics.jsonl").exists()
    assert train_cli([str(tiny_shards), "--run", str(run), *OPTIONS, "--max-steps", "1"]) == 0  # released


@pytest.mark.slow
def test_a_new_run_never_appends_to_the_metrics_of_an_interrupted_start(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "run"
    # Killed before its first checkpoint: config and metrics, no checkpoint.
    assert train_cli([str(tiny_shards), "--run", str(run), *OPTIONS, "--max-steps", "1"]) == 0
    ckpt.run_checkpoint_path(run).unlink()
    with (run / "metrics.jsonl").open("a") as f:
        f.write(json.dumps({"step": 99, "loss": 1.0}) + "\n")
    assert train_cli([str(tiny_shards), "--run", str(run), *OPTIONS, "--max-steps", "1", "--lr", "3e-4"]) == 1
    assert "holds the records of a run started with other options (lr)" in error_line(capsys)
    # The same command (options a resume may change aside) starts the run afresh.
    assert train_cli([str(tiny_shards), "--run", str(run), *OPTIONS, "--max-steps", "2"]) == 0
    assert [line["step"] for line in metrics(run) if "loss" in line] == [1, 2]


class FullDiskAfter:
    """A metrics.jsonl that takes `lines` writes, then fails as a full disk does (leaving half a line)."""

    def __init__(self, file, lines: int) -> None:
        self.file, self.left = file, lines

    def write(self, text: str) -> int:
        if self.left == 0:
            self.file.write(text[: len(text) // 2])
            self.file.flush()
            raise OSError(errno.ENOSPC, "No space left on device")
        self.left -= 1
        return self.file.write(text)

    def __getattr__(self, name: str):
        return getattr(self.file, name)


@pytest.mark.slow
def test_a_full_disk_while_logging_is_one_line_and_the_run_resumes_dropping_the_torn_line(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = tmp_path / "run"
    original = run_folder.MetricsLog._open
    monkeypatch.setattr(run_folder.MetricsLog, "_open", lambda self: FullDiskAfter(original(self), lines=2))
    args = [str(tiny_shards), "--run", str(run), *OPTIONS, "--checkpoint-every", "1", "--max-steps", "4"]
    assert train_cli(args) == 1
    assert error_line(capsys).endswith(f"{run / 'metrics.jsonl'}: cannot write (No space left on device)")
    monkeypatch.setattr(run_folder.MetricsLog, "_open", original)
    assert ckpt.load(ckpt.run_checkpoint_path(run))["step"] == 2
    assert train_cli([*args, "--resume", str(run)]) == 0
    assert f"dropped the torn last line of {run / 'metrics.jsonl'}" in capsys.readouterr().out
    assert [line["step"] for line in metrics(run) if "loss" in line] == [1, 2, 3, 4]


@pytest.mark.slow
def test_a_run_started_with_relative_shards_resumes_from_any_folder(
    tiny_shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    work, elsewhere = tmp_path / "work", tmp_path / "elsewhere"
    work.mkdir(), elsewhere.mkdir()
    (work / "shards").symlink_to(tiny_shards)
    monkeypatch.chdir(work)
    assert train_cli(["shards", "--run", "run", *OPTIONS, "--max-steps", "1"]) == 0
    config = json.loads((work / "run" / "config.json").read_text())
    assert config["data"]["shards"] == [str(work / "shards")]
    monkeypatch.chdir(elsewhere)
    assert train_cli(["--resume", str(work / "run"), "--max-steps", "2", "--no-progress"]) == 0
    assert train_cli([str(work / "shards"), "--resume", str(work / "run"), *OPTIONS, "--max-steps", "3"]) == 0
    assert ckpt.load(ckpt.run_checkpoint_path(work / "run"))["step"] == 3


@pytest.mark.slow
def test_resume_names_the_model_option_it_cannot_change(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "run"
    assert train_cli([str(tiny_shards), "--run", str(run), *OPTIONS, "--max-steps", "1"]) == 0
    capsys.readouterr()
    assert train_cli(["--resume", str(run), "--residual-blocks", "1"]) == 1
    assert f"cannot change --residual-blocks when resuming {run}: the run has 0, given 1" in error_line(capsys)


@pytest.mark.slow
def test_init_from_accepts_a_run_folder_like_eval_and_predict(tiny_shards: Path, tmp_path: Path) -> None:
    first, second = tmp_path / "first", tmp_path / "second"
    assert train_cli([str(tiny_shards), "--run", str(first), *OPTIONS, "--max-steps", "1"]) == 0
    assert (
        train_cli([str(tiny_shards), "--run", str(second), *OPTIONS, "--max-steps", "1", "--init-from", str(first)])
        == 0
    )
    record = json.loads((second / "run.json").read_text())["init_from"]
    assert record["path"] == str(ckpt.run_checkpoint_path(first).resolve())


def test_a_preset_with_other_residual_blocks_says_which_stage_weights_to_give(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert (
        train_cli(
            [
                str(tiny_shards),
                "--run",
                str(tmp_path / "run"),
                "--config",
                str(CONFIGS / "plnet.yaml"),
                "--residual-blocks",
                "2",
            ]
        )
        == 1
    )
    assert "give --stage-weights (the authors' for --residual-blocks 2: --stage-weights 0,1,1)" in error_line(capsys)


def test_a_run_folder_under_a_file_is_one_line(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    (tmp_path / "file").write_text("not a folder")
    run = tmp_path / "file" / "run"
    assert train_cli([str(tiny_shards), "--run", str(run), *OPTIONS, "--max-steps", "1"]) == 1
    assert error_line(capsys).endswith(f"{run}: cannot write (Not a directory)")


def test_a_usage_error_is_one_line_and_exit_1_like_the_other_commands(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert train_cli([str(tiny_shards), "--run", str(tmp_path / "run"), "--bogus"]) == 1
    assert error_line(capsys) == "indoor-train: error: unrecognized arguments: --bogus (see indoor-train --help)"
    assert not (tmp_path / "run").exists()


def test_a_device_index_that_is_not_a_number_is_one_line(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert train_cli([str(tiny_shards), "--run", str(tmp_path / "run"), "--device", "cuda:abc"]) == 1
    assert "cuda:abc" in error_line(capsys)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("lr: fast\n", "lr"),
        ("shards: [1, 2]\n", "shards"),
        ("batch_size: 2.5\n", "batch_size"),
        ("amp: maybe\n", "amp"),
    ],
)
def test_a_config_value_of_the_wrong_type_names_the_field(
    tiny_shards: Path, tmp_path: Path, text: str, field: str, capsys: pytest.CaptureFixture
) -> None:
    preset = tmp_path / "preset.yaml"
    preset.write_text(text)
    assert train_cli([str(tiny_shards), "--run", str(tmp_path / "run"), "--config", str(preset)]) == 1
    line = error_line(capsys)
    assert str(preset) in line and field in line, line
    assert not (tmp_path / "run").exists()


def test_a_config_file_naming_one_shard_folder_is_read_as_that_folder(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    preset = tmp_path / "preset.yaml"
    preset.write_text("shards: S\n")  # one folder, not the folders "S"… letter by letter
    assert train_cli(["--run", str(tmp_path / "run"), "--config", str(preset)]) == 1
    assert f"shards: S is not there ({tmp_path / 'S'};" in error_line(capsys)  # the config's folder


def test_a_run_folder_in_a_read_only_folder_is_one_line(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    run = read_only_folder(monkeypatch, tmp_path / "read_only") / "run"
    assert train_cli([str(tiny_shards), "--run", str(run), *OPTIONS, "--max-steps", "1"]) == 1
    assert error_line(capsys) == f"indoor-train: error: {run}: cannot write (Permission denied)"
