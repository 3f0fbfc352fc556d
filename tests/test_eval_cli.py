"""`indoor-eval` end to end: a randomly initialised ResNet-18 DepthNet on a tiny NYU test set."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from helpers.checkpoints import DATA_SHA, count_checkpoint_reads, random_depth_net, write_checkpoint
from helpers.testsets import make_nyu_testset
from indoordepth.camera import TRAIN_K
from indoordepth.cli.eval import main
from indoordepth.config import TrainConfig
from indoordepth.evaluate import METRIC_NAMES, compute_depth_metrics, median_scale
from indoordepth.model.depth_net import DepthNet
from indoordepth.pipeline.frames import crop, resize_rgb
from indoordepth.pipeline.testset_reader import TestSet
from indoordepth.run.checkpoint import EXPORT_FORMAT, TRAINING_FORMAT


def one_error_line(capsys: pytest.CaptureFixture) -> str:
    """stderr of the last command, checked to be exactly one `indoor-eval: error:` line."""
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("indoor-eval: error: "), err
    return err


@pytest.fixture(scope="module")
def nyu_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_nyu_testset(tmp_path_factory.mktemp("nyu"))[0]


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_checkpoint(tmp_path_factory.mktemp("model") / "model.pt", random_depth_net())


def expected_abs_rel(net: DepthNet, rgb: np.ndarray, gt: np.ndarray) -> float:
    """AbsRel of one NYU image, docs/evaluation.md's protocol written out independently of indoordepth.evaluate."""
    small = resize_rgb(np.ascontiguousarray(crop(rgb, 16)), (320, 256))
    image = torch.from_numpy(small).permute(2, 0, 1)[None].float() / 255
    K_inv = torch.linalg.inv(torch.as_tensor(TRAIN_K, dtype=torch.float32))[None]
    with torch.no_grad():
        disparity = net(image, K_inv).disparity
    up = F.interpolate(disparity, size=(448, 608), mode="bilinear", align_corners=False)[0, 0].numpy()
    pred = np.zeros((480, 640))
    pred[16:464, 16:624] = 1 / up
    mask = np.zeros((480, 640), bool)
    mask[44:464, 40:601] = True
    mask &= (gt > 0.01) & (gt < 10)
    scaled = np.clip(pred[mask] * median_scale(gt[mask], pred[mask]), 0.01, 10)
    return compute_depth_metrics(gt[mask], scaled)["abs_rel"]


