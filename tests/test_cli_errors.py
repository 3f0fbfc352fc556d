"""User mistakes end in one line naming the file and the problem, exit 1, never a traceback (and touch nothing)."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
import torch

from indoordepth.cli.eval import main as eval_cli
from indoordepth.cli.predict import main as predict_cli
from indoordepth.cli.prep import main as prep_cli
from indoordepth.cli.train import main as train_cli
from indoordepth.training.checkpoint import TRAINING_FORMAT
from test_eval_cli import random_depth_net, write_checkpoint
from test_testsets import make_nyu_testset, nyu_frame

from conftest import TINY_BUILD

TRAIN_OPTIONS = ["--image-size", "64x64", "--batch-size", "2", "--residual-blocks", "0", "--device", "cpu",
                 "--no-progress"]


def one_line(capsys: pytest.CaptureFixture, prog: str) -> str:
    """The command's stderr, checked to be exactly one `<prog>: error:` line."""
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"{prog}: error: "), err
    assert "Traceback" not in err
    return err.removeprefix(f"{prog}: error: ")


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_checkpoint(tmp_path_factory.mktemp("model") / "model.pt", random_depth_net())


@pytest.fixture(scope="module")
def image(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("image") / "room.png"
    assert cv2.imwrite(str(path), cv2.cvtColor(cv2.resize(nyu_frame("1")[0], (160, 120)), cv2.COLOR_RGB2BGR))
    return path


@pytest.fixture(scope="module")
def nyu_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_nyu_testset(tmp_path_factory.mktemp("nyu"), count=3, test=(1, 2))[0]


def test_out_dir_of_build_shards_that_is_a_file_is_refused(tiny_raw_root: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture) -> None:
    afile = tmp_path / "afile"
    afile.write_text("mine")
    assert prep_cli(["build-shards", str(tiny_raw_root), str(afile), *TINY_BUILD]) == 1
    assert one_line(capsys, "indoor-prep build-shards") == f"{afile}: OUT_DIR is a file, not a folder"
    assert afile.read_text() == "mine"


def test_out_and_run_that_are_files_are_refused(model: Path, image: Path, nyu_set: Path, tiny_shards: Path,
                                                tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    afile = tmp_path / "afile"
    afile.write_text("mine")
    assert predict_cli([str(model), str(image), "--out", str(afile), "--no-progress"]) == 1
    assert one_line(capsys, "indoor-predict") == f"{afile}: the output folder (--out) is a file"
    assert eval_cli([str(model), str(nyu_set), "--out", str(afile), "--no-progress"]) == 1
    assert one_line(capsys, "indoor-eval") == f"{afile}: the output folder (--out) is a file"
    assert train_cli([str(tiny_shards), "--run", str(afile), *TRAIN_OPTIONS]) == 1
    assert one_line(capsys, "indoor-train") == f"{afile}: the run folder (--run) is a file"
    assert afile.read_text() == "mine"


def test_export_into_a_folder_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    checkpoint = write_checkpoint(tmp_path / "last.pt", random_depth_net(), fmt=TRAINING_FORMAT, step=3)
    folder = tmp_path / "models"
    folder.mkdir()
    assert train_cli(["export", str(checkpoint), str(folder)]) == 1
    assert one_line(capsys, "indoor-train export").startswith(f"{folder}: is a folder; give the file to write")
    assert list(folder.iterdir()) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["last.pt", "models"]


def test_missing_encoder_weights_are_named_before_training(tiny_shards: Path, tmp_path: Path,
                                                           capsys: pytest.CaptureFixture) -> None:
    missing = tmp_path / "resnet18.pth"
    assert train_cli([str(tiny_shards), "--run", str(tmp_path / "run"), "--encoder-weights", str(missing),
                      *TRAIN_OPTIONS]) == 1
    assert one_line(capsys, "indoor-train") == f"{missing}: --encoder-weights file not found"
    assert not (tmp_path / "run").exists()


def damage_compressed_planes(shards: Path) -> Path:
    """Overwrite every lzf-compressed chunk of the shard's 'planes' with bytes lzf cannot decode."""
    path = next((shards / "shards").glob("*.h5"))
    with h5py.File(path, "r") as f:
        chunks = [f["planes"].id.get_chunk_info(i) for i in range(f["planes"].shape[0])]
    data = bytearray(path.read_bytes())
    compressed = [c for c in chunks if c.filter_mask == 0]
    assert compressed, "label images compress"
    for chunk in compressed:
        data[chunk.byte_offset:chunk.byte_offset + chunk.size] = b"\xff" * chunk.size
    path.write_bytes(bytes(data))
    return path


@pytest.mark.parametrize("workers", ["0", "1"])  # in the training process, and in a DataLoader worker
def test_a_shard_chunk_that_does_not_decode_names_the_shard_and_the_dataset(tiny_shards: Path, tmp_path: Path,
                                                                            capsys: pytest.CaptureFixture,
                                                                            workers: str) -> None:
    shards = tmp_path / "shards"
    shutil.copytree(tiny_shards, shards)
    shard = damage_compressed_planes(shards)
    assert train_cli([str(shards), "--run", str(tmp_path / "run"), "--no-verify-shards", "--workers", workers,
                      "--max-steps", "1", *TRAIN_OPTIONS]) == 1
    err = one_line(capsys, "indoor-train")
    assert err.startswith(f"{shard}: dataset 'planes' [") and "does not decode" in err


def test_preview_of_no_sample_is_refused(tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert prep_cli(["preview", str(tiny_shards), "--samples", "0", "--out", str(tmp_path / "p.png")]) == 1
    assert "--samples: must be >= 1, got 0" in one_line(capsys, "indoor-prep")
    assert not (tmp_path / "p.png").exists()


class NotAWeight:
    """Pickled by torch.save as code, which weights_only=True refuses."""


def test_a_garbage_checkpoint_is_not_a_checkpoint_and_torchs_advice_is_not_repeated(
        image: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    garbage, text, code = tmp_path / "garbage.pt", tmp_path / "notes.pt", tmp_path / "code.pt"
    garbage.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    text.write_text("hello\n")
    torch.save({"format": "indoordepth-depth-model", "weights": NotAWeight()}, code)
    for path in (garbage, text):
        assert predict_cli([str(path), str(image), "--out", str(tmp_path / "out"), "--no-progress"]) == 1
        assert one_line(capsys, "indoor-predict") == f"{path}: not a checkpoint (not a file written by torch.save)"
        assert train_cli(["export", str(path), str(tmp_path / "model.pt")]) == 1
        assert one_line(capsys, "indoor-train export").startswith(f"{path}: not a checkpoint")
    assert predict_cli([str(code), str(image), "--out", str(tmp_path / "out"), "--no-progress"]) == 1
    err = one_line(capsys, "indoor-predict")
    assert err.startswith(f"{code}: not a checkpoint this code can load") and "weights_only=False" not in err
    assert not (tmp_path / "out").exists() and not (tmp_path / "model.pt").exists()


def test_a_root_without_scene_folders_is_told_apart_from_one_whose_scenes_are_all_filtered_out(
        tiny_raw_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    photos = tmp_path / "photos"
    (photos / "holiday").mkdir(parents=True)
    shutil.copy(next(tiny_raw_root.glob("*/r-*.ppm")), photos / "holiday" / "beach.ppm")
    assert prep_cli(["build-shards", str(photos), str(tmp_path / "a"), *TINY_BUILD]) == 1
    assert one_line(capsys, "indoor-prep build-shards").startswith(f"{photos}: no scene folders found (")
    listing = tmp_path / "kitchens.txt"
    listing.write_text("kitchen_0004\n")
    assert prep_cli(["build-shards", str(tiny_raw_root), str(tmp_path / "b"), "--scenes", str(listing),
                     *TINY_BUILD]) == 1
    assert one_line(capsys, "indoor-prep build-shards") == (
        f"{tiny_raw_root}: no scene selected: all 2 scene folders found are filtered out (2 not in --scenes "
        f"{listing}; check --scenes / --exclude-scenes)")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_foreign_shard_file_in_an_out_dir_without_manifest_is_not_overwritten(tiny_raw_root: Path, tmp_path: Path,
                                                                               capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    (out / "shards").mkdir(parents=True)
    foreign = out / "shards" / "train-00000.h5"
    foreign.write_bytes(b"someone else's shard")
    assert prep_cli(["build-shards", str(tiny_raw_root), str(out), *TINY_BUILD]) == 1
    err = one_line(capsys, "indoor-prep build-shards")
    assert err.startswith(f"{foreign}: a shard file that no build of this OUT_DIR recorded") and "refusing" in err
    assert foreign.read_bytes() == b"someone else's shard"
    assert sorted(p.name for p in out.rglob("*")) == ["shards", "train-00000.h5"]


def test_non_finite_predictions_are_refused_naming_the_image(image: Path, tmp_path: Path,
                                                             capsys: pytest.CaptureFixture) -> None:
    net = random_depth_net()
    with torch.no_grad():
        for parameter in net.parameters():
            parameter.fill_(float("nan"))
    diverged = write_checkpoint(tmp_path / "diverged.pt", net)
    out = tmp_path / "out"
    assert predict_cli([str(diverged), str(image), "--out", str(out), "--no-progress"]) == 1
    err = one_line(capsys, "indoor-predict")
    assert err.startswith("room: the model predicts non-finite depth (NaN or inf)") and "nothing written" in err
    assert not out.exists() or not list(out.iterdir())


def test_a_test_set_whose_bytes_changed_after_build_testset_is_refused(model: Path, nyu_set: Path, tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture) -> None:
    changed = tmp_path / "nyu_test.h5"
    shutil.copy(nyu_set, changed)
    shutil.copy(nyu_set.with_suffix(".json"), changed.with_suffix(".json"))
    with h5py.File(changed, "r") as f:
        chunk = f["depths"].id.get_chunk_info(0)
    data = bytearray(changed.read_bytes())
    data[chunk.byte_offset + chunk.size // 2] ^= 0x01  # one bit of the first depth map
    changed.write_bytes(bytes(data))
    out = tmp_path / "eval"
    assert eval_cli([str(model), str(changed), "--out", str(out), "--no-progress"]) == 1
    err = one_line(capsys, "indoor-eval")
    assert err.startswith(f"{changed}: sha256 ") and f"its manifest {changed.with_suffix('.json')} says" in err
    assert "changed after build-testset" in err and not out.exists()
