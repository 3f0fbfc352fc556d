"""`indoor-prep build-shards --source tum|7scenes|scannet|frames|video` end to end, on tiny sequences written
from the real frames of tests/data (tests/helpers/sequences.py)."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest

from helpers.runs import TINY_TRAIN
from helpers.sequences import (
    PLANE_M,
    SCANNET_COLOUR,
    SCANNET_COLOUR_K,
    SEVEN_SCENES_K,
    TUM_K,
    assumed_K,
    network_K,
    plane_depth,
    real_frames,
    tum_entries,
    write_frames,
    write_png,
    write_scannet,
    write_seven_scenes,
    write_tum,
    write_tum_list,
    write_video,
)
from indoordepth.cli.eval import main as eval_main
from indoordepth.cli.prep import main
from indoordepth.cli.train import main as train_main
from indoordepth.pipeline.shards import ShardReader
from indoordepth.training.dataset import ShardDataset

pytestmark = pytest.mark.slow

# Every frame a target, sources ±1: a sequence of N frames gives N − 2 samples.
TINY = ["--stride", "1", "--source-offset", "1", "--workers", "1", "--no-progress"]
DEPTH_SOURCES = ("tum", "7scenes", "scannet")


def build(source: str, root: Path, out: Path, *extra: str) -> int:
    return main(["build-shards", str(root), str(out), "--source", source, *TINY, *extra])


def manifest(out: Path) -> dict:
    return json.loads((out / "manifest.json").read_text())


def scene_records(out: Path) -> list[dict]:
    return [scene for shard in manifest(out)["shards"] for scene in shard["scenes"]]


def skipped(out: Path) -> list[dict]:
    return manifest(out)["skipped"]


def error_line(capsys: pytest.CaptureFixture[str]) -> str:
    """The one line a failed command wrote to stderr."""
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def write_root(source: str, root: Path, n: int = 3, name: str = "walk") -> Path:
    """A root holding one `source` sequence of `n` frames named `name` (a video: root/name.avi)."""
    if source == "tum":
        write_tum(root / name, n, depth_m=PLANE_M)
    elif source == "7scenes":
        write_seven_scenes(root / name, n)
    elif source == "scannet":
        write_scannet(root / name, n)
    elif source == "frames":
        write_frames(root / name, n)
    else:
        write_video(root / f"{name}.avi", n)
    return root


NATIVE = {  # each source's camera as its tiny sequence gives it, and the size of its colour images
    "tum": (TUM_K, (640, 480)),
    "7scenes": (SEVEN_SCENES_K, (640, 480)),
    "scannet": (SCANNET_COLOUR_K, SCANNET_COLOUR),
    "frames": (assumed_K((640, 480)), (640, 480)),
    "video": (assumed_K((640, 480)), (640, 480)),
}


@dataclass
class Built:
    source: str
    root: Path
    out: Path


@pytest.fixture(scope="module", params=["tum", "7scenes", "scannet", "frames", "video"])
def built(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Built:
    """A build of a 3-frame sequence of each source (with depth where the source has it); read only."""
    source = request.param
    folder = tmp_path_factory.mktemp(f"footage_{source}")
    root = write_root(source, folder / "root")
    out = folder / "out"
    extra = ["--with-depth"] if source in DEPTH_SOURCES else []
    assert build(source, root, out, *extra) == 0
    return Built(source, root, out)


def test_footage_build_verifies(built: Built, capsys: pytest.CaptureFixture[str]) -> None:
    m = manifest(built.out)
    assert m["totals"]["scenes"] == 1 and m["totals"]["samples"] == 1 and m["totals"]["frames"] == 3
    assert m["parameters"]["source"]["source"] == built.source and m["skipped"] == []
    assert main(["verify", str(built.out)]) == 0
    assert "OK: 1 shard(s), 3 frames, 1 samples" in capsys.readouterr().out


def test_footage_preview_writes_a_png(built: Built, tmp_path: Path) -> None:
    png = tmp_path / "preview.png"
    assert main(["preview", str(built.out), "--out", str(png), "--samples", "1"]) == 0
    image = cv2.imread(str(png))
    assert image is not None and image.shape[0] > 100 and image.shape[1] > 300


def test_shards_hold_the_scene_K_the_manifest_records(built: Built) -> None:
    [record] = scene_records(built.out)
    K, size = NATIVE[built.source]
    np.testing.assert_allclose(record["camera"]["K"], network_K(K, size), atol=1e-9)
    assert record["camera"]["native"]["size"] == list(size) and record["source"] == built.source
    [shard] = sorted((built.out / "shards").glob("*.h5"))
    with h5py.File(shard) as f:
        assert f["scene_K"].shape == (1, 3, 3) and f["scene_K"].dtype == np.float64
        np.testing.assert_array_equal(f["scene_K"][0], np.array(record["camera"]["K"]))
        assert f["frames"].shape == (3, 256, 320, 3)


def test_dataset_samples_carry_their_scene_K(built: Built) -> None:
    dataset = ShardDataset([built.out], seed=0, augment=False)
    [record] = scene_records(built.out)
    assert len(dataset) == 1
    np.testing.assert_allclose(dataset[0].K.numpy(), np.array(record["camera"]["K"], np.float32), rtol=1e-6)


@pytest.mark.parametrize("built", DEPTH_SOURCES, indirect=True)
def test_with_depth_is_the_plane_in_metres(built: Built) -> None:
    [shard] = sorted((built.out / "shards").glob("*.h5"))
    with h5py.File(shard) as f:
        depth = f["depth"][()]
    assert depth.shape == (3, 256, 320) and depth.dtype == np.float32
    valid = depth[depth > 0]
    assert valid.size > 0.9 * depth.size  # the invalid pixels and undistortion / field-of-view borders only
    np.testing.assert_array_equal(np.unique(valid), [np.float32(PLANE_M)])


@pytest.mark.parametrize("source", ["frames", "video"])
def test_with_depth_is_refused_for_sources_without_depth(
    source: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write_root(source, tmp_path / "root")
    assert build(source, root, tmp_path / "out", "--with-depth") == 1
    line = error_line(capsys)
    assert "--with-depth" in line and f"a {source} sequence has no depth" in line
    assert not (tmp_path / "out" / "manifest.json").exists()


def test_scenes_of_different_cameras_give_each_sample_its_own_K(tmp_path: Path) -> None:
    root = tmp_path / "root"
    own = (500.0, 502.0, 300.0, 250.0)
    write_seven_scenes(root / "a_kitchen", 4, intrinsics=own)
    write_seven_scenes(root / "b_office", 4, video="nyu_1")  # the published camera
    out = tmp_path / "out"
    assert build("7scenes", root, out) == 0
    expected = {"a_kitchen": network_K(own, (640, 480)), "b_office": network_K(SEVEN_SCENES_K, (640, 480))}
    assert {r["name"]: r["camera"]["K"] for r in scene_records(out)} == {k: v.tolist() for k, v in expected.items()}
    [shard] = sorted((out / "shards").glob("*.h5"))  # both scenes in one shard
    reader = ShardReader(shard)
    dataset = ShardDataset([out], seed=0, augment=False)
    assert len(dataset) == len(reader) == 4
    for i in range(len(dataset)):
        scene = reader.sample(i).target_name.split("/")[0]
        np.testing.assert_allclose(reader.sample(i).K, expected[scene])
        np.testing.assert_allclose(dataset[i].K.numpy(), expected[scene].astype(np.float32), rtol=1e-6)
    assert not np.allclose(expected["a_kitchen"], expected["b_office"])


def test_partitions_of_a_two_scene_footage_root_merge_into_the_single_build(tmp_path: Path) -> None:
    root = tmp_path / "root"
    write_frames(root / "a", 3)
    write_frames(root / "b", 3, video="nyu_1")
    full, a, b = tmp_path / "full", tmp_path / "a", tmp_path / "b"
    one_scene_a_shard = ["--shard-frames", "1"]
    assert build("frames", root, full, *one_scene_a_shard) == 0
    assert build("frames", root, a, *one_scene_a_shard, "--partition", "1/2") == 0
    assert build("frames", root, b, *one_scene_a_shard, "--partition", "2/2") == 0
    assert [p.name for p in sorted((a / "shards").glob("*.h5"))] == ["train-00000.h5"]
    assert [p.name for p in sorted((b / "shards").glob("*.h5"))] == ["train-00001.h5"]
    assert main(["merge", str(a), str(b)]) == 0
    merged, reference = manifest(a), manifest(full)
    assert merged["dataset_sha256"] == reference["dataset_sha256"] and merged["totals"] == reference["totals"]
    assert main(["verify", str(a)]) == 0
    assert len(ShardDataset([a], seed=0, augment=False)) == 2


def test_same_footage_gives_the_same_dataset_sha256(tmp_path: Path) -> None:
    root = tmp_path / "root"
    write_tum(root / "seq", 4, depth_m=PLANE_M)
    moved = tmp_path / "elsewhere" / "root"
    shutil.copytree(root, moved)
    outs = [tmp_path / "one", tmp_path / "two", tmp_path / "moved"]
    for source_root, out in zip([root, root, moved], outs, strict=True):
        assert build("tum", source_root, out, "--with-depth") == 0
    digests = [manifest(out)["dataset_sha256"] for out in outs]
    assert digests[0] == digests[1], "the same inputs, the same dataset"
    assert digests[0] == digests[2], "the same footage in another folder, the same dataset"


def test_source_offset_in_seconds_reports_the_frames_it_chose(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write_seven_scenes(tmp_path / "root" / "walk", 8).parent
    out = tmp_path / "out"
    assert build("7scenes", root, out, "--source-offset", "0.1s", "--stride", "0.1s") == 0
    printed = capsys.readouterr().out
    assert "walk: stride 3 frames, source offset 3 frames" in printed  # 0.1 s at 30 Hz
    reader = ShardReader(sorted((out / "shards").glob("*.h5"))[0])
    names = [[reader.sample(i).target_name] for i in range(len(reader))]
    assert names == [["walk/frame-000003.color.png"]]  # targets 0, 3, 6: only 3 has both sources in 8 frames
    assert manifest(out)["parameters"]["sampling"] == {"source_offset": "0.1s", "stride": "0.1s"}


def test_auto_source_offset_reports_the_offset_it_chose_and_uses_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "root"
    write_frames(root / "walk", 8)
    out = tmp_path / "out"
    assert build("frames", root, out, "--source-offset", "auto") == 0
    printed = capsys.readouterr().out
    [line] = [line for line in printed.splitlines() if "--source-offset auto chose" in line]
    chosen = int(line.split("chose ")[1].split(" frame")[0])
    assert line.startswith("walk: ") and "1: " in line and "NYU's sources move it 17.6" in line
    assert 1 <= chosen <= 3  # 2k < 8 frames
    with h5py.File(sorted((out / "shards").glob("*.h5"))[0]) as f:
        names = [n.decode() for n in f["frame_names"][()]]
        samples = f["samples"][()]
    index = [int(n.split("_")[-1].split(".")[0]) for n in names]
    for t, before, after in samples:
        assert index[t] - index[before] == chosen == index[after] - index[t]
    assert len(samples) == 8 - 2 * chosen


def test_auto_source_offset_is_refused_for_nyu(
    make_raw_root, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_raw_root({"bedroom_0001": ("nyu_0", 3)})
    assert main(["build-shards", str(root), str(tmp_path / "out"), "--source-offset", "auto", "--no-progress"]) == 1
    assert "--source-offset auto measures the image motion of footage" in error_line(capsys)


def test_static_frames_are_dropped_and_recorded(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    frames = real_frames(4)
    held_still = [frames[0]] * 3 + frames[1:]  # the camera held still for 3 frames, then moving
    root = tmp_path / "root"
    write_frames(root / "walk", 6, images=held_still)
    out = tmp_path / "out"
    assert build("frames", root, out) == 0
    assert manifest(out)["totals"]["samples"] == 2  # of targets 1–4, those at 1 and 2 have a still source
    [entry] = skipped(out)
    assert entry["item"] == "walk" and entry["reason"].startswith("2 of 4 samples static and dropped")
    assert "--static-threshold 1" in entry["reason"]
    assert "2 of 4 samples static and dropped" in capsys.readouterr().out
    kept = tmp_path / "kept"
    assert build("frames", root, kept, "--static-threshold", "0") == 0
    assert manifest(kept)["totals"]["samples"] == 4 and skipped(kept) == []


def test_a_sequence_of_identical_frames_gives_no_sample(tmp_path: Path) -> None:
    root = tmp_path / "root"
    write_frames(root / "still", 4, images=[real_frames(1)[0]] * 4)
    write_frames(root / "walk", 3)
    out = tmp_path / "out"
    assert build("frames", root, out) == 0
    assert [r["name"] for r in scene_records(out)] == ["walk"]
    reasons = [e["reason"] for e in skipped(out) if e["item"] == "still"]
    assert reasons[0].startswith("2 of 2 samples static and dropped")
    assert reasons[-1] == "no sample left after unreadable and static frames"


@pytest.mark.parametrize("source", ["frames", "video"])
def test_footage_without_intrinsics_warns_once_with_the_assumed_field_of_view(
    source: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write_root(source, tmp_path / "root", name="a")
    write_root(source, root, name="b")
    assert build(source, root, tmp_path / "out") == 0
    warnings = [line for line in capsys.readouterr().out.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "assuming a 60° horizontal field of view" in warnings[0]
    assert "--intrinsics" in warnings[0]
    assert build(source, root, tmp_path / "wide", "--field-of-view", "90") == 0
    warnings = [line for line in capsys.readouterr().out.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "90°" in warnings[0]
    assert [r["camera"]["K"] for r in scene_records(tmp_path / "wide")] == [
        network_K(assumed_K((640, 480), 90.0), (640, 480)).tolist()
    ] * 2
    assert build(source, root, tmp_path / "given", "--intrinsics", "500,500,320,240") == 0
    assert not [line for line in capsys.readouterr().out.splitlines() if line.startswith("warning:")]
    assert scene_records(tmp_path / "given")[0]["camera"]["K"] == network_K((500, 500, 320, 240), (640, 480)).tolist()


def test_crop_removes_pixels_before_the_aspect_crop(tmp_path: Path) -> None:
    root = write_root("7scenes", tmp_path / "root")
    out = tmp_path / "out"
    assert build("7scenes", root, out, "--crop", "16") == 0
    [record] = scene_records(out)
    np.testing.assert_allclose(record["camera"]["K"], network_K(SEVEN_SCENES_K, (640, 480), crop=16))


@pytest.mark.parametrize("source", ["video", "7scenes"])
def test_a_root_that_is_one_sequence_builds_as_one_scene(source: str, tmp_path: Path) -> None:
    folder = write_root(source, tmp_path / "root", name="kitchen")
    root = folder / ("kitchen.avi" if source == "video" else "kitchen")
    out = tmp_path / "out"
    assert build(source, root, out) == 0
    [record] = scene_records(out)
    assert record["name"] == "kitchen" and record["path"] == "." and record["num_samples"] == 1


def test_tum_colour_frames_without_depth_are_recorded_as_not_used(tmp_path: Path) -> None:
    seq = write_tum(tmp_path / "root" / "seq", 5)
    depth = tum_entries(seq, "depth.txt")
    write_tum_list(seq, "depth.txt", depth[:2] + depth[3:])
    out = tmp_path / "out"
    assert build("tum", tmp_path / "root", out) == 0
    assert skipped(out) == [
        {"item": "seq", "reason": "1 of 5 colour frames have no depth frame within 0.02 s and are not used"}
    ]
    assert manifest(out)["totals"]["samples"] == 2  # 4 frames paired: targets 1 and 2


def test_rerun_reuses_the_shard_and_a_changed_intrinsics_file_rebuilds_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "root"
    write_seven_scenes(root / "walk", 3, intrinsics=(500.0, 500.0, 320.0, 240.0))
    out = tmp_path / "out"
    assert build("7scenes", root, out) == 0
    capsys.readouterr()
    assert build("7scenes", root, out) == 0
    assert "(0 written, 1 reused)" in capsys.readouterr().out
    write_seven_scenes(root / "walk", 0, intrinsics=(520.0, 520.0, 320.0, 240.0))
    assert build("7scenes", root, out) == 0
    assert "(1 written, 0 reused)" in capsys.readouterr().out
    [record] = scene_records(out)
    np.testing.assert_allclose(record["camera"]["K"], network_K((520.0, 520.0, 320.0, 240.0), (640, 480)))
    assert main(["verify", str(out)]) == 0


# ------------------------------------------------------------------------------ bad inputs


def test_tum_sequence_without_rgb_list_is_one_error_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    seq = write_tum(tmp_path / "seq", 3)
    (seq / "rgb.txt").unlink()
    assert build("tum", seq, tmp_path / "out") == 1
    line = error_line(capsys)
    assert str(seq / "rgb.txt") in line and "no such list file" in line


def test_corrupt_colour_frame_is_skipped_and_recorded(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = write_root("7scenes", tmp_path / "root", n=7)
    bad = root / "walk" / "frame-000005.color.png"
    bad.write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
    out = tmp_path / "out"
    assert build("7scenes", root, out) == 0
    items = {e["item"]: e["reason"] for e in skipped(out)}
    assert items == {
        "walk/frame-000005.color.png": "not a decodable image",
        "walk": "2 of 5 samples dropped: a frame they use is unreadable",  # targets 4 and 5
    }
    assert manifest(out)["totals"]["samples"] == 3
    assert "walk/frame-000005.color.png: not a decodable image" in capsys.readouterr().out


def test_depth_map_of_the_wrong_size_is_skipped_and_recorded(tmp_path: Path) -> None:
    root = write_root("7scenes", tmp_path / "root", n=5)
    write_png(root / "walk" / "frame-000003.depth.png", plane_depth((320, 240)))
    out = tmp_path / "out"
    assert build("7scenes", root, out, "--with-depth") == 0
    items = {e["item"]: e["reason"] for e in skipped(out)}
    assert items["walk/frame-000003.depth.png"] == "depth is 320x240, expected 640x480"
    assert manifest(out)["totals"]["samples"] == 1  # only target 1 (frames 0–2) is left


def test_skipped_depth_map_is_recorded_under_its_own_name(tmp_path: Path) -> None:
    root = write_root("7scenes", tmp_path / "root", n=5)
    write_png(root / "walk" / "frame-000003.depth.png", plane_depth((320, 240)))
    out = tmp_path / "out"
    assert build("7scenes", root, out, "--with-depth") == 0
    assert {"item": "walk/frame-000003.depth.png", "reason": "depth is 320x240, expected 640x480"} in skipped(out)


def test_depth_map_of_the_wrong_size_drops_the_same_samples_without_depth(tmp_path: Path) -> None:
    """As NYU's damaged depth frames: the samples do not depend on --with-depth."""
    root = write_root("7scenes", tmp_path / "root", n=5)
    write_png(root / "walk" / "frame-000003.depth.png", plane_depth((320, 240)))
    with_depth, without = tmp_path / "with", tmp_path / "without"
    assert build("7scenes", root, with_depth, "--with-depth") == 0
    assert build("7scenes", root, without) == 0
    assert manifest(without)["totals"]["samples"] == manifest(with_depth)["totals"]["samples"] == 1


