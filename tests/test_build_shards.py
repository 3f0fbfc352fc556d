"""`indoor-prep build-shards` end to end on raw-format scenes written from real NYU frames."""

from __future__ import annotations

import json
import pickle
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from helpers.shards import SMALL, TWO_SCENES, build
from indoordepth.camera import TRAIN_K
from indoordepth.cli.prep import main
from indoordepth.pipeline import processing
from indoordepth.pipeline.lines import LineParams
from indoordepth.pipeline.manifest import ManifestError, verify
from indoordepth.pipeline.planes import SuperpixelParams
from indoordepth.pipeline.rawio import list_scene, synchronise
from indoordepth.pipeline.shards import ShardReader, content_sha256
from indoordepth.provenance import sha256_file

pytestmark = pytest.mark.slow


def shard_paths(out: Path) -> list[Path]:
    return sorted((out / "shards").glob("*.h5"))


@pytest.fixture
def two_scene_root(make_raw_root):
    return make_raw_root(TWO_SCENES)


def test_shards_follow_schema_1_with_the_planned_counts(two_scene_root, tmp_path):
    out = tmp_path / "out"
    assert build(two_scene_root, out, "--with-depth") == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["totals"]["scenes"] == 2 and manifest["totals"]["samples"] == 6
    assert manifest["totals"]["frames"] == 10 and manifest["skipped"] == []
    [path] = shard_paths(out)  # default --shard-frames holds both scenes in one shard
    with h5py.File(path) as f:
        assert f.attrs["schema_version"] == 1
        assert list(f.attrs["image_size"]) == [320, 256]
        np.testing.assert_allclose(f.attrs["K"], TRAIN_K)
        np.testing.assert_allclose(
            np.array(f.attrs["K"])[[0, 1, 0, 1], [0, 1, 2, 2]], [273.083, 296.840, 162.938, 135.849], atol=1e-3
        )
        assert f["frames"].shape == (10, 256, 320, 3) and f["frames"].dtype == np.uint8
        assert f["frames"].chunks == (1, 256, 320, 3)
        assert f["planes"].shape == (10, 256, 320) and f["planes"].dtype == np.uint16
        assert f["depth"].shape == (10, 256, 320) and f["depth"].dtype == np.float32
        assert f["samples"].dtype == np.int32
        offsets = f["line_offsets"][:]
        assert offsets.dtype == np.int64 and offsets[0] == 0 and offsets[-1] == f["lines"].shape[0]
        assert np.all(np.diff(offsets) >= 0)
        names = [n.decode() for n in f["frame_names"][:]]
        assert [n.decode() for n in f["scene_names"][:]] == ["bedroom_0001", "living_room_0001"]
        assert list(f["scene_offsets"][:]) == [0, 5, 10]
        samples = f["samples"][:]
        depth = f["depth"][:]
    # Targets are the synchronised frames 2, 4, 6 of each scene, sources 2 before and after.
    listing = list_scene(two_scene_root / "bedroom_0001")
    pairs = synchronise(listing.depth, listing.rgb)
    rgb_names = [f"bedroom_0001/{listing.rgb[r].path.name}" for _, r in pairs]
    assert [[names[i] for i in row] for row in samples[:3]] == [
        [rgb_names[t], rgb_names[t - 2], rgb_names[t + 2]] for t in (2, 4, 6)
    ]
    assert np.all(samples[3:] >= 5), "every index refers to the frames of its own scene"
    valid = depth[depth > 0]
    assert valid.min() >= 1.3 and valid.max() <= 6.8


