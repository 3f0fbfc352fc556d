"""Odd inputs through the commands (odd config files and values, a file where a folder is expected, broken
links, an output folder that is an input, Ctrl-C outside the training loop, a killed evaluation, a closed
pipe): each a one-line error or the right result."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import indoordepth.inference.predict as predict_module
from helpers.checkpoints import random_depth_net, write_checkpoint
from helpers.frames import real_rgb, write_rgb
from helpers.paths import REPO
from helpers.runs import TINY_TRAIN
from helpers.testsets import make_nyu_testset
from indoordepth.cli.eval import main as eval_cli
from indoordepth.cli.predict import main as predict_cli
from indoordepth.cli.prep import main as prep_cli
from indoordepth.cli.train import main as train_cli
from indoordepth.training import setup

OPTIONS = [*TINY_TRAIN, "--no-progress", "--no-verify-shards", "--max-steps", "1"]


def one_line(capsys: pytest.CaptureFixture, prog: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"{prog}: error: "), err
    return err.removeprefix(f"{prog}: error: ")


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_checkpoint(tmp_path_factory.mktemp("model") / "model.pt", random_depth_net())


def test_a_json_config_with_a_byte_order_mark_is_read(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    config = tmp_path / "run.json"
    config.write_text('{"lr": 0}', encoding="utf-8-sig")
    assert train_cli([str(tiny_shards), "--run", str(tmp_path / "run"), "--config", str(config), *OPTIONS]) == 1
    assert one_line(capsys, "indoor-train") == f"{config}: lr must be a finite number > 0, got 0.0"  # read, checked


def test_a_config_that_is_not_utf8_text_is_one_line(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    config = tmp_path / "run.yaml"
    config.write_bytes(b"lr: 0.001  # \xff\xfe\n")
    assert train_cli([str(tiny_shards), "--run", str(tmp_path / "run"), "--config", str(config), *OPTIONS]) == 1
    assert one_line(capsys, "indoor-train") == (
        f"{config}: not a UTF-8 text file (invalid start byte at byte 13); a config is YAML or JSON text"
    )


@pytest.mark.parametrize("seed", [str(2**64), str(2**70)])
def test_a_seed_torch_cannot_take_is_one_line(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, seed: str
) -> None:
    assert train_cli([str(tiny_shards), "--run", str(tmp_path / "run"), "--seed", seed, *OPTIONS]) == 1
    assert one_line(capsys, "indoor-train") == (
        f"seed must be in [0, {2**64 - 1}] (what torch.manual_seed takes), got {seed}"
    )
    assert not (tmp_path / "run").exists()


def test_ctrl_c_before_the_training_loop_is_one_line_not_a_traceback(
    tiny_shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    def interrupted(*_args: object) -> None:
        raise KeyboardInterrupt  # while the shards are opened and re-hashed (minutes on the full set)

    monkeypatch.setattr(setup, "open_data", interrupted)
    assert train_cli([str(tiny_shards), "--run", str(tmp_path / "run"), *OPTIONS]) == 130
    assert capsys.readouterr().err == (
        "indoor-train: interrupted; a run resumes from its last checkpoint (--resume RUN), if it has one\n"
    )


def test_a_file_given_as_a_shard_folder_is_named_as_a_file(
    model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert prep_cli(["verify", str(model)]) == 1
    assert one_line(capsys, "indoor-prep verify") == (
        f"{model}: a file, not a build-shards OUT_DIR (the folder holding manifest.json and shards/)"
    )


def test_a_broken_link_in_an_input_folder_is_listed_as_skipped(
    model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    photos = tmp_path / "photos"
    write_rgb(photos / "a.png", real_rgb((96, 64)))
    (photos / "b.jpg").symlink_to(tmp_path / "gone.jpg")
    out = tmp_path / "out"
    assert predict_cli([str(model), str(photos), "--out", str(out), "--no-progress"]) == 0
    assert f"  {photos / 'b.jpg'}: cannot read the image (No such file or directory)" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["a_depth.npy", "a_depth.png", "a_depth_vis.png"]


def test_an_input_folder_as_the_output_folder_is_refused(
    model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    photos = tmp_path / "photos"
    write_rgb(photos / "a.png", real_rgb((96, 64)))
    assert predict_cli([str(model), str(photos), "--out", str(photos / "."), "--no-progress"]) == 1
    assert one_line(capsys, "indoor-predict") == (
        f"{photos / '.'}: the output folder (--out) is the input folder {photos}: a later run would take the depth "
        "pictures for photos; choose another --out"
    )
    assert [p.name for p in photos.iterdir()] == ["a.png"]


def test_ctrl_c_of_predict_is_one_line_and_leaves_only_whole_outputs(
    model: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    photos = tmp_path / "photos"
    for name in ("a", "b"):
        write_rgb(photos / f"{name}.png", real_rgb((96, 64)))
    write = predict_module.write_prediction
    written: list[str] = []

    def ctrl_c_at_the_second(out_dir: Path, name: str, *args: object, **kwargs: object) -> list[Path]:
        if written:
            raise KeyboardInterrupt
        written.append(name)
        return write(out_dir, name, *args, **kwargs)

    monkeypatch.setattr(predict_module, "write_prediction", ctrl_c_at_the_second)
    out = tmp_path / "out"
    assert predict_cli([str(model), str(photos), "--out", str(out), "--no-progress"]) == 130
    assert capsys.readouterr().err == (
        "indoor-predict: interrupted; the outputs written so far are whole (each file "
        "is written at once): run the same command again for the rest\n"
    )
    assert sorted(p.name for p in out.iterdir()) == ["a_depth.npy", "a_depth.png", "a_depth_vis.png"]


def test_what_a_killed_evaluation_left_in_its_folder_is_removed_by_the_next(model: Path, tmp_path: Path) -> None:
    testset = make_nyu_testset(tmp_path, count=3, test=(1, 2))[0]
    out = tmp_path / "eval"
    left = out / ".partial-x1y2" / "ply" / "0000_nyu_labeled_1.ply"  # kill -9 while it wrote its point clouds
    left.parent.mkdir(parents=True)
    left.write_bytes(b"ply\n")
    assert eval_cli([str(model), str(testset), "--out", str(out), "--no-progress"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [".lock", "metrics.json", "per_image.csv"]
    assert json.loads((out / "metrics.json").read_text())["counts"]["evaluated"] == 2


@pytest.mark.slow
def test_verify_into_a_closed_pipe_exits_quietly(tiny_shards: Path) -> None:
    read, write = os.pipe()
    os.close(read)
    try:
        done = subprocess.run(
            [sys.executable, "-m", "indoordepth.cli.prep", "verify", str(tiny_shards)],
            cwd=REPO,
            stdout=write,
            stderr=subprocess.PIPE,
            text=True,
            timeout=300,
        )
    finally:
        os.close(write)
    assert done.returncode in (0, 141) and done.stderr == "", done.stderr


def test_a_folder_in_the_place_of_an_output_file_is_one_line_and_stays(
    model: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    image = write_rgb(tmp_path / "room.png", real_rgb((96, 64)))
    taken = tmp_path / "out" / "room_depth.png"
    taken.mkdir(parents=True)
    assert predict_cli([str(model), str(image), "--out", str(tmp_path / "out"), "--no-progress"]) == 1
    assert one_line(capsys, "indoor-predict") == f"{taken}: cannot write (Is a directory)"
    assert taken.is_dir() and [p.name for p in taken.parent.iterdir()] == ["room_depth.png"]
