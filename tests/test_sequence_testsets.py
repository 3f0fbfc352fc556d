"""`build-testset sequence` from tiny 7-Scenes, TUM RGB-D and ScanNet sequences, its `sequence` protocol
and `indoor-eval --baselines` on it."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
import torch
from torch import Tensor

from helpers.checkpoints import random_depth_net, write_checkpoint
from helpers.sequences import (
    PLANE_M,
    SCANNET_COLOUR,
    SCANNET_COLOUR_K,
    TUM,
    TUM_DISTORTION,
    TUM_K,
    network_K,
    real_frames,
    tum_entries,
    write_scannet,
    write_seven_scenes,
    write_tum,
)
from helpers.shards import TINY_BUILD
from helpers.testsets import make_nyu_testset
from indoordepth.cli.eval import main as eval_main
from indoordepth.cli.prep import main as prep_main
from indoordepth.evaluate import METRIC_NAMES, PROTOCOLS, compute_depth_metrics, evaluate
from indoordepth.evaluate.baselines import constant_disparity, layout_prior
from indoordepth.pipeline.frames import resize_rgb
from indoordepth.pipeline.testset_builders import WriteOptions, build_sequence_testset
from indoordepth.pipeline.testset_reader import TestSet, TestSetError, manifest_path
from indoordepth.provenance import sha256_file

SEQUENCE = PROTOCOLS["sequence"]


def matrix(K: tuple[float, float, float, float]) -> np.ndarray:
    fx, fy, cx, cy = K
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def plane(metres: float) -> np.ndarray:
    """The helpers' 640×480 depth plane in metres as stored: 0 at its two invalid pixels (0 and 65535)."""
    depth = np.full((480, 640), np.float32(metres))
    depth[0, 0] = depth[479, 639] = 0.0
    return depth


def build(*argv: str) -> int:
    return prep_main(["build-testset", "sequence", "--no-progress", *argv])


def one_error_line(capsys: pytest.CaptureFixture, command: str) -> str:
    """stderr of the last command, checked to be one line `COMMAND…: error: …` (parse errors name no subcommand)."""
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(command) and ": error: " in err, err
    return err


# ------------------------------------------------------------------------------------ building


def test_seven_scenes_set_stores_every_nth_frame_at_640x480_with_depth_in_metres_and_k(tmp_path: Path) -> None:
    K = (580.0, 581.0, 321.0, 239.0)
    write_seven_scenes(tmp_path / "root" / "chess", 7, intrinsics=K)
    out = tmp_path / "chess.h5"
    assert build("--source", "7scenes", "--every", "3", str(tmp_path / "root"), str(out)) == 0
    images = real_frames(7)
    with TestSet(out) as ts:
        assert ts.protocol == "sequence" and len(ts) == 3
        assert ts.names == [f"chess/frame-{n:06d}.color.png" for n in (0, 3, 6)]
        assert ts.indices.tolist() == [0, 3, 6]
        assert ts.image_K is not None and ts.image_K.shape == (3, 3, 3)
        for k, n in enumerate((0, 3, 6)):
            np.testing.assert_array_equal(ts.image(k), images[n])
            np.testing.assert_array_equal(ts.depth(k), plane(PLANE_M))  # mm / 1000; 0 and 65535 → 0
            np.testing.assert_array_equal(ts.image_intrinsics(k), matrix(K))
        np.testing.assert_array_equal(ts.intrinsics, matrix(K))
        manifest = ts.verify()
    assert manifest is not None and manifest["sha256"] == sha256_file(out)
    assert manifest["protocol"] == "sequence" and manifest["num_images"] == 3
    inputs = manifest["inputs"]
    assert (inputs["source"], inputs["every"], inputs["frames"]) == ("7scenes", 3, ":")
    (scene,) = inputs["sequences"]
    assert scene["name"] == "chess" and scene["usable_frames"] == 7 and scene["kept"] == 3
    assert scene["camera"]["origin"].endswith("camera-intrinsics.txt")
    assert scene["intrinsics_640x480"] == list(K)
    assert [f["rgb"] for f in inputs["files"]] == [f"chess/frame-{n:06d}.color.png" for n in (0, 3, 6)]