def test_lines_and_planes_respect_the_thresholds(two_scene_root, tmp_path):
    out = tmp_path / "out"
    assert build(two_scene_root, out) == 0
    with h5py.File(shard_paths(out)[0]) as f:
        lines, offsets, planes = f["lines"][:], f["line_offsets"][:], f["planes"][:]
    # Thresholds are in 608×448 pixels; endpoints are stored at 320×256.
    crop_xy = lines.reshape(-1, 2, 2) * np.array([608 / 320, 448 / 256])
    lengths = np.linalg.norm(crop_xy[:, 1] - crop_xy[:, 0], axis=1)
    assert lengths.min() > LineParams().min_length - 1e-3
    assert np.all((lines[:, 0::2] >= 0) & (lines[:, 0::2] <= 319.5) & (lines[:, 1::2] >= 0) & (lines[:, 1::2] <= 255.5))
    per_frame = np.diff(offsets)
    assert per_frame.max() <= 255 and per_frame.min() > 0
    for k in range(len(per_frame)):  # longest first
        segs = crop_xy[offsets[k] : offsets[k + 1]]
        seg_len = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)
        assert np.all(np.diff(seg_len) <= 1e-3)
    min_area = SuperpixelParams().min_area
    for labels in planes:
        counts = np.bincount(labels.ravel())
        assert counts.size > 2, "a real frame has several planes"
        assert np.all(counts[1:] > min_area), "each kept plane is over the area threshold"
        assert 0.3 < 1 - counts[0] / labels.size < 0.95, "planes cover a plausible part of the frame"


def test_max_lines_keeps_the_longest(two_scene_root, tmp_path):
    all_out, few_out = tmp_path / "all", tmp_path / "few"
    assert build(two_scene_root, all_out) == 0 and build(two_scene_root, few_out, "--max-lines", "3") == 0
    with h5py.File(shard_paths(all_out)[0]) as a, h5py.File(shard_paths(few_out)[0]) as b:
        assert np.all(np.diff(b["line_offsets"][:]) <= 3)
        np.testing.assert_array_equal(b["lines"][:3], a["lines"][:3])


def test_checksums_do_not_depend_on_the_number_of_workers(two_scene_root, tmp_path):
    one, two = tmp_path / "w1", tmp_path / "w2"
    assert build(two_scene_root, one, "--shard-frames", "5") == 0
    assert main(["build-shards", str(two_scene_root), str(two), *SMALL, "--shard-frames", "5", "--workers", "2"]) == 0
    # The arrays, not the lzf bytes (h5py's lzf filter leaves its hash table uninitialised).
    assert [content_sha256(p) for p in shard_paths(one)] == [content_sha256(p) for p in shard_paths(two)]
    assert len(shard_paths(one)) == 2
    m1, m2 = (json.loads((d / "manifest.json").read_text()) for d in (one, two))
    assert m1["dataset_sha256"] == m2["dataset_sha256"]


