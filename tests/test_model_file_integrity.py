"""Model files that are not what they say, through the commands: a damaged .pt, an old one without a checksum,
a size out of bounds, an .onnx given to the .pt commands, an --out beside the photos, a fixed-size export of
a run trained at another size, and the README's "Export and deploy" block run as written."""

from __future__ import annotations

import shlex
from pathlib import Path

import numpy as np
import pytest
import torch

from helpers.checkpoints import random_depth_net, write_checkpoint
from helpers.frames import real_rgb, write_rgb, write_video
from helpers.paths import REPO
from helpers.testsets import make_nyu_testset
from indoordepth.cli.eval import main as eval_cli
from indoordepth.cli.predict import main as predict_cli
from indoordepth.cli.train import main as train_cli
from indoordepth.run import checkpoint as ckpt
from indoordepth.run.checkpoint import CHECKSUM, TRAINING_FORMAT


@pytest.fixture(scope="module")
def export(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """An exported model trained at 64x64 (a fast forward pass; read only: copy it to change it)."""
    return write_checkpoint(
        tmp_path_factory.mktemp("export") / "model.pt", random_depth_net(), image_width=64, image_height=64
    )


@pytest.fixture
def photo(tmp_path: Path) -> Path:
    return write_rgb(tmp_path / "photos" / "a.png", real_rgb((160, 120)))


def one_error(capsys: pytest.CaptureFixture, prog: str) -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"{prog}: error: "), err
    return err.removeprefix(f"{prog}: error: ")


def flip_middle(path: Path, count: int = 4096) -> None:
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + count] = bytes(b ^ 0xFF for b in data[middle : middle + count])
    path.write_bytes(bytes(data))


def copy(source: Path, target: Path) -> Path:
    target.write_bytes(source.read_bytes())
    return target


@pytest.mark.parametrize("fmt", ["export", "training checkpoint"])
def test_a_model_file_with_4_kib_of_flipped_bits_is_refused_as_damaged_by_predict(
    tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture, fmt: str
) -> None:
    if fmt == "export":
        model = write_checkpoint(tmp_path / "model.pt", random_depth_net())
    else:
        run = tmp_path / "run"
        model = write_checkpoint(run / "checkpoints" / "last.pt", random_depth_net(), TRAINING_FORMAT)
    flip_middle(model)
    target = model if fmt == "export" else tmp_path / "run"
    assert predict_cli([str(target), str(photo), "--out", str(tmp_path / "depth"), "--no-progress"]) == 1
    assert one_error(capsys, "indoor-predict") == (
        f"{model}: damaged: its content does not match the checksum it was written with ({CHECKSUM}); copy it "
        "again, or export it again from its run"
    )
    assert not (tmp_path / "depth").exists()


def test_an_export_whose_config_was_edited_after_it_was_written_is_refused_as_damaged(
    tmp_path: Path, export: Path, photo: Path, capsys: pytest.CaptureFixture
) -> None:
    state = torch.load(export, weights_only=True)
    state["config"]["model"]["max_depth"] = 3.0  # edited by hand: the checksum is the one of the old content
    torch.save(state, tmp_path / "edited.pt")
    assert predict_cli([str(tmp_path / "edited.pt"), str(photo), "--out", str(tmp_path / "d"), "--no-progress"]) == 1
    assert "damaged" in one_error(capsys, "indoor-predict")


def test_an_export_written_before_checksums_existed_predicts_with_a_note(
    tmp_path: Path, export: Path, photo: Path, capsys: pytest.CaptureFixture
) -> None:
    state = torch.load(export, weights_only=True)
    del state[CHECKSUM]
    torch.save(state, tmp_path / "old.pt")
    assert predict_cli([str(tmp_path / "old.pt"), str(photo), "--out", str(tmp_path / "d"), "--no-progress"]) == 0
    err = capsys.readouterr().err.strip()
    assert (
        err.startswith(f"note: {tmp_path / 'old.pt'}: written before model files carried a checksum")
        and "\n" not in err
    )
    assert (tmp_path / "d" / "a_depth.npy").is_file()


def test_every_model_file_written_carries_a_checksum_of_its_content(export: Path) -> None:
    state = torch.load(export, weights_only=True)
    assert state[CHECKSUM] == ckpt.content_sha256(state)


def test_a_model_file_whose_config_names_a_size_of_8000x8000_is_refused_before_anything_is_allocated(
    tmp_path: Path, photo: Path, capsys: pytest.CaptureFixture
) -> None:
    state = torch.load(write_checkpoint(tmp_path / "m.pt", random_depth_net()), weights_only=True)
    state["config"]["data"] |= {"image_width": 8000, "image_height": 8000}
    ckpt.save(tmp_path / "huge.pt", state)  # a consistent checksum: the content itself says 8000x8000
    assert predict_cli([str(tmp_path / "huge.pt"), str(photo), "--out", str(tmp_path / "d"), "--no-progress"]) == 1
    assert one_error(capsys, "indoor-predict") == (
        f"{tmp_path / 'huge.pt'}: its config's network size (data.image_width, image_height) 8000x8000 is out of "
        "bounds: each side must be between 1 and 4096 px"
    )


