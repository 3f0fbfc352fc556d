"""What build-shards records and prints: excluded scenes and why, frames lost to missing depth, empty folders,
bad PGMs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from indoordepth.cli.prep import main
from indoordepth.pipeline.rawio import list_scene, synchronise

pytestmark = pytest.mark.slow

SMALL = ["--stride", "2", "--source-offset", "2", "--no-progress", "--workers", "1"]


def build(root: Path, out: Path, *extra: str) -> dict:
    assert main(["build-shards", str(root), str(out), *SMALL, *extra]) == 0
    return json.loads((out / "manifest.json").read_text())


def test_excluded_scenes_are_listed_with_their_reason_and_counted(
    make_raw_root, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    # kitchen_0004 holds NYUv2 test frames: excluded by default.
    root = make_raw_root({"bedroom_0001": ("nyu_0", 10), "kitchen_0004": ("nyu_1", 10), "office_0001": ("nyu_0", 10)})
    manifest = build(root, tmp_path / "default")
    assert manifest["excluded"] == [
        {"scene": "kitchen_0004", "reason": "held out: in the 654 test list (nyu_test_654_raw_rgb.txt)"}
    ]
    assert [s["name"] for sh in manifest["shards"] for s in sh["scenes"]] == ["bedroom_0001", "office_0001"]
    assert (
        "excluded 1 scene(s) (listed in the manifest): 1 held out: in the 654 test list (nyu_test_654_raw_rgb.txt)"
    ) in capsys.readouterr().out
    chosen = tmp_path / "bedrooms.txt"
    chosen.write_text("bedroom_0001\n")
    manifest = build(root, tmp_path / "chosen", "--scenes", str(chosen))
    assert manifest["excluded"] == [
        {"scene": "kitchen_0004", "reason": f"not in --scenes {chosen}"},
        {"scene": "office_0001", "reason": f"not in --scenes {chosen}"},
    ]
    assert f"excluded 2 scene(s) (listed in the manifest): 2 not in --scenes {chosen}" in capsys.readouterr().out
    assert build(root, tmp_path / "all", "--exclude-scenes", "none")["excluded"] == []


def test_frames_without_depth_and_empty_scene_folders_are_recorded_under_skipped(
    make_raw_root, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    root = make_raw_root({"bedroom_0001": ("nyu_0", 10), "living_room_0001": ("nyu_1", 10)})
    listing = list_scene(root / "bedroom_0001")
    listing.depth[5].path.unlink()  # one depth frame missing from the download
    (root / "bedroom_0002").mkdir()  # a scene folder whose files were not unpacked
    (root / "bedroom_0009").mkdir()
    (root / "bedroom_0009" / "INDEX.txt").write_text("r-1.0-1.ppm\n")
    manifest = build(root, tmp_path / "out")
    skipped = {item["item"]: item["reason"] for item in manifest["skipped"]}
    assert skipped == {
        "bedroom_0001": "1 of 10 RGB frames have no depth frame (missing d-*.pgm?) and are not used; samples are "
        "taken over the 9 synchronised frames",
        "bedroom_0002": "empty scene folder: no r-*.ppm or d-*.pgm file",
        "bedroom_0009": "empty scene folder: no r-*.ppm or d-*.pgm file",
    }
    printed = capsys.readouterr().out
    assert "skipped 3 item(s)" in printed and "bedroom_0002: empty scene folder" in printed
    assert manifest["totals"]["skipped"] == 3


def test_a_corrupt_pgm_is_reported_and_drops_the_same_samples_with_or_without_depth(
    make_raw_root, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    root = make_raw_root({"bedroom_0001": ("nyu_0", 10), "living_room_0001": ("nyu_1", 10)})
    listing = list_scene(root / "bedroom_0001")
    pgm = listing.depth[synchronise(listing.depth, listing.rgb)[8][0]].path  # of a source of the last sample only
    pgm.write_bytes(pgm.read_bytes()[:5000])
    without, with_depth = build(root, tmp_path / "rgb_only"), build(root, tmp_path / "with_depth", "--with-depth")
    for manifest in (without, with_depth):
        assert manifest["skipped"] == [
            {"item": f"bedroom_0001/{pgm.name}", "reason": "truncated payload: 4983 of 614400 bytes"},
            {"item": "bedroom_0001", "reason": "1 of 3 samples dropped: a frame they use is unreadable"},
        ]
        assert manifest["totals"]["samples"] == 5
    assert pgm.name in capsys.readouterr().out
    assert main(["build-shards", str(root), str(tmp_path / "strict"), *SMALL, "--strict"]) == 1
    assert (
        capsys.readouterr().err.strip()
        == f"indoor-prep build-shards: error: {pgm}: truncated payload: 4983 of 614400 bytes"
    )
