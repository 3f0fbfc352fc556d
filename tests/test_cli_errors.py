"""User mistakes end in one line naming the file and the problem, exit 1 (and touch nothing); bugs keep a traceback."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import NoReturn

import cv2
import h5py
import numpy as np
import pytest
import torch

import indoordepth
from helpers.checkpoints import random_depth_net, write_checkpoint
from helpers.frames import nyu_frame
from helpers.shards import TINY_BUILD
from helpers.testsets import make_nyu_testset
from indoordepth.cli.eval import build_parser as eval_parser
from indoordepth.cli.eval import main as eval_cli
from indoordepth.cli.eval import run as eval_run
from indoordepth.cli.predict import build_parser as predict_parser
from indoordepth.cli.predict import main as predict_cli
from indoordepth.cli.predict import run as predict_run
from indoordepth.cli.prep import build_parser as prep_parser
from indoordepth.cli.prep import main as prep_cli
from indoordepth.cli.prep import run_subcommand
from indoordepth.cli.train import main as train_cli
from indoordepth.errors import IndoorDepthError
from indoordepth.run.checkpoint import TRAINING_FORMAT

TRAIN_OPTIONS = [
    "--image-size",
    "64x64",
    "--batch-size",
    "2",
    "--residual-blocks",
    "0",
    "--device",
    "cpu",
    "--no-progress",
]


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


def test_out_dir_of_build_shards_that_is_a_file_is_refused(
    tiny_raw_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    afile = tmp_path / "afile"
    afile.write_text("mine")
    assert prep_cli(["build-shards", str(tiny_raw_root), str(afile), *TINY_BUILD]) == 1
    assert one_line(capsys, "indoor-prep build-shards") == f"{afile}: OUT_DIR is a file, not a folder"
    assert afile.read_text() == "mine"


@pytest.mark.slow
def test_out_and_run_that_are_files_are_refused(
    model: Path, image: Path, nyu_set: Path, tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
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


def test_missing_encoder_weights_are_named_before_training(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    missing = tmp_path / "resnet18.pth"
    assert (
        train_cli([str(tiny_shards), "--run", str(tmp_path / "run"), "--encoder-weights", str(missing), *TRAIN_OPTIONS])
        == 1
    )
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
        data[chunk.byte_offset : chunk.byte_offset + chunk.size] = b"\xff" * chunk.size
    path.write_bytes(bytes(data))
    return path


@pytest.mark.slow
@pytest.mark.parametrize("workers", ["0", "1"])  # in the training process, and in a DataLoader worker
def test_a_shard_chunk_that_does_not_decode_names_the_shard_and_the_dataset(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, workers: str
) -> None:
    shards = tmp_path / "shards"
    shutil.copytree(tiny_shards, shards)
    shard = damage_compressed_planes(shards)
    assert (
        train_cli(
            [
                str(shards),
                "--run",
                str(tmp_path / "run"),
                "--no-verify-shards",
                "--workers",
                workers,
                "--max-steps",
                "1",
                *TRAIN_OPTIONS,
            ]
        )
        == 1
    )
    err = one_line(capsys, "indoor-train")
    assert err.startswith(f"{shard}: dataset 'planes' [") and "does not decode" in err


def test_preview_of_no_sample_is_refused(tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert prep_cli(["preview", str(tiny_shards), "--samples", "0", "--out", str(tmp_path / "p.png")]) == 1
    assert "--samples: must be >= 1, got 0" in one_line(capsys, "indoor-prep")
    assert not (tmp_path / "p.png").exists()


class NotAWeight:
    """Pickled by torch.save as code, which weights_only=True refuses."""


def test_a_garbage_checkpoint_is_not_a_checkpoint_and_torchs_advice_is_not_repeated(
    image: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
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
    tiny_raw_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    photos = tmp_path / "photos"
    (photos / "holiday").mkdir(parents=True)
    shutil.copy(next(tiny_raw_root.glob("*/r-*.ppm")), photos / "holiday" / "beach.ppm")
    assert prep_cli(["build-shards", str(photos), str(tmp_path / "a"), *TINY_BUILD]) == 1
    assert one_line(capsys, "indoor-prep build-shards").startswith(f"{photos}: no scene folders found (")
    listing = tmp_path / "kitchens.txt"
    listing.write_text("kitchen_0004\n")
    assert (
        prep_cli(["build-shards", str(tiny_raw_root), str(tmp_path / "b"), "--scenes", str(listing), *TINY_BUILD]) == 1
    )
    assert one_line(capsys, "indoor-prep build-shards") == (
        f"{tiny_raw_root}: no scene selected: all 2 scene folders found are filtered out (2 not in --scenes "
        f"{listing}; check --scenes / --exclude-scenes)"
    )
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_a_foreign_shard_file_in_an_out_dir_without_manifest_is_not_overwritten(
    tiny_raw_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "out"
    (out / "shards").mkdir(parents=True)
    foreign = out / "shards" / "train-00000.h5"
    foreign.write_bytes(b"someone else's shard")
    assert prep_cli(["build-shards", str(tiny_raw_root), str(out), *TINY_BUILD]) == 1
    err = one_line(capsys, "indoor-prep build-shards")
    assert err.startswith(f"{foreign}: a shard file that no build of this folder recorded") and "refusing" in err
    assert foreign.read_bytes() == b"someone else's shard"
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()) == [
        ".build/lock",
        "shards/train-00000.h5",
    ]  # nothing but the lock of build-shards added


def diverged_model(path: Path) -> Path:
    """A checkpoint whose depth net predicts NaN, as a diverged run's may."""
    net = random_depth_net()
    with torch.no_grad():
        for parameter in net.parameters():
            parameter.fill_(float("nan"))
    return write_checkpoint(path, net)