def test_frames_slice_the_usable_frames_of_each_sequence_before_every(tmp_path: Path) -> None:
    for scene in ("office", "chess"):
        write_seven_scenes(tmp_path / "root" / scene, 6)
    out = tmp_path / "t.h5"
    assert build("--source", "7scenes", "--frames", "1:5", "--every", "2", str(tmp_path / "root"), str(out)) == 0
    with TestSet(out) as ts:
        assert ts.names == [f"{scene}/frame-{n:06d}.color.png" for scene in ("chess", "office") for n in (1, 3)]
        assert ts.indices.tolist() == [1, 3, 1, 3]
        # Without camera-intrinsics.txt: the published 7-Scenes camera.
        np.testing.assert_array_equal(ts.image_intrinsics(2), matrix((585.0, 585.0, 320.0, 240.0)))
    last = tmp_path / "last.h5"
    assert (
        build("--source", "7scenes", "--every", "1", "--frames=-2:", str(tmp_path / "root" / "chess"), str(last)) == 0
    )
    with TestSet(last) as ts:
        assert ts.names == ["chess/frame-000004.color.png", "chess/frame-000005.color.png"]


def test_tum_set_is_undistorted_with_k_kept_and_its_depth_divided_by_5000(tmp_path: Path) -> None:
    folder = write_tum(tmp_path / "fr1", 6, depth_m=2.0)
    out = tmp_path / "tum.h5"
    assert build("--source", "tum", "--every", "2", str(folder), str(out)) == 0
    entries = tum_entries(folder)
    with TestSet(out) as ts:
        assert ts.names == [f"fr1/{Path(entries[n][1]).name}" for n in (0, 2, 4)] and ts.indices.tolist() == [0, 2, 4]
        for k, n in enumerate((0, 2, 4)):
            raw = cv2.cvtColor(cv2.imread(str(TUM / entries[n][1])), cv2.COLOR_BGR2RGB)
            undistorted = cv2.undistort(raw, matrix(TUM_K), np.array(TUM_DISTORTION))
            difference = np.abs(ts.image(k).astype(int) - undistorted)
            assert difference.mean() < 0.2 and (difference > 2).mean() < 0.01  # OpenCV's two remaps agree
            np.testing.assert_array_equal(ts.image_intrinsics(k), matrix(TUM_K))
            depth = ts.depth(k)
            assert set(np.unique(depth)) <= {0.0, 2.0} and (depth == 2.0).mean() > 0.9  # 10000 / 5000; 0 outside
        files = TestSet(out).manifest["inputs"]["files"]
    assert [f["depth"] for f in files] == [tum_entries(folder, "depth.txt")[n][1] for n in (0, 2, 4)]


def test_scannet_scene_colour_is_area_resized_its_depth_brought_onto_it_and_k_scaled(tmp_path: Path) -> None:
    folder = write_scannet(tmp_path / "scans" / "scene0000_00", 2)
    out = tmp_path / "scannet.h5"
    assert build("--source", "scannet", "--every", "1", str(tmp_path / "scans"), str(out)) == 0
    fx, fy, cx, cy = SCANNET_COLOUR_K
    sx, sy = 640 / SCANNET_COLOUR[0], 480 / SCANNET_COLOUR[1]
    with TestSet(out) as ts:
        assert ts.names == ["scene0000_00/0.jpg", "scene0000_00/1.jpg"] and ts.indices.tolist() == [0, 1]
        for k in range(2):
            colour = cv2.cvtColor(cv2.imread(str(folder / "color" / f"{k}.jpg")), cv2.COLOR_BGR2RGB)
            np.testing.assert_array_equal(ts.image(k), resize_rgb(colour, (640, 480)))
            np.testing.assert_allclose(ts.image_intrinsics(k), matrix((fx * sx, fy * sy, cx * sx, cy * sy)), rtol=1e-12)
            depth = ts.depth(k)
            assert set(np.unique(depth)) <= {0.0, np.float32(PLANE_M)} and (depth > 0).mean() > 0.95


def test_nyu_sets_hold_one_k_and_no_per_image_dataset(tmp_path: Path) -> None:
    out = make_nyu_testset(tmp_path, count=2, test=(1, 2))[0]
    with h5py.File(out) as f:
        assert sorted(f) == ["depths", "images", "indices", "names"]
    with TestSet(out) as ts:
        assert ts.image_K is None
        np.testing.assert_array_equal(ts.image_intrinsics(1), ts.intrinsics)


