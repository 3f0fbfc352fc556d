"""indoor-prep says what happened and what to do: scenes without a sample, a folder being built, scene lists
with a byte-order mark or names that match nothing, an OUT_DIR inside RAW_ROOT, too short a demo, SIGTERM."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from helpers.processes import start_two_worker_build
from helpers.shards import TINY_BUILD
from indoordepth.cli.prep import main as prep_cli
from indoordepth.pipeline.build_folder import hold_folder


def one_line(capsys: pytest.CaptureFixture, prog: str = "indoor-prep build-shards") -> str:
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"{prog}: error: "), err
    return err.removeprefix(f"{prog}: error: ")


def test_scenes_too_short_for_the_defaults_are_refused_naming_the_reason_and_the_remedy(
    tiny_raw_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert prep_cli(["build-shards", str(tiny_raw_root), str(tmp_path / "out"), "--no-progress", "--workers", "1"]) == 1
    assert one_line(capsys) == (
        f"{tiny_raw_root}: none of the 2 selected scenes gives a sample (2 scene(s): too few frames: 12 synchronised, "
        "a sample needs 21 (2 × --source-offset 10 + 1)); with --stride 5 --source-offset 10 a scene needs 21 frames: "
        "for short scenes give a smaller --source-offset (and --stride), e.g. --stride 1 --source-offset 1 (3 frames "
        "a scene)"
    )
    assert not (tmp_path / "out").exists()


def test_scenes_without_rgb_frames_are_refused_saying_what_a_scene_folder_holds(
    tiny_raw_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    root = tmp_path / "raw"
    shutil.copytree(tiny_raw_root, root)
    for rgb in root.glob("*/r-*.ppm"):
        rgb.unlink()
    assert prep_cli(["build-shards", str(root), str(tmp_path / "out"), *TINY_BUILD]) == 1
    assert one_line(capsys) == (
        f"{root}: none of the 2 selected scenes gives a sample (2 scene(s): no RGB (r-*.ppm) "
        "frames); each scene folder needs both r-*.ppm and d-*.pgm frames: is RAW_ROOT the raw "
        "NYUv2 download?"
    )


def test_verify_of_a_folder_that_a_build_is_writing_names_the_build(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "out"
    with hold_folder(out, "build-shards"):  # a build-shards before its manifest
        assert prep_cli(["verify", str(out)]) == 1
        pid = (out / ".build" / "lock").read_text()
        assert one_line(capsys, "indoor-prep verify") == (
            f"{out / 'manifest.json'}: no manifest yet: a build is running: {pid}; wait for it to end"
        )
    assert pid.startswith("build-shards (pid ")


def test_verify_of_a_build_that_did_not_finish_says_to_run_it_again(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "out"
    shutil.copytree(tiny_shards, out)
    (out / "manifest.json").unlink()  # killed after its shards, before the manifest
    assert prep_cli(["verify", str(out)]) == 1
    assert one_line(capsys, "indoor-prep verify") == (
        f"{out / 'manifest.json'}: no manifest: the build of {out} did not finish (interrupted?); run the same "
        "build-shards command again, which reuses the shards it finished"
    )


@pytest.mark.slow
def test_a_scene_list_with_a_byte_order_mark_keeps_its_first_scene(
    tiny_raw_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    listing = tmp_path / "scenes.txt"
    listing.write_text("scene_0000\nscene_0001\n", encoding="utf-8-sig")  # as Notepad saves UTF-8
    assert listing.read_bytes().startswith(b"\xef\xbb\xbf")
    out = tmp_path / "out"
    assert prep_cli(["build-shards", str(tiny_raw_root), str(out), "--scenes", str(listing), *TINY_BUILD]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["totals"]["scenes"] == 2 and manifest["excluded"] == []
    assert "warning" not in capsys.readouterr().out


def test_a_listed_scene_that_matches_no_scene_folder_is_named(
    tiny_raw_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    listing = tmp_path / "scenes.txt"
    listing.write_text("scene_0000\nscene_000l\n")  # a typo
    assert (
        prep_cli(["build-shards", str(tiny_raw_root), str(tmp_path / "out"), "--scenes", str(listing), *TINY_BUILD])
        == 0
    )
    assert (
        f"warning: 1 of the 2 scene(s) that --scenes names match no scene folder under {tiny_raw_root} (misspelt, "
        "or not unpacked?): scene_000l"
    ) in capsys.readouterr().out


@pytest.mark.parametrize("inside", ["out", "."])
def test_an_out_dir_inside_raw_root_is_refused(
    tiny_raw_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture, inside: str
) -> None:
    root = tmp_path / "raw"
    shutil.copytree(tiny_raw_root, root)
    out = root / inside
    assert prep_cli(["build-shards", str(root), str(out), *TINY_BUILD]) == 1
    assert one_line(capsys) == (
        f"{out}: OUT_DIR is inside RAW_ROOT {root}: its shards would be read as raw input; use "
        "an OUT_DIR outside RAW_ROOT"
    )
    assert sorted(p.name for p in root.iterdir()) == ["scene_0000", "scene_0001"]


@pytest.mark.parametrize("frames", ["1", "2"])
def test_make_demo_with_too_few_frames_for_any_sample_is_a_usage_error(
    tmp_path: Path, capsys: pytest.CaptureFixture, frames: str
) -> None:
    assert (
        prep_cli(
            [
                "make-demo",
                str(tmp_path / "world"),
                "--frames",
                frames,
                "--scenes",
                "1",
                "--test-scenes",
                "1",
                "--test-frames",
                "1",
                "--no-progress",
            ]
        )
        == 1
    )
    assert one_line(capsys, "indoor-prep") == (
        f"argument --frames: must be >= 3, got {frames}: a sample is a frame with 1 on each side, so fewer frames "
        "never give one (see indoor-prep make-demo --help)"
    )
    assert not (tmp_path / "world").exists()


@pytest.mark.slow
def test_sigterm_stops_a_build_as_ctrl_c_does(raw_depth: np.ndarray, tmp_path: Path) -> None:
    build, _ = start_two_worker_build(raw_depth, tmp_path, subprocess.PIPE)
    try:
        build.send_signal(signal.SIGTERM)
        err = build.communicate(timeout=120)[1]
    finally:
        if build.poll() is None:
            build.kill()
    assert build.returncode == 130
    assert err == "indoor-prep build-shards: interrupted; run the same command again to resume\n"  # no leaked semlocks