def test_scannet_depth_of_another_size_than_the_first_is_recorded(tmp_path: Path) -> None:
    depth = [plane_depth((640, 480))] * 5
    depth[3] = plane_depth((320, 240))
    root = tmp_path / "root"
    write_scannet(root / "scene0000_00", 5, depth_images=depth)
    out = tmp_path / "out"
    assert build("scannet", root, out, "--with-depth") == 0
    items = {e["item"]: e["reason"] for e in skipped(out)}
    assert items["scene0000_00/3.png"] == "depth is 320x240, expected 640x480"


def test_out_of_order_timestamp_list_is_one_error_naming_the_file_and_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    seq = write_tum(tmp_path / "root" / "seq", 4)
    entries = tum_entries(seq, "depth.txt")
    entries[1], entries[2] = entries[2], entries[1]
    write_tum_list(seq, "depth.txt", entries)
    assert build("tum", tmp_path / "root", tmp_path / "out") == 1
    line = error_line(capsys)
    assert f"{seq / 'depth.txt'}: line 6: timestamp" in line and "is not after the previous one" in line


def test_out_of_order_sequence_is_skipped_beside_good_ones(tmp_path: Path) -> None:
    root = tmp_path / "root"
    write_tum(root / "good", 3)
    bad = write_tum(root / "bad", 3)
    entries = tum_entries(bad)
    write_tum_list(bad, "rgb.txt", [entries[1], entries[0], entries[2]])
    out = tmp_path / "out"
    assert build("tum", root, out) == 0
    assert [r["name"] for r in scene_records(out)] == ["good"]
    [entry] = skipped(out)
    assert entry["item"] == "bad" and f"{bad / 'rgb.txt'}: line 5" in entry["reason"]