@pytest.mark.slow
def test_exported_model_end_to_end(nyu_set: Path, model: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "eval"
    rc = main(
        [
            str(model),
            str(nyu_set),
            "--out",
            str(out),
            "--save-vis",
            "1",
            "--save-ply",
            "1",
            "--batch-size",
            "2",
            "--device",
            "cpu",
            "--no-progress",
        ]
    )
    printed = capsys.readouterr().out
    assert rc == 0
    assert "protocol nyu: input crop 16 px per side" in printed and "rows 44:464, cols 40:601" in printed
    header = next(line for line in printed.splitlines() if "AbsRel" in line).split()
    assert header == ["AbsRel", "Log10", "RMS", "d<1.25", "d<1.25^2", "d<1.25^3", "SqRel", "RMSlog"]
    paper = next(line for line in printed.splitlines() if line.startswith("IndoorDepth (paper)"))
    assert "0.126" in paper and "0.845" in paper

    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["means"]) == set(METRIC_NAMES)
    assert all(np.isfinite(v) for v in metrics["means"].values())
    run = metrics["run"]
    assert run["checkpoint"] == str(model.resolve()) and run["checkpoint_format"] == EXPORT_FORMAT
    assert run["step"] == 0 and run["config"] == TrainConfig().to_dict() and run["dataset_sha256"] == DATA_SHA
    with TestSet(nyu_set) as ts:
        assert metrics["testset"]["sha256"] == ts.manifest["sha256"]
        rgb0, gt0 = ts.image(0), ts.depth(0)
    assert metrics["protocol"]["name"] == "nyu" and metrics["protocol"]["network_K"] == TRAIN_K.tolist()

    with open(out / "per_image.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["name"] for r in rows] == ["nyu_labeled_4", "nyu_labeled_1", "nyu_labeled_5"]
    assert np.mean([float(r["abs_rel"]) for r in rows]) == pytest.approx(metrics["means"]["abs_rel"])
    # The CLI feeds the net's 320×256 disparity with TRAIN_K: the first image's AbsRel recomputed by hand.
    net = random_depth_net()
    assert float(rows[0]["abs_rel"]) == pytest.approx(expected_abs_rel(net, rgb0, gt0), rel=1e-4)

    for name in ("worst.png", "best.png"):
        assert cv2.imread(str(out / "vis" / name)).shape == (240, 4 * 320, 3)
    assert [p.name for p in (out / "ply").iterdir()] == ["0000_nyu_labeled_4.ply"]


@pytest.mark.slow
def test_run_folder_with_training_checkpoint_and_protocol_override(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    one_image = make_nyu_testset(tmp_path, count=2, test=(2,))[0]
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    write_checkpoint(run_dir / "checkpoints" / "last.pt", random_depth_net(1), fmt=TRAINING_FORMAT, step=7)
    assert main([str(run_dir), str(one_image), "--protocol", "scannet", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "overrides the test set's 'nyu'" in printed
    metrics = json.loads((run_dir / "eval-nyu_test-scannet" / "metrics.json").read_text())  # the default --out
    assert metrics["protocol"]["name"] == "scannet" and metrics["protocol"]["clamp"] == [0.1, 10.0]
    assert metrics["run"]["step"] == 7 and metrics["run"]["checkpoint_format"] == TRAINING_FORMAT
    assert metrics["run"]["checkpoint"] == str((run_dir / "checkpoints" / "last.pt").resolve())


def test_indoor_eval_of_a_run_folder_reads_its_checkpoint_once(
    nyu_set: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    last = write_checkpoint(run_dir / "checkpoints" / "last.pt", random_depth_net(1), fmt=TRAINING_FORMAT, step=7)
    reads = count_checkpoint_reads(monkeypatch)
    assert main([str(run_dir), str(nyu_set), "--out", str(tmp_path / "eval"), "--no-progress"]) == 0
    assert reads.count(last) == 1


@pytest.mark.slow
def test_checkpoint_of_another_encoder_depth_is_refused(
    nyu_set: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    wrong = write_checkpoint(tmp_path / "r34.pt", random_depth_net(), num_layers=34)
    assert main([str(wrong), str(nyu_set), "--no-progress"]) == 1
    err = one_error_line(capsys)
    assert str(wrong) in err and "does not match the code" in err and "missing: encoder." in err
    assert not (tmp_path / "eval-nyu_test-nyu").exists()


def test_user_errors_are_one_line(nyu_set: Path, model: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    missing = tmp_path / "missing.h5"
    assert main([str(model), str(missing)]) == 1
    assert str(missing) in one_error_line(capsys) and not (tmp_path / "eval-missing-nyu").exists()
    assert main([str(tmp_path / "none.pt"), str(nyu_set)]) == 1
    assert "no such checkpoint" in one_error_line(capsys)
    not_a_testset = tmp_path / "fake.h5"
    not_a_testset.write_bytes(b"not hdf5")
    assert main([str(model), str(not_a_testset)]) == 1
    assert "not an HDF5 file" in one_error_line(capsys)
    for options, message in (
        (["--batch-size", "0"], "--batch-size: must be >= 1"),
        (["--save-vis", "-1"], "--save-vis: must be >= 0"),
        (["--protocol", "kitti"], "invalid choice: 'kitti'"),
        (["--device", "cpu", "--amp"], "--amp (bf16 autocast) is for CUDA"),
        (["--device", "tpu"], "device"),
    ):
        assert main([str(model), str(nyu_set), *options]) == 1
        assert message in one_error_line(capsys)