def test_verify_catches_one_flipped_byte(two_scene_root, tmp_path, capsys):
    out = tmp_path / "out"
    assert build(two_scene_root, out) == 0
    assert main(["verify", str(out)]) == 0
    path = shard_paths(out)[0]
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    assert main(["verify", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and "sha256" in err[0]


def test_killed_build_leaves_no_partial_shard_and_resumes(two_scene_root, tmp_path, monkeypatch):
    reference = tmp_path / "reference"
    assert build(two_scene_root, reference, "--shard-frames", "5") == 0
    out = tmp_path / "out"
    real = processing.process_scene

    def die_on_second_scene(plan, *args, **kwargs):
        if plan.name == "living_room_0001":
            raise KeyboardInterrupt
        return real(plan, *args, **kwargs)

    monkeypatch.setattr(processing, "process_scene", die_on_second_scene)
    assert build(two_scene_root, out, "--shard-frames", "5") == 130
    assert [p.name for p in shard_paths(out)] == ["train-00000.h5"]
    assert not (out / "manifest.json").exists()
    with pytest.raises(ManifestError):
        verify(out)
    monkeypatch.setattr(processing, "process_scene", real)
    (out / "shards" / ".train-00001.h5.k9x2m1.tmp").write_bytes(b"half")  # what a kill -9 mid-write leaves
    assert build(two_scene_root, out, "--shard-frames", "5") == 0
    assert not list((out / "shards").glob("*.tmp"))
    assert [content_sha256(p) for p in shard_paths(out)] == [content_sha256(p) for p in shard_paths(reference)]


def test_rerun_reuses_verified_shards_and_rebuilds_damaged_ones(two_scene_root, tmp_path, capsys):
    out = tmp_path / "out"
    assert build(two_scene_root, out, "--shard-frames", "5") == 0
    first, second = shard_paths(out)
    good = sha256_file(second)
    second.write_bytes(b"damaged")
    capsys.readouterr()
    assert build(two_scene_root, out, "--shard-frames", "5") == 0
    assert "1 written, 1 reused" in capsys.readouterr().out
    assert sha256_file(second) == good
    assert main(["verify", str(out)]) == 0


def test_partitions_merge_into_the_single_build(make_raw_root, tmp_path):
    root = make_raw_root({**TWO_SCENES, "office_0001": ("nyu_0", 10)})
    full, a, b = tmp_path / "full", tmp_path / "a", tmp_path / "b"
    assert build(root, full, "--shard-frames", "5") == 0
    assert build(root, a, "--shard-frames", "5", "--partition", "1/2") == 0
    assert build(root, b, "--shard-frames", "5", "--partition", "2/2") == 0
    assert [p.name for p in shard_paths(a)] == ["train-00000.h5", "train-00002.h5"]
    assert [p.name for p in shard_paths(b)] == ["train-00001.h5"]
    assert main(["merge", str(a)]) == 1  # partition 2/2 missing
    assert main(["merge", str(a), str(b)]) == 0
    merged = json.loads((a / "manifest.json").read_text())
    reference = json.loads((full / "manifest.json").read_text())
    assert merged["dataset_sha256"] == reference["dataset_sha256"]
    assert merged["totals"] == reference["totals"]
    assert main(["verify", str(a)]) == 0


def test_part_folder_layout_and_scene_selection(make_raw_root, tmp_path):
    # kitchen_0004 holds NYUv2 test frames: excluded by default.
    root = make_raw_root(
        {"bedroom_0001": ("nyu_0", 10), "kitchen_0004": ("nyu_1", 10), "office_0002a": ("nyu_0", 10)}, parts=True
    )
    assert (root / "bedrooms_part1" / "bedroom_0001").is_dir()

    def scenes_of(out: Path) -> list[str]:
        return [s["name"] for sh in json.loads((out / "manifest.json").read_text())["shards"] for s in sh["scenes"]]

    assert build(root, tmp_path / "default") == 0
    assert scenes_of(tmp_path / "default") == ["bedroom_0001", "office_0002a"]
    assert build(root, tmp_path / "all", "--exclude-scenes", "none") == 0
    assert scenes_of(tmp_path / "all") == ["bedroom_0001", "kitchen_0004", "office_0002a"]
    chosen = tmp_path / "scenes.txt"
    chosen.write_text("# base names select their sub-captures\noffice_0002\n")
    assert build(root, tmp_path / "chosen", "--scenes", str(chosen)) == 0
    assert scenes_of(tmp_path / "chosen") == ["office_0002a"]


def test_reader_returns_one_sample_and_survives_pickling(two_scene_root, tmp_path):
    out = tmp_path / "out"
    assert build(two_scene_root, out, "--with-depth") == 0
    reader = ShardReader(shard_paths(out)[0])
    assert len(reader) == 6
    sample = reader.sample(4)
    clone = pickle.loads(pickle.dumps(reader))
    again = clone.sample(4)
    for a, b in ((sample.target, again.target), (sample.planes, again.planes), (sample.lines, again.lines)):
        np.testing.assert_array_equal(a, b)
    assert sample.target.shape == sample.source_before.shape == sample.source_after.shape == (256, 320, 3)
    assert sample.planes.shape == (256, 320) and sample.lines.shape[1] == 4
    assert sample.depth.shape == (256, 320)
    np.testing.assert_allclose(sample.K, TRAIN_K)
    assert sample.target_name.startswith("living_room_0001/r-")
    with pytest.raises(IndexError):
        reader.sample(6)


# ---------------------------------------------------------------- bad input


def corrupt(path: Path, kind: str) -> None:
    if kind == "truncated":
        path.write_bytes(path.read_bytes()[:1000])
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "magic":
        path.write_bytes(b"P3" + path.read_bytes()[2:])
    elif kind == "huge":
        data = path.read_bytes()
        path.write_bytes(b"P6 99999999 99999999 255\n" + data[data.index(b"255\n") + 4 :])
    elif kind == "size":
        path.write_bytes(b"P6 320 240 255\n" + bytes(320 * 240 * 3))
    elif kind == "unreadable":
        path.unlink()
        path.mkdir()  # a folder where a file should be: open() fails even as root


@pytest.mark.parametrize(
    "kind, reason, samples_left",
    [
        ("truncated", "truncated", 5),
        ("empty", "empty", 5),
        ("magic", "magic", 5),
        ("huge", "8192", 5),
        ("size", "expected 640x480", 5),
        ("unreadable", "cannot read", 6),  # found while listing: the frame leaves the synchronised sequence
    ],
)
def test_bad_frame_is_skipped_and_named_or_stops_a_strict_build(
    two_scene_root, tmp_path, capsys, kind, reason, samples_left
):
    scene = two_scene_root / "bedroom_0001"
    listing = list_scene(scene)
    target = listing.rgb[synchronise(listing.depth, listing.rgb)[8][1]].path  # a source of the last sample only
    corrupt(target, kind)
    out = tmp_path / "out"
    assert build(two_scene_root, out) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    items = {s["item"]: s["reason"] for s in manifest["skipped"]}
    assert reason in items[f"bedroom_0001/{target.name}"].lower()
    assert manifest["totals"]["samples"] == samples_left, "only the sample using that frame is dropped"
    assert target.name in capsys.readouterr().out
    assert build(two_scene_root, tmp_path / "strict", "--strict") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and target.name in err[0]
    assert not (tmp_path / "strict" / "manifest.json").exists()


def test_bad_scene_names_and_short_scenes_are_recorded(make_raw_root, tmp_path, capsys):
    root = make_raw_root({**TWO_SCENES, "study_0001": ("nyu_0", 4)})
    scene = root / "bedroom_0001"
    rgb = sorted(scene.glob("r-*.ppm"))
    shutil.copy(rgb[0], scene / "r-12x4.5-77.ppm")  # unparsable timestamp
    t = rgb[1].name.split("-")[1]
    shutil.copy(rgb[1], scene / f"r-{t}-999.ppm")  # duplicate timestamp
    out = tmp_path / "out"
    assert build(root, out) == 0
    items = {s["item"]: s["reason"] for s in json.loads((out / "manifest.json").read_text())["skipped"]}
    assert "unparsable" in items["bedroom_0001/r-12x4.5-77.ppm"]
    assert any("duplicate timestamp" in r for i, r in items.items() if i.startswith("bedroom_0001/r-"))
    assert "too few frames" in items["study_0001"]
    assert build(root, tmp_path / "strict", "--strict") == 1
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_missing_root_and_foreign_out_dir_are_refused_before_any_work(two_scene_root, tmp_path, capsys):
    assert build(tmp_path / "nowhere", tmp_path / "out") == 1
    assert "nowhere" in capsys.readouterr().err
    out = tmp_path / "out"
    assert build(two_scene_root, out) == 0
    before = sorted(p.name for p in (out / "shards").iterdir())
    capsys.readouterr()
    assert build(two_scene_root, out, "--stride", "1") == 1  # other parameters
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "another dataset" in err[0]
    assert sorted(p.name for p in (out / "shards").iterdir()) == before
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "manifest.json").write_text('{"format": "something-else"}')
    assert build(two_scene_root, foreign) == 1
    assert "another dataset" in capsys.readouterr().err


def test_every_option_is_described_with_its_default(capsys):
    for command in ([], ["build-shards"], ["verify"], ["merge"]):
        with pytest.raises(SystemExit) as exit_:
            main([*command, "--help"])
        assert exit_.value.code == 0
    help_text = capsys.readouterr().out
    for option in (
        "--scenes",
        "--exclude-scenes",
        "--stride",
        "--source-offset",
        "--with-depth",
        "--compression",
        "--shard-frames",
        "--superpixel-resolution",
        "--max-lines",
        "--workers",
        "--partition",
        "--hash-inputs",
        "--strict",
        "--into",
    ):
        assert option in help_text
    assert "(default: 5)" in help_text and "(default: 10)" in help_text and "(default: lzf)" in help_text


def test_hash_inputs_records_the_checksum_of_every_raw_file_used(two_scene_root, tmp_path):
    out = tmp_path / "out"
    assert build(two_scene_root, out, "--hash-inputs", "--with-depth") == 0
    manifest = json.loads((out / "manifest.json").read_text())
    scenes = [s for sh in manifest["shards"] for s in sh["scenes"]]
    files = [(s["path"], f) for s in scenes for f in s["files"]]
    assert len(files) == 2 * manifest["totals"]["frames"]  # an RGB and a depth file per frame
    for scene_path, entry in files:
        raw = two_scene_root / scene_path / entry["name"]
        assert entry["size"] == raw.stat().st_size and entry["sha256"] == sha256_file(raw)