def test_reader_refuses_a_per_image_k_of_the_wrong_shape(tmp_path: Path) -> None:
    write_seven_scenes(tmp_path / "root" / "chess", 2)
    out = tmp_path / "t.h5"
    build_sequence_testset(
        "7scenes", tmp_path / "root", out, every=1, write=WriteOptions(progress=False), log=lambda line: None
    )
    with h5py.File(out, "a") as f:
        del f["K"]
        f["K"] = np.zeros((2, 3, 4))
    with pytest.raises(TestSetError, match=r"t\.h5: 'K' has shape \(2, 3, 4\), expected \(2, 3, 3\)"):
        TestSet(out)


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("missing folder", "nowhere: no such file or folder"),
        ("bad --frames", "argument --frames: expected A:B, got '3-5'"),
        ("tum without depth", "fr1: no depth frames (no depth.txt: colour frames only): a test set needs ground truth"),
        ("7scenes without depth", "chess: no frame with both frame-NNNNNN.color and frame-NNNNNN.depth.png"),
        ("no frame selected", "frames 50:60 every 10 keeps no frame (usable frames: chess 2)"),
        ("not a sequence source", "argument --source: invalid choice: 'video'"),
    ],
)
def test_bad_inputs_are_one_line_naming_the_file_and_write_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture, case: str, message: str
) -> None:
    root = tmp_path / "root"
    if case == "tum without depth":
        (write_tum(root / "fr1", 2) / "depth.txt").unlink()
    else:
        write_seven_scenes(root / "chess", 2)
    if case == "7scenes without depth":
        for depth in (root / "chess").glob("*.depth.png"):
            depth.unlink()
    if case == "missing folder":
        root = tmp_path / "nowhere"
    source = {"tum without depth": "tum", "not a sequence source": "video"}.get(case, "7scenes")
    extra = {"bad --frames": ["--frames", "3-5"], "no frame selected": ["--frames", "50:60"]}.get(case, [])
    out = tmp_path / "out" / "t.h5"
    assert build("--source", source, *extra, str(root), str(out)) == 1
    assert message in one_error_line(capsys, "indoor-prep")
    assert not out.parent.exists()


# ------------------------------------------------------------------------------------ protocol


def test_sequence_protocol_crops_to_the_network_aspect_and_moves_k_with_it() -> None:
    rgb = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    np.testing.assert_array_equal(SEQUENCE.prepare_input(rgb), resize_rgb(np.ascontiguousarray(rgb[:, 20:620])))
    assert SEQUENCE.prediction_window == (0, 480, 20, 620) and SEQUENCE.prediction_size == (600, 480)
    K = SEQUENCE.network_intrinsics(matrix(TUM_K))
    expected = [[517.3 * 320 / 600, 0, (318.6 - 20) * 320 / 600], [0, 516.5 * 256 / 480, 255.3 * 256 / 480], [0, 0, 1]]
    np.testing.assert_allclose(K, expected, rtol=1e-12)
    np.testing.assert_allclose(K, network_K(TUM_K, (640, 480)), rtol=1e-12)  # what build-shards gives the frames
    gt = np.full((480, 640), 3.0, dtype=np.float32)
    gt[0, 100], gt[1, 100], gt[2, 100] = 0.01, 10.0, 9.99
    mask = SEQUENCE.valid_mask(gt)
    assert mask.sum() == 480 * 600 - 2 and not mask[:, :20].any() and not mask[:, 620:].any() and mask[2, 100]
    assert "valid 0.01 < gt < 10.0 inside effective_window = rows 0:480, cols 20:620" in SEQUENCE.describe()
    assert SEQUENCE.as_dict()["input_crop"] == [0, 20] and SEQUENCE.clamp == (0.01, 10.0)


def test_each_image_is_fed_its_own_k_and_the_constant_baseline_is_scored_alike(tmp_path: Path) -> None:
    write_seven_scenes(tmp_path / "root" / "a", 2, intrinsics=(500.0, 500.0, 300.0, 250.0))
    write_seven_scenes(tmp_path / "root" / "b", 2, intrinsics=(600.0, 610.0, 330.0, 230.0), depth_m=4.0)
    out = tmp_path / "t.h5"
    build_sequence_testset(
        "7scenes", tmp_path / "root", out, every=1, write=WriteOptions(progress=False), log=lambda line: None
    )
    seen: list[Tensor] = []

    def recording(images: Tensor, K: Tensor) -> Tensor:
        seen.extend(K)
        return torch.full((len(images), 1, 256, 320), 0.5)

    result = evaluate(recording, out, batch_size=4, progress=False, baselines={"constant": constant_disparity})
    with TestSet(out) as ts:
        for i, K in enumerate(seen):
            expected = SEQUENCE.network_intrinsics(ts.image_intrinsics(i))
            np.testing.assert_allclose(K.numpy(), expected, rtol=1e-6)
        gts = ts.depths[:]
    assert not torch.equal(seen[0], seen[2])
    assert result.protocol["per_image_K"] is True
    rows = []
    for gt in gts:  # the median-scaled constant, written out: median(gt) on the valid pixels, clamped
        valid = gt[:, 20:620][(gt[:, 20:620] > 0.01) & (gt[:, 20:620] < 10)].astype(np.float64)
        rows.append(compute_depth_metrics(valid, np.clip(np.full_like(valid, np.median(valid)), 0.01, 10)))
    expected_means = {k: float(np.mean([r[k] for r in rows])) for k in METRIC_NAMES}
    assert result.means == pytest.approx(expected_means, rel=1e-9)  # a constant prediction *is* the baseline
    assert result.baselines["constant"] == pytest.approx(expected_means, rel=1e-9)
    table = result.format_table().splitlines()
    assert table[1].startswith("ours (sequence, 4 img)") and table[2].startswith("constant baseline")
    assert len(table) == 3  # the paper has no row for this protocol


