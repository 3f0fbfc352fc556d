"""End-to-end evaluation with stand-in predictors on tiny test sets built from real RGB-D frames."""

from __future__ import annotations

import csv
import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from torch import Tensor

from helpers.testsets import make_nyu_testset, make_scannet_root, write_labeled_mat, write_list, write_splits_mat
from indoordepth.camera import TRAIN_K
from indoordepth.evaluate import PROTOCOLS, EvalResult, evaluate
from indoordepth.inference.point_cloud import write_ply
from indoordepth.pipeline.frames import resize_nearest
from indoordepth.pipeline.testset_builders import WriteOptions, build_nyu_testset, build_scannet_testset
from indoordepth.pipeline.testset_reader import TestSet

METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "a1", "a2", "a3", "log_corr")


def _key(image: Tensor) -> str:
    """Identify a (3, H, W) network input in [0, 1] by its uint8 content."""
    return hashlib.sha256((image * 255).round().to(torch.uint8).cpu().numpy().tobytes()).hexdigest()


def lookup_predictor(testset: Path, disparity_of: Callable[[int], np.ndarray]) -> Callable[[Tensor, Tensor], Tensor]:
    """A stand-in network: returns disparity_of(i) (256, 320) for the input made from test image i."""
    with TestSet(testset) as ts:
        protocol = PROTOCOLS[ts.protocol]
        table = {
            _key(torch.from_numpy(protocol.prepare_input(ts.image(i))).permute(2, 0, 1).float() / 255): i
            for i in range(len(ts))
        }

    def predict(images: Tensor, K: Tensor) -> Tensor:
        assert images.shape[1:] == (3, 256, 320) and K.shape == (len(images), 3, 3)
        return torch.stack([torch.from_numpy(disparity_of(table[_key(im)])).float()[None] for im in images])

    return predict


def constant_predictor(images: Tensor, K: Tensor) -> Tensor:
    return torch.full((len(images), 1, 256, 320), 0.5)


def expected_constant_baseline(
    gts: np.ndarray, masks: list[np.ndarray], clamp: tuple[float, float]
) -> dict[str, float]:
    """Means of the metrics of the median-scaled constant prediction, written out independently."""
    rows = []
    for gt, mask in zip(gts, masks, strict=True):
        g = gt[mask].astype(np.float64)
        d = np.clip(np.full_like(g, np.median(g)), *clamp)
        ratio = np.maximum(d / g, g / d)
        rows.append(
            {
                "abs_rel": np.mean(np.abs(d - g) / g),
                "sq_rel": np.mean((d - g) ** 2 / g),
                "rmse": np.sqrt(np.mean((d - g) ** 2)),
                "rmse_log": np.sqrt(np.mean((np.log(d) - np.log(g)) ** 2)),
                "log10": np.mean(np.abs(np.log10(d) - np.log10(g))),
                "a1": np.mean(ratio < 1.25),
                "a2": np.mean(ratio < 1.25**2),
                "a3": np.mean(ratio < 1.25**3),
                "log_corr": 0.0,
            }
        )  # a constant is not ordered at all
    return {k: float(np.mean([r[k] for r in rows])) for k in METRICS}


def nyu_masks(gts: np.ndarray) -> list[np.ndarray]:
    """0.01 < gt < 10 in rows 44:464, cols 40:601 (the eval window cut by the 16-px input crop)."""
    window = np.zeros((480, 640), bool)
    window[44:464, 40:601] = True
    return [window & (gt > 0.01) & (gt < 10) for gt in gts]


@pytest.fixture(scope="module")
def nyu_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_nyu_testset(tmp_path_factory.mktemp("nyu"))[0]


@pytest.fixture(scope="module")
def scannet_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("scannet")
    root, entries = make_scannet_root(tmp / "root", "flat")
    out = tmp / "scannet.h5"
    build_scannet_testset(root, write_list(tmp / "list.txt", entries), out, write=WriteOptions(progress=False))
    return out


def test_plane_scene_is_recovered_exactly(tmp_path: Path) -> None:
    # Depth of a plane: 1/z linear in the pixel column u. Bilinear upsampling of a disparity that is
    # linear in u (sampled at the network pixel centres) is exact inside the eval window.
    rng = np.random.default_rng(0)
    params = [(0.2, 0.0008), (0.5, -0.0004), (0.3, 0.0002)]
    u = np.arange(640, dtype=np.float64)
    depths = np.stack([np.tile(1.0 / (a + b * u), (480, 1)) for a, b in params]).astype(np.float32)
    rgbs = rng.integers(0, 256, (3, 480, 640, 3), dtype=np.uint8)
    labeled = write_labeled_mat(tmp_path / "labeled.mat", rgbs, depths)
    out = tmp_path / "plane.h5"
    build_nyu_testset(
        labeled, write_splits_mat(tmp_path / "splits.mat", [1, 2, 3], []), out, write=WriteOptions(progress=False)
    )
    u_net = 16 + (np.arange(320) + 0.5) * 608 / 320 - 0.5  # network column centres in frame pixels

    def disparity(i: int) -> np.ndarray:
        a, b = params[i]
        return np.tile(3.7 * (a + b * u_net), (256, 1))  # wrong scale on purpose: median scaling fixes it

    result = evaluate(lookup_predictor(out, disparity), out, batch_size=2, progress=False)
    assert result.means["abs_rel"] < 1e-6 and result.means["rmse"] < 1e-5
    assert result.means["a1"] == 1.0
    assert [row.scale for row in result.rows] == pytest.approx([3.7] * 3, rel=1e-5)  # disparity ×3.7 = depth ÷3.7
    assert [row.valid_pixels for row in result.rows] == [(464 - 44) * (601 - 40)] * 3


