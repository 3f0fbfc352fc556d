"""indoor-eval's output folder is one evaluation's: locked while one runs, never mixed with another model's
results, whole or untouched; and the checkpoint and test-set arguments say what they expect."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import indoordepth.evaluate.scoring as scoring
from helpers.checkpoints import random_depth_net, write_checkpoint
from helpers.frames import real_rgb, write_rgb
from helpers.testsets import make_nyu_testset
from indoordepth.cli.eval import main as eval_cli
from indoordepth.cli.predict import main as predict_cli
from indoordepth.files import hold_lock
from indoordepth.run.checkpoint import TRAINING_FORMAT, load, save


def one_line(capsys: pytest.CaptureFixture, prog: str = "indoor-eval") -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"{prog}: error: "), err
    return err.removeprefix(f"{prog}: error: ")


def files(folder: Path) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp("models")
    first = write_checkpoint(folder / "a.pt", random_depth_net(0))
    return first, write_checkpoint(folder / "b.pt", random_depth_net(1))


@pytest.fixture(scope="module")
def nyu_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_nyu_testset(tmp_path_factory.mktemp("nyu"), count=3, test=(1, 2))[0]


def evaluate(model: Path, testset: Path, out: Path, *options: str) -> int:
    return eval_cli([str(model), str(testset), "--out", str(out), "--no-progress", *options])


@pytest.mark.slow
def test_eval_into_a_folder_another_eval_holds_is_refused(
    models: tuple[Path, Path], nyu_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "eval"
    out.mkdir()
    with hold_lock(out / ".lock", "4242"):  # an evaluation running into the folder
        assert evaluate(models[0], nyu_set, out) == 1
        assert one_line(capsys) == (
            f"{out}: another indoor-eval is writing this folder (pid 4242); wait for it to end or choose another --out"
        )
        assert not (out / "metrics.json").exists()
    assert evaluate(models[0], nyu_set, out) == 0  # released


@pytest.mark.slow
def test_eval_into_a_folder_of_another_models_results_is_refused_and_force_replaces_all_of_them(
    models: tuple[Path, Path], nyu_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "eval"
    assert evaluate(models[0], nyu_set, out, "--save-vis", "1", "--save-ply", "2") == 0
    before = files(out)
    assert sorted(before) == [
        ".lock",
        "metrics.json",
        "per_image.csv",
        "ply/0000_nyu_labeled_1.ply",
        "ply/0001_nyu_labeled_2.ply",
        "vis/best.png",
        "vis/worst.png",
    ]
    capsys.readouterr()
    assert evaluate(models[1], nyu_set, out) == 1
    assert one_line(capsys) == (
        f"{out}: holds the results of another evaluation (checkpoint {models[0]}, this one "
        f"{models[1]}); give --force to replace them, or choose another --out"
    )
    assert files(out) == before
    assert evaluate(models[1], nyu_set, out, "--save-ply", "1", "--force") == 0
    printed = capsys.readouterr().out
    assert f"replacing the results of another evaluation (checkpoint {models[0]}, this one {models[1]})" in printed
    # Nothing of the first model's evaluation is left beside the second's.
    assert sorted(files(out)) == [".lock", "metrics.json", "per_image.csv", "ply/0000_nyu_labeled_1.ply"]
    assert json.loads((out / "metrics.json").read_text())["run"]["checkpoint"] == str(models[1])
    assert files(out)["ply/0000_nyu_labeled_1.ply"] != before["ply/0000_nyu_labeled_1.ply"]


@pytest.mark.slow
def test_eval_again_of_the_same_model_removes_what_it_no_longer_writes_saying_so(
    models: tuple[Path, Path], nyu_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "eval"
    assert evaluate(models[0], nyu_set, out, "--save-vis", "1", "--save-ply", "2") == 0
    assert evaluate(models[0], nyu_set, out, "--save-ply", "1") == 0
    assert sorted(files(out)) == [".lock", "metrics.json", "per_image.csv", "ply/0000_nyu_labeled_1.ply"]
    assert (
        f"removed 3 file(s) of the earlier evaluation in {out} that this one does not write: "
        "ply/0001_nyu_labeled_2.ply, vis/best.png, vis/worst.png"
    ) in capsys.readouterr().out


@pytest.mark.slow
def test_an_eval_interrupted_midway_leaves_the_earlier_results_as_they_were(
    models: tuple[Path, Path],
    nyu_set: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture,
) -> None:
    out = tmp_path / "eval"
    assert evaluate(models[0], nyu_set, out, "--save-ply", "2") == 0
    before = files(out)
    batches = []
    predict = scoring._predict_depth

    def ctrl_c_at_the_second_batch(*args, **kwargs):
        batches.append(1)
        if len(batches) == 2:
            raise KeyboardInterrupt
        return predict(*args, **kwargs)

    monkeypatch.setattr(scoring, "_predict_depth", ctrl_c_at_the_second_batch)
    capsys.readouterr()
    assert evaluate(models[1], nyu_set, out, "--save-ply", "2", "--batch-size", "1", "--force") == 130
    assert capsys.readouterr().err == (
        "indoor-eval: interrupted; nothing was written (the results already in --out are as they were)\n"
    )
    assert files(out) == before  # the first image's new point cloud was never moved in


def test_eval_of_a_test_set_that_is_a_folder_says_so(
    models: tuple[Path, Path], nyu_set: Path, capsys: pytest.CaptureFixture
) -> None:
    assert eval_cli([str(models[0]), str(nyu_set.parent), "--no-progress"]) == 1
    assert one_line(capsys) == (
        f"{nyu_set.parent}: a folder, not a test set; give the OUT.h5 file that indoor-prep build-testset wrote"
    )


@pytest.mark.slow
def test_eval_of_a_runs_checkpoints_folder_evaluates_its_last_checkpoint_into_the_run_folder(
    nyu_set: Path, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    write_checkpoint(run / "checkpoints" / "last.pt", random_depth_net(), fmt=TRAINING_FORMAT, step=3)
    assert eval_cli([str(run / "checkpoints"), str(nyu_set), "--no-progress"]) == 0
    metrics = json.loads((run / "eval-nyu_test-nyu" / "metrics.json").read_text())
    assert metrics["run"]["checkpoint"] == str((run / "checkpoints" / "last.pt").resolve())
    assert metrics["run"]["step"] == 3


def test_a_folder_without_a_checkpoint_is_named_as_such(
    nyu_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert eval_cli([str(tmp_path), str(nyu_set), "--no-progress"]) == 1
    assert one_line(capsys) == (
        f"{tmp_path}: a folder without a checkpoint (no checkpoints/last.pt or last.pt in it); "
        "give a run folder, a training checkpoint or an exported model (.pt)"
    )


@pytest.mark.parametrize("size", [(32, 32), (64, 32)])
def test_a_model_of_a_size_the_network_cannot_take_is_one_line_in_eval_and_predict(
    models: tuple[Path, Path], nyu_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture, size: tuple[int, int]
) -> None:
    state = load(models[0])
    state["config"]["data"].update(image_width=size[0], image_height=size[1])
    small = tmp_path / "small.pt"
    save(small, state)
    expected = (
        f"{small}: checkpoint config is unusable (--image-size {size[0]}x{size[1]}: each side must be a "
        "multiple of 32 and at least 64 (the deepest feature map, 1/32 of the image, must be 2x2 or more); the "
        "smallest size is 64x64, e.g. 320x256, 160x128)"
    )
    assert evaluate(small, nyu_set, tmp_path / "eval") == 1
    assert one_line(capsys) == expected
    image = write_rgb(tmp_path / "room.png", real_rgb((96, 64)))
    assert predict_cli([str(small), str(image), "--out", str(tmp_path / "depth"), "--no-progress"]) == 1
    assert one_line(capsys, "indoor-predict") == expected