# ------------------------------------------------------------------------------------ indoor-eval


@pytest.mark.slow
def test_indoor_eval_with_baselines_stores_the_constant_beside_the_models_metrics(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    testset = tmp_path / "tum.h5"
    assert build("--source", "tum", "--every", "1", str(write_tum(tmp_path / "fr1", 2)), str(testset)) == 0
    model = write_checkpoint(tmp_path / "model.pt", random_depth_net())
    out = tmp_path / "eval"
    argv = [str(model), str(testset), "--out", str(out), "--device", "cpu", "--no-progress", "--baselines"]
    assert eval_main(argv) == 0
    printed = capsys.readouterr().out
    assert "protocol sequence: input crop 0 px top and bottom, 20 px left and right (600x480)" in printed
    assert "valid 0.01 < gt < 10.0 inside effective_window = rows 0:480, cols 20:620" in printed
    assert "constant baseline" in printed and "IndoorDepth (paper)" not in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics["constant"]) == set(METRIC_NAMES) and "layout_prior" not in metrics
    assert metrics["constant"] == pytest.approx(evaluate(constant_disparity, testset, progress=False).means)
    assert metrics["means"] != metrics["constant"] and metrics["paper_indoordepth"] is None
    assert metrics["testset"]["sha256"] == json.loads(manifest_path(testset).read_text())["sha256"]


@pytest.mark.slow
def test_indoor_eval_baselines_shards_without_depth_is_one_line(
    tmp_path: Path, tiny_shards: Path, capsys: pytest.CaptureFixture
) -> None:
    write_seven_scenes(tmp_path / "root" / "chess", 1)
    testset = tmp_path / "t.h5"
    build_sequence_testset(
        "7scenes", tmp_path / "root", testset, write=WriteOptions(progress=False), log=lambda line: None
    )
    model = write_checkpoint(tmp_path / "model.pt", random_depth_net())
    assert eval_main([str(model), str(testset), "--baselines-shards", str(tiny_shards), "--no-progress"]) == 1
    assert "the shards carry no depth (build them with --with-depth)" in one_error_line(capsys, "indoor-eval")
    assert not (tmp_path / "eval-t-sequence").exists()


@pytest.mark.slow
def test_indoor_eval_baselines_shards_stores_the_layout_prior_of_shards_with_depth(
    tmp_path: Path, tiny_raw_root: Path, capsys: pytest.CaptureFixture
) -> None:
    shards = tmp_path / "shards"
    assert prep_main(["build-shards", str(tiny_raw_root), str(shards), *TINY_BUILD, "--with-depth"]) == 0
    write_seven_scenes(tmp_path / "root" / "chess", 2)
    testset = tmp_path / "t.h5"
    build_sequence_testset(
        "7scenes", tmp_path / "root", testset, every=1, write=WriteOptions(progress=False), log=lambda line: None
    )
    model = write_checkpoint(tmp_path / "model.pt", random_depth_net())
    out = tmp_path / "eval"
    argv = [str(model), str(testset), "--out", str(out), "--baselines-shards", str(shards), "--no-progress"]
    assert eval_main(argv) == 0
    assert "layout prior baseline" in capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["layout_prior"] == pytest.approx(layout_prior([shards], testset).means)
    assert metrics["constant"] == pytest.approx(evaluate(constant_disparity, testset, progress=False).means)
    assert metrics["run"]["baselines_shards"] == [str(shards.resolve())]