@pytest.mark.slow
def test_non_finite_predictions_are_refused_naming_the_image(
    image: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    diverged = diverged_model(tmp_path / "diverged.pt")
    out = tmp_path / "out"
    assert predict_cli([str(diverged), str(image), "--out", str(out), "--no-progress"]) == 1
    err = one_line(capsys, "indoor-predict")
    assert err.startswith("room: the model predicts non-finite depth (NaN or inf)") and "nothing written" in err
    assert not out.exists() or not list(out.iterdir())


@pytest.mark.slow
def test_evaluating_a_model_that_predicts_nan_is_one_line_naming_the_image(
    nyu_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    diverged = diverged_model(tmp_path / "diverged.pt")
    assert eval_cli([str(diverged), str(nyu_set), "--out", str(tmp_path / "eval"), "--no-progress"]) == 1
    err = one_line(capsys, "indoor-eval")
    assert f"(image 0 of {nyu_set}): the model predicts non-finite depth (NaN or inf)" in err
    assert not (tmp_path / "eval" / "metrics.json").exists()


def test_a_test_set_whose_bytes_changed_after_build_testset_is_refused(
    model: Path, nyu_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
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


def test_every_error_class_of_the_project_is_an_indoordepth_error() -> None:
    """So that the commands, which catch IndoorDepthError alone, print each as one line."""
    found = []
    for module in pkgutil.walk_packages(indoordepth.__path__, "indoordepth."):
        members = vars(importlib.import_module(module.name)).values()
        found += [
            c
            for c in members
            if isinstance(c, type)
            and issubclass(c, BaseException)
            and c.__module__ == module.name
            and c is not IndoorDepthError
        ]
    assert len(found) >= 15, [c.__name__ for c in found]
    assert [c.__qualname__ for c in found if not issubclass(c, IndoorDepthError)] == []


def internal_bug(*_args: object, **_kwargs: object) -> NoReturn:
    raise ValueError("internal")


@pytest.mark.parametrize(
    ("cli", "target", "argv"),
    [
        (prep_cli, "indoordepth.cli.prep.verify", ["verify", "OUT_DIR"]),
        (eval_cli, "indoordepth.cli.eval.resolve_device", ["model.pt", "nyu.h5"]),
        (predict_cli, "indoordepth.cli.predict.iter_inputs", ["model.pt", "room.png", "--out", "out"]),
    ],
    ids=["prep", "eval", "predict"],
)
def test_a_bug_inside_a_command_propagates_with_its_traceback(
    cli: Callable[[list[str]], int],
    target: str,
    argv: list[str],
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture,
) -> None:
    monkeypatch.setattr(target, internal_bug)
    with pytest.raises(ValueError, match="internal"):
        cli(argv)
    assert "error:" not in capsys.readouterr().err


def refused(
    main: Callable[[list[str]], int],
    run: Callable[[argparse.Namespace], int],
    parser: argparse.ArgumentParser,
    argv: list[str],
    prog: str,
    capsys: pytest.CaptureFixture,
) -> str:
    """The one error line of `main(argv)` (exit 1), checked to come from a project error, not a bare ValueError."""
    with pytest.raises(IndoorDepthError):
        run(parser.parse_args(argv))
    assert main(argv) == 1
    return one_line(capsys, prog)


def test_amp_without_cuda_is_a_one_line_usage_error(model: Path, nyu_set: Path, capsys: pytest.CaptureFixture) -> None:
    argv = [str(model), str(nyu_set), "--amp", "--device", "cpu", "--no-progress"]
    assert refused(eval_cli, eval_run, eval_parser(), argv, "indoor-eval", capsys) == (
        "--amp (bf16 autocast) is for CUDA; the device is cpu"
    )


def test_an_unknown_device_is_one_line(model: Path, image: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    argv = [str(model), str(image), "--out", str(tmp_path / "out"), "--device", "tpu", "--no-progress"]
    assert "--device tpu" in refused(predict_cli, predict_run, predict_parser(), argv, "indoor-predict", capsys)
    assert not (tmp_path / "out").exists()


def test_make_demo_into_a_folder_in_use_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "mine.txt").write_text("mine")
    argv = ["make-demo", str(tmp_path), "--no-progress"]
    assert refused(prep_cli, run_subcommand, prep_parser(), argv, "indoor-prep make-demo", capsys) == (
        f"{tmp_path}: exists and is not an empty folder; remove it or choose another"
    )
    assert [p.name for p in tmp_path.iterdir()] == ["mine.txt"]


def test_a_scene_list_that_is_not_text_is_named(
    tiny_raw_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    listing = tmp_path / "scenes.txt"
    listing.write_bytes(b"\xff\xfe\x00binary")
    argv = ["build-shards", str(tiny_raw_root), str(tmp_path / "out"), "--scenes", str(listing), *TINY_BUILD]
    assert refused(prep_cli, run_subcommand, prep_parser(), argv, "indoor-prep build-shards", capsys) == (
        f"{listing}: not a text file (a scene list holds one entry per line)"
    )
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("option", "value", "reason"),
    [
        ("--stride", "0", "must be >= 1, got 0"),
        ("--source-offset", "0", "must be >= 1, got 0"),
        ("--shard-frames", "0", "must be >= 1, got 0"),
        ("--max-lines", "-1", "must be >= 0, got -1"),
    ],
)
def test_a_build_option_out_of_range_is_a_usage_error_before_anything_is_read(
    tmp_path: Path, capsys: pytest.CaptureFixture, option: str, value: str, reason: str
) -> None:
    assert prep_cli(["build-shards", str(tmp_path / "missing"), str(tmp_path / "out"), option, value]) == 1
    assert one_line(capsys, "indoor-prep") == (f"argument {option}: {reason} (see indoor-prep build-shards --help)")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("option", ["--scenes", "--frames", "--test-scenes", "--test-frames", "--seed"])
def test_a_make_demo_count_out_of_range_is_a_usage_error(
    tmp_path: Path, capsys: pytest.CaptureFixture, option: str
) -> None:
    assert prep_cli(["make-demo", str(tmp_path / "world"), option, "-1"]) == 1
    assert one_line(capsys, "indoor-prep").startswith(f"argument {option}: must be >= ")
    assert not (tmp_path / "world").exists()


@pytest.mark.parametrize(
    ("cli", "argv", "prog"),
    [
        (eval_cli, ["model.pt", "nyu.h5", "--bogus"], "indoor-eval"),
        (predict_cli, ["model.pt", "room.png", "--out", "out", "--bogus"], "indoor-predict"),
        (prep_cli, ["verify", "OUT_DIR", "--bogus"], "indoor-prep"),
    ],
    ids=["eval", "predict", "prep"],
)
def test_an_unknown_option_is_one_line_and_exit_1(
    cli: Callable[[list[str]], int], argv: list[str], prog: str, capsys: pytest.CaptureFixture
) -> None:
    assert cli(argv) == 1
    assert one_line(capsys, prog) == f"unrecognized arguments: --bogus (see {prog} --help)"


def test_a_usage_error_in_a_subcommand_names_that_subcommands_help(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert prep_cli(["preview", str(tmp_path), "--samples", "x"]) == 1
    assert one_line(capsys, "indoor-prep").endswith("(see indoor-prep preview --help)")
    assert prep_cli(["build-testset", "nyu", str(tmp_path / "t.h5")]) == 1
    assert one_line(capsys, "indoor-prep").endswith("(see indoor-prep build-testset nyu --help)")