def test_gt_derived_disparity_on_real_frames(nyu_set: Path) -> None:
    with TestSet(nyu_set) as ts:
        gts = ts.depths[:]

    def disparity(i: int) -> np.ndarray:
        small = resize_nearest(np.ascontiguousarray(gts[i][16:464, 16:624]), (320, 256))
        disp = np.where(small > 0, 1.0 / np.maximum(small, 1e-6), 1.0 / np.median(small[small > 0]))
        return disp.astype(np.float32)

    result = evaluate(lookup_predictor(nyu_set, disparity), nyu_set, progress=False)
    # Only resampling error at depth edges and holes remains.
    assert result.means["abs_rel"] < 0.05 and result.means["a1"] > 0.95
    assert all(row.scale == pytest.approx(1.0, abs=0.05) for row in result.rows)


def test_constant_predictor_gives_the_median_baseline(nyu_set: Path) -> None:
    with TestSet(nyu_set) as ts:
        gts = ts.depths[:]
    result = evaluate(constant_predictor, nyu_set, batch_size=2, progress=False)
    expected = expected_constant_baseline(gts, nyu_masks(gts), (0.01, 10.0))
    assert result.means == pytest.approx(expected, rel=1e-9)
    assert [row.valid_pixels for row in result.rows] == [int(m.sum()) for m in nyu_masks(gts)]
    assert result.protocol["network_K"] == TRAIN_K.tolist()


@pytest.mark.slow
def test_scannet_constant_baseline_and_protocol_override(scannet_set: Path, capsys: pytest.CaptureFixture) -> None:
    with TestSet(scannet_set) as ts:
        gts = ts.depths[:]
    result = evaluate(constant_predictor, scannet_set, progress=False)
    assert result.protocol["name"] == "scannet"
    assert result.means == pytest.approx(expected_constant_baseline(gts, [gt > 0 for gt in gts], (0.1, 10.0)), rel=1e-9)
    capsys.readouterr()
    overridden = evaluate(constant_predictor, scannet_set, protocol="nyu", progress=False)
    printed = capsys.readouterr().out
    assert "protocol nyu:" in printed and "overrides the test set's 'scannet'" in printed
    assert overridden.protocol["name"] == "nyu" and overridden.testset["protocol"] == "scannet"
    assert overridden.means == pytest.approx(expected_constant_baseline(gts, nyu_masks(gts), (0.01, 10.0)), rel=1e-9)


def _read_ply(path: Path) -> tuple[str, np.ndarray, np.ndarray]:
    """(format, (M, 3) float32 points, (M, 3) uint8 colours) of one of our PLY files."""
    data = path.read_bytes()
    head, body = data.split(b"end_header\n", 1)
    lines = head.decode().splitlines()
    assert lines[0] == "ply"
    fmt = lines[1].split()[1]
    count = int(next(line for line in lines if line.startswith("element vertex")).split()[-1])
    if fmt == "binary_little_endian":
        v = np.frombuffer(body, dtype=[("xyz", "<f4", (3,)), ("rgb", "u1", (3,))], count=count)
        assert len(body) == 15 * count
        return fmt, v["xyz"], v["rgb"]
    table = np.loadtxt(body.decode().splitlines(), ndmin=2)
    assert len(table) == count
    return fmt, table[:, :3].astype(np.float32), table[:, 3:].astype(np.uint8)