@pytest.mark.parametrize("as_root", [False, True])
def test_video_that_cannot_be_opened_is_one_error_naming_it(
    as_root: bool, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fake = tmp_path / "root" / "x.mp4"
    fake.parent.mkdir()
    fake.write_text("not a video\n")
    assert build("video", fake if as_root else fake.parent, tmp_path / "out") == 1
    line = error_line(capsys)
    assert f"{fake}: cannot open as a video" in line


@pytest.mark.parametrize("source", ["tum", "7scenes", "scannet", "video"])
def test_root_without_a_sequence_of_the_source_is_one_error_naming_it(
    source: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write_frames(tmp_path / "root" / "walk", 3).parent
    assert build(source, root, tmp_path / "out") == 1
    line = error_line(capsys)
    assert f"{root}: no {source} sequence found" in line


def test_crop_larger_than_the_images_is_one_error_naming_the_sequence(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = write_root("7scenes", tmp_path / "root")
    assert build("7scenes", root, tmp_path / "out", "--crop", "300") == 1
    line = error_line(capsys)
    assert f"{root / 'walk'}: --crop 300: cannot crop 300 px per side from a 640×480 image" in line
    assert not (tmp_path / "out" / "manifest.json").exists()


@pytest.mark.parametrize(
    "option", [["--crop", "8"], ["--intrinsics", "500,500,320,240"], ["--field-of-view", "70"], ["--fps", "10"]]
)
def test_footage_options_are_refused_for_the_nyu_source(
    option: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "raw"
    root.mkdir()
    assert main(["build-shards", str(root), str(tmp_path / "out"), *option, "--no-progress"]) == 1
    line = error_line(capsys)
    assert option[0] in line and "for footage" in line


def test_nyu_source_is_the_default_and_builds_the_same_dataset(
    make_raw_root, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_raw_root({"bedroom_0001": ("nyu_0", 5)})
    default, named = tmp_path / "default", tmp_path / "named"
    assert main(["build-shards", str(root), str(default), *TINY]) == 0
    assert main(["build-shards", str(root), str(named), "--source", "nyu", *TINY]) == 0
    a, b = manifest(default), manifest(named)
    assert a["dataset_sha256"] == b["dataset_sha256"] and a["params_sha256"] == b["params_sha256"]
    assert "source" not in a["parameters"] and "camera" not in a["parameters"]  # as before footage sources
    with h5py.File(sorted((default / "shards").glob("*.h5"))[0]) as f:
        assert "scene_K" not in f
    assert a["totals"]["samples"] == 3


@pytest.mark.parametrize("source", ["7scenes", "video"])
def test_indoor_train_trains_on_footage_and_indoor_eval_scores_its_sequence_test_set(
    source: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The whole chain: footage shards → indoor-train → (with depth) a sequence test set → indoor-eval
    --baselines, the model and the constant scored on the same images."""
    root = write_root(source, tmp_path / "root")
    shards = tmp_path / "shards"
    assert build(source, root, shards, *(["--with-depth"] if source in DEPTH_SOURCES else [])) == 0
    run = tmp_path / "run"
    args = [str(shards), "--run", str(run), *TINY_TRAIN, "--batch-size", "1", "--max-steps", "1", "--no-progress"]
    assert train_main(args) == 0
    assert (run / "checkpoints" / "last.pt").is_file()
    if source not in DEPTH_SOURCES:
        return
    test_set = tmp_path / "test.h5"
    testset_args = ["build-testset", "sequence", "--source", source, str(root), str(test_set), "--every", "1"]
    assert main([*testset_args, "--no-progress"]) == 0
    out = tmp_path / "eval"
    assert eval_main([str(run), str(test_set), "--baselines", "--out", str(out), "--no-progress"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["counts"]["evaluated"] == 3 and set(metrics["constant"]) == set(metrics["means"])
    assert "protocol sequence" in capsys.readouterr().out