def test_indoor_eval_of_an_onnx_model_says_it_takes_a_pt_export_and_how_to_write_one(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    testset, _, _ = make_nyu_testset(tmp_path)
    (tmp_path / "model.onnx").write_bytes(b"\x08\x08")  # any .onnx: the suffix decides
    assert eval_cli([str(tmp_path / "model.onnx"), str(testset), "--device", "cpu", "--no-progress"]) == 1
    assert one_error(capsys, "indoor-eval") == (
        f"{tmp_path / 'model.onnx'}: an ONNX model; this command takes a run folder, a training checkpoint or a "
        ".pt export (indoor-train export RUN model.pt)"
    )


def test_indoor_train_export_of_an_onnx_model_says_what_it_takes(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "model.onnx").write_bytes(b"\x08\x08")
    assert train_cli(["export", str(tmp_path / "model.onnx"), str(tmp_path / "again.pt")]) == 1
    assert "an ONNX model; this command takes a run folder" in one_error(capsys, "indoor-train export")


@pytest.mark.parametrize("out", ["photos", "photos/.", "photos/../photos", "link_to_photos"])
def test_predict_refuses_an_out_that_is_the_folder_of_an_input_file(
    tmp_path: Path, export: Path, photo: Path, capsys: pytest.CaptureFixture, out: str
) -> None:
    (tmp_path / "link_to_photos").symlink_to(photo.parent)
    before = sorted(photo.parent.iterdir())
    assert predict_cli([str(export), str(photo), "--out", str(tmp_path / out), "--no-progress"]) == 1
    assert "is the folder of the input" in one_error(capsys, "indoor-predict")
    assert sorted(photo.parent.iterdir()) == before


def test_predict_refuses_an_out_that_is_the_folder_of_an_input_video(
    tmp_path: Path, export: Path, capsys: pytest.CaptureFixture
) -> None:
    (tmp_path / "clips").mkdir()
    video = write_video(tmp_path / "clips" / "clip.avi", [real_rgb((96, 64))] * 2)
    assert predict_cli([str(export), str(video), "--out", str(tmp_path / "clips"), "--no-progress"]) == 1
    assert "is the folder of the input" in one_error(capsys, "indoor-predict")
    assert sorted(p.name for p in video.parent.iterdir()) == ["clip.avi"]


@pytest.mark.slow
def test_a_fixed_size_onnx_export_of_a_run_trained_at_another_size_warns_that_the_depth_differs(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    run = tmp_path / "run"
    write_checkpoint(
        run / "checkpoints" / "last.pt", random_depth_net(), TRAINING_FORMAT, image_width=64, image_height=64
    )
    assert train_cli(["export", str(run), str(tmp_path / "m.onnx"), "--image-size", "128x64"]) == 0
    out = capsys.readouterr().out
    assert f"warning: {run / 'checkpoints' / 'last.pt'} was trained at 64x64; a graph fixed at 128x64" in out
    assert train_cli(["export", str(run), str(tmp_path / "same.onnx"), "--image-size", "64x64"]) == 0
    assert "warning" not in capsys.readouterr().out


def readme_block(title: str) -> list[list[str]]:
    """The commands of the first indented block under README's `## title`, each split as the shell would."""
    section = (REPO / "README.md").read_text().split(f"## {title}\n", 1)[1]
    lines = section.strip("\n").split("\n\n", 1)[0].splitlines()
    return [shlex.split(line, comments=True) for line in lines if line.startswith("    ")]


@pytest.mark.slow
def test_the_readme_export_and_deploy_block_runs_top_to_bottom_as_written(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    write_checkpoint(Path("runs/indoordepth/checkpoints/last.pt"), random_depth_net(), TRAINING_FORMAT, step=3)
    write_rgb(Path("photos/a.jpg"), real_rgb((160, 120)))
    write_video(Path("video.mp4"), [real_rgb((128, 96), frame) for frame in ("1", "4")])
    commands = {"indoor-train": train_cli, "indoor-predict": predict_cli}
    block = readme_block("Export and deploy")
    assert [words[0] for words in block] == ["indoor-train"] * 3 + ["indoor-predict"]
    for words in block:
        assert commands[words[0]](words[1:]) == 0, (words, capsys.readouterr().err)
    assert "warning" not in capsys.readouterr().out  # the fixed size is the run's own
    assert sorted(p.name for p in Path("depth").glob("*_depth.npy")) == [
        "a_depth.npy",
        "video_000000_depth.npy",
        "video_000001_depth.npy",
    ]
    assert np.isfinite(np.load("depth/a_depth.npy")).all()


def test_export_refuses_an_image_size_beyond_the_bound_before_tracing(
    tmp_path: Path, export: Path, capsys: pytest.CaptureFixture
) -> None:
    assert train_cli(["export", str(export), str(tmp_path / "m.onnx"), "--image-size", "8192x8192"]) == 1
    assert one_error(capsys, "indoor-train export") == (
        "--image-size 8192x8192 is out of bounds: each side must be between 1 and 4096 px"
    )
    assert not (tmp_path / "m.onnx").exists()


def test_damage_to_a_training_checkpoints_optimiser_is_refused_where_it_is_read_and_skipped_where_not(
    tmp_path: Path,
) -> None:
    path = write_checkpoint(tmp_path / "last.pt", random_depth_net(), TRAINING_FORMAT)
    state = torch.load(path, weights_only=True)
    state["optimizer"] = {"state": {0: {"exp_avg": torch.ones(3)}}}
    ckpt.save(path, state)
    state = torch.load(path, weights_only=True)
    state["optimizer"]["state"][0]["exp_avg"][1] = 2.0  # a flipped value, the checksum the old one's
    torch.save(state, path)
    with pytest.raises(ckpt.CheckpointError, match="damaged"):
        ckpt.load(path)  # --resume reads the optimiser
    assert ckpt.load(path, unread=ckpt.TRAINING_ONLY)["step"] == 0  # indoor-eval/predict do not