@pytest.mark.slow
def test_outputs_metrics_csv_vis_and_ply(nyu_set: Path, tmp_path: Path) -> None:
    out = tmp_path / "eval"
    with TestSet(nyu_set) as ts:
        gts, images = ts.depths[:], ts.images[:]
        sha = ts.manifest["sha256"]
    result = evaluate(
        constant_predictor,
        nyu_set,
        out_dir=out,
        save_vis=1,
        save_ply=2,
        progress=False,
        meta={"checkpoint": "stand-in"},
    )
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["means"] == pytest.approx(result.means)
    assert metrics["testset"]["sha256"] == sha and metrics["counts"] == {"images": 3, "evaluated": 3, "excluded": 0}
    assert metrics["protocol"]["effective_window"] == [44, 464, 40, 601] and metrics["run"] == {
        "checkpoint": "stand-in"
    }
    assert metrics["paper_indoordepth"]["abs_rel"] == 0.126

    with open(out / "per_image.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["name"] for r in rows] == ["nyu_labeled_4", "nyu_labeled_1", "nyu_labeled_5"]
    assert [float(r["abs_rel"]) for r in rows] == [row.metrics["abs_rel"] for row in result.rows]
    assert float(rows[0]["scale"]) == result.rows[0].scale

    for name in ("worst.png", "best.png"):
        grid = cv2.imread(str(out / "vis" / name))
        assert grid.shape == (240, 4 * 320, 3)

    plys = sorted((out / "ply").iterdir())
    assert [p.name for p in plys] == ["0000_nyu_labeled_4.ply", "0001_nyu_labeled_1.ply"]
    fmt, points, colours = _read_ply(plys[0])
    assert fmt == "binary_little_endian" and len(points) == 448 * 608
    # The constant prediction becomes median(gt) after scaling: a plane z = const.
    median = np.median(gts[0][nyu_masks(gts)[0]])
    np.testing.assert_allclose(points[:, 2], median, rtol=1e-6)
    # First point: pixel (u, v) = (16, 16) back-projected with the 640×480 intrinsics.
    K = TestSet(nyu_set).intrinsics
    np.testing.assert_allclose(
        points[0], [(16 - K[0, 2]) * median / K[0, 0], (16 - K[1, 2]) * median / K[1, 1], median], rtol=1e-5
    )
    np.testing.assert_array_equal(colours[0], images[0][16, 16])


def test_ascii_and_binary_ply_agree(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    points = rng.normal(size=(50, 3)).astype(np.float32)
    colours = rng.integers(0, 256, (50, 3), dtype=np.uint8)
    write_ply(tmp_path / "b.ply", points, colours)
    write_ply(tmp_path / "a.ply", points, colours, binary=False)
    _, pb, cb = _read_ply(tmp_path / "b.ply")
    fmt, pa, ca = _read_ply(tmp_path / "a.ply")
    assert fmt == "ascii"
    np.testing.assert_array_equal(pb, points)
    np.testing.assert_array_equal(cb, colours)
    np.testing.assert_array_equal(ca, colours)
    np.testing.assert_allclose(pa, points, rtol=1e-5, atol=1e-6)


def test_images_without_ground_truth_are_excluded(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    rgbs = rng.integers(0, 256, (2, 480, 640, 3), dtype=np.uint8)
    depths = rng.uniform(1.0, 5.0, (2, 480, 640)).astype(np.float32)
    depths[1, 40:470] = 0.0  # nothing valid inside the eval window
    out = tmp_path / "t.h5"
    build_nyu_testset(
        write_labeled_mat(tmp_path / "l.mat", rgbs, depths),
        write_splits_mat(tmp_path / "s.mat", [1, 2], []),
        out,
        write=WriteOptions(progress=False),
    )
    result = evaluate(constant_predictor, out, out_dir=tmp_path / "eval", progress=False)
    assert result.excluded == ["nyu_labeled_2"] and result.num_evaluated == 1
    assert result.means["abs_rel"] == pytest.approx(result.rows[0].metrics["abs_rel"])
    assert "1 image(s) without valid ground truth excluded: nyu_labeled_2" in result.format_table()
    metrics = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert metrics["counts"] == {"images": 2, "evaluated": 1, "excluded": 1}
    csv_rows = list(csv.DictReader(open(tmp_path / "eval" / "per_image.csv", newline="")))
    assert csv_rows[1]["valid_pixels"] == "0" and csv_rows[1]["abs_rel"] == ""


def test_table_has_the_paper_row_beneath(nyu_set: Path) -> None:
    result = evaluate(constant_predictor, nyu_set, progress=False)
    assert isinstance(result, EvalResult)
    header, ours, paper = result.format_table().splitlines()
    assert header.split() == ["AbsRel", "Log10", "RMS", "d<1.25", "d<1.25^2", "d<1.25^3", "SqRel", "RMSlog"]
    assert ours.startswith("ours (nyu, 3 img)") and f"{result.means['abs_rel']:.3f}" in ours
    assert paper.split()[2:] == ["0.126", "0.054", "0.494", "0.845", "0.965", "0.991", "-", "-"]


def test_bad_predictor_output_and_arguments(nyu_set: Path) -> None:
    with pytest.raises(ValueError, match=r"predict_disparity returned shape \(3, 256, 320\)"):
        evaluate(lambda x, K: torch.ones(len(x), 256, 320), nyu_set, progress=False)
    with pytest.raises(ValueError, match="need out_dir"):
        evaluate(constant_predictor, nyu_set, save_vis=2, progress=False)
