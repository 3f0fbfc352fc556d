"""What `--resume` and `indoor-eval` say about a run that cannot be resumed or scored: in words (no
Python `None`), naming the running training's pid, the command that starts a run again, and the
record that disagrees with the checkpoint."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from helpers.runs import TINY_TRAIN
from helpers.testsets import make_nyu_testset
from indoordepth.cli import eval as eval_cli
from indoordepth.cli.train import main as train_cli
from indoordepth.files import hold_lock
from indoordepth.run import checkpoint as ckpt


def error_line(capsys: pytest.CaptureFixture[str], prog: str) -> str:
    """The one `PROG: error:` line of the last command, without its head."""
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"{prog}: error: "), err
    return err.removeprefix(f"{prog}: error: ")


@pytest.fixture(scope="module")
def trained(tiny_shards: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A one-step run of the tiny shards (read only: copy it to change it)."""
    run = tmp_path_factory.mktemp("trained") / "run"
    argv = [str(tiny_shards), "--run", str(run), *TINY_TRAIN, "--max-steps", "1", "--no-progress"]
    assert train_cli(argv) == 0
    return run


def copy(run: Path, tmp_path: Path) -> Path:
    shutil.copytree(run, tmp_path / "run")
    return tmp_path / "run"


def records(run: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(run.iterdir()) if p.is_file()}


@pytest.mark.slow
def test_resume_says_an_option_left_at_its_default_in_words(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = copy(trained, tmp_path)
    assert train_cli(["--resume", str(run), "--initial-depth", "5", "--max-steps", "2"]) == 1
    assert error_line(capsys, "indoor-train").startswith(
        f"cannot change --initial-depth when resuming {run}: the run has no --initial-depth (random, as the "
        "authors), given 5.0 "
    )
    assert train_cli(["--resume", str(run), "--pose-lr", "1e-3", "--max-steps", "2"]) == 1
    assert error_line(capsys, "indoor-train").startswith(
        f"cannot change --pose-lr when resuming {run}: the run has no --pose-lr (the same as --lr), given 0.001 "
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    ("field", "value", "said"),
    [
        ("lr", 0.1, "lr (checkpoint: 0.0001, config.json: 0.1)"),
        ("num_layers", 34, "num_layers (checkpoint: 18, config.json: 34)"),
    ],
)
def test_resume_after_editing_config_json_names_the_field_and_the_record(
    field: str, value: float, said: str, trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = copy(trained, tmp_path)
    config = json.loads((run / "config.json").read_text())
    section = next(name for name, values in config.items() if field in values)
    config[section][field] = value
    (run / "config.json").write_text(json.dumps(config))
    before = records(run)
    assert train_cli(["--resume", str(run), "--max-steps", "2", "--no-progress"]) == 1
    path = ckpt.run_checkpoint_path(run)
    assert error_line(capsys, "indoor-train") == (
        f"{path} and the records of {run} differ in {said}. The checkpoint is what the run trained with, "
        "config.json is a record of it: if a record was edited, undo the edit or delete the record (a resume "
        "writes it again); if the checkpoint is another run's, put back this run's own, or start a new run "
        f"from its weights with --init-from {path} --run NEW"
    )
    assert records(run) == before


@pytest.mark.slow
def test_a_deleted_config_json_is_written_again_by_the_resume(trained: Path, tmp_path: Path) -> None:
    run = copy(trained, tmp_path)
    (run / "config.json").unlink()
    assert train_cli(["--resume", str(run), "--max-steps", "2", "--no-progress"]) == 0
    assert json.loads((run / "config.json").read_text())["optim"]["lr"] == 1e-4


@pytest.mark.slow
def test_resume_of_a_run_stopped_before_its_first_checkpoint_says_the_original_command_starts_it(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = copy(trained, tmp_path)
    ckpt.run_checkpoint_path(run).unlink()  # as a kill before the first checkpoint leaves it
    assert train_cli(["--resume", str(run), "--max-steps", "2"]) == 1
    assert error_line(capsys, "indoor-train") == (
        f"cannot resume {run}: its training stopped before its first checkpoint "
        f"({ckpt.run_checkpoint_path(run)}), so there is nothing to resume; run its original command "
        f"again (without --resume: indoor-train SHARD_DIR... --run {run} and the same options, recorded in "
        f"{run / 'config.json'}) to start it afresh"
    )


def test_resume_of_a_folder_that_is_no_run_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert train_cli(["--resume", str(tmp_path / "nothing")]) == 1
    assert error_line(capsys, "indoor-train") == f"cannot resume {tmp_path / 'nothing'}: no such run folder"
    assert train_cli(["--resume", str(tmp_path)]) == 1
    assert error_line(capsys, "indoor-train").startswith(f"cannot resume {tmp_path}: not a run folder")


def test_resume_of_a_checkpoint_file_names_its_run_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = ckpt.run_checkpoint_path(tmp_path / "run")
    path.parent.mkdir(parents=True)
    path.write_bytes(b"")
    assert train_cli(["--resume", str(path)]) == 1
    assert error_line(capsys, "indoor-train") == (
        f"cannot resume {path}: a file; --resume takes the run folder ({tmp_path / 'run'}, whose checkpoint it is)"
    )


@pytest.mark.slow
def test_resume_with_a_damaged_record_says_to_delete_it_and_then_resumes(
    trained: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = copy(trained, tmp_path)
    (run / "run.json").write_text('{"shards": ')  # cut short by a full disk
    assert train_cli(["--resume", str(run), "--max-steps", "2", "--no-progress"]) == 1
    assert error_line(capsys, "indoor-train").endswith(
        "delete the damaged record (a resume writes it again from the checkpoint)"
    )
    (run / "run.json").unlink()
    assert train_cli(["--resume", str(run), "--max-steps", "2", "--no-progress"]) == 0
    assert json.loads((run / "run.json").read_text())["shards"][0]["dataset_sha256"]


def test_resume_of_a_run_still_training_names_its_pid(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    with hold_lock(run / ".lock", "4242"):  # what a training writes into its run folder's lock
        assert train_cli(["--resume", str(run), "--max-steps", "2"]) == 1
    assert error_line(capsys, "indoor-train").startswith(f"cannot resume {run}: a training is running in it (pid 4242)")


def test_eval_of_a_run_still_training_names_its_pid_and_of_a_stopped_one_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    testset = make_nyu_testset(tmp_path)[0]
    run = tmp_path / "run"
    with hold_lock(run / ".lock", "4242"):
        assert eval_cli.main([str(run), str(testset), "--no-progress"]) == 1
        assert error_line(capsys, "indoor-eval") == (
            f"{run}: a training is running in this run folder (pid 4242) and has written no checkpoint yet; "
            "give it again after its first checkpoint (--checkpoint-every steps) or once it stops"
        )
    (run / "config.json").write_text("{}")
    assert eval_cli.main([str(run), str(testset), "--no-progress"]) == 1
    assert error_line(capsys, "indoor-eval").startswith(
        f"{run}: a run folder whose training stopped before its first checkpoint (no checkpoints/last.pt)"
    )
    assert sorted(p.name for p in run.iterdir()) == [".lock", "config.json"]
