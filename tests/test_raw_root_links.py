"""Symbolic links in a raw NYU root (`indoor-prep build-shards`): a folder reached twice is one scene, built
once with a warning naming the link; a link loop is one line naming the link."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

from helpers.shards import TINY_BUILD
from indoordepth.cli.prep import main as prep

ONE_SAMPLE = ["--stride", "1", "--source-offset", "1", "--no-progress", "--workers", "1"]


def build(root: Path, out: Path, *options: str) -> dict:
    assert prep(["build-shards", str(root), str(out), *options]) == 0
    return json.loads((out / "manifest.json").read_text())


def alias_warning(alias: Path, kept: Path) -> str:
    return f"warning: {alias}: the same folder as {kept} (a symbolic link), built once as scene {kept.name}\n"


@pytest.mark.slow
def test_a_symlinked_scene_folder_is_built_once_with_a_warning_and_the_same_dataset(
    tiny_raw_root: Path, tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = tmp_path / "raw"  # a root assembled from links, and one more link to one of its scenes
    root.mkdir()
    for scene in ("scene_0000", "scene_0001"):
        (root / scene).symlink_to(tiny_raw_root / scene)
    (root / "scene_dup").symlink_to("scene_0000")
    capsys.readouterr()
    manifest = build(root, tmp_path / "out", *TINY_BUILD)
    assert alias_warning(root / "scene_dup", root / "scene_0000") in capsys.readouterr().out
    assert manifest["totals"]["scenes"] == 2
    assert manifest["dataset_sha256"] == json.loads((tiny_shards / "manifest.json").read_text())["dataset_sha256"]


def test_a_link_to_a_part_folder_or_to_a_scene_in_one_keeps_the_scene_where_it_is(
    make_raw_root: Callable[..., Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_raw_root({"bedroom_0001": ("nyu_0", 3)}, parts=True)
    scene = root / "bedrooms_part1" / "bedroom_0001"
    (root / "bedrooms_copy").symlink_to("bedrooms_part1")  # the same scene name in two "parts"
    (root / "a_bedroom").symlink_to(scene.relative_to(root))
    (root / "up").symlink_to(".")  # a link back to the root: a part folder holding its folders again
    manifest = build(root, tmp_path / "out", *ONE_SAMPLE)
    out = capsys.readouterr().out
    for alias in (
        root / "a_bedroom",
        root / "bedrooms_copy" / "bedroom_0001",
        root / "up" / "a_bedroom",
    ):
        assert alias_warning(alias, scene) in out
    assert manifest["totals"]["scenes"] == 1 and manifest["skipped"] == []
    assert [s["path"] for sh in manifest["shards"] for s in sh["scenes"]] == ["bedrooms_part1/bedroom_0001"]


@pytest.mark.parametrize("where", ["root", "part"])
def test_a_symbolic_link_loop_in_the_raw_root_is_one_line_naming_the_link(
    where: str, make_raw_root: Callable[..., Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_raw_root({"bedroom_0001": ("nyu_0", 3)})
    if where == "root":
        link = root / "loop"
        link.symlink_to("loop")
    else:
        (root / "part").mkdir()
        link = root / "part" / "a"
        link.symlink_to("b")
        (root / "part" / "b").symlink_to("a")
    capsys.readouterr()
    assert prep(["build-shards", str(root), str(tmp_path / "out"), *ONE_SAMPLE]) == 1
    assert capsys.readouterr().err == (
        f"indoor-prep build-shards: error: {link}: a symbolic link loop (too many levels of symbolic links); "
        "remove or fix the link\n"
    )


def test_a_frame_that_is_a_link_loop_is_skipped_or_with_strict_one_line(
    make_raw_root: Callable[..., Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = make_raw_root({"bedroom_0001": ("nyu_0", 3)})
    frame = root / "bedroom_0001" / "r-1294851000.500000-99.ppm"
    frame.symlink_to(frame.name)
    reason = "cannot read: a symbolic link loop (too many levels of symbolic links); remove or fix the link"
    manifest = build(root, tmp_path / "out", *ONE_SAMPLE)
    assert {"item": f"bedroom_0001/{frame.name}", "reason": reason} in manifest["skipped"]
    capsys.readouterr()
    assert prep(["build-shards", str(root), str(tmp_path / "strict"), *ONE_SAMPLE, "--strict"]) == 1
    assert capsys.readouterr().err == f"indoor-prep build-shards: error: {frame}: {reason}\n"


def test_a_link_to_a_held_out_test_scene_under_another_name_is_not_built(
    make_raw_root: Callable[..., Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # kitchen_0004 holds NYUv2 test images: excluded by default, and so through any link to it.
    root = make_raw_root({"kitchen_0004": ("nyu_0", 3), "bedroom_0001": ("nyu_1", 3)})
    (root / "my_kitchen").symlink_to("kitchen_0004")
    manifest = build(root, tmp_path / "out", *ONE_SAMPLE)
    assert alias_warning(root / "my_kitchen", root / "kitchen_0004") in capsys.readouterr().out
    assert [s["name"] for sh in manifest["shards"] for s in sh["scenes"]] == ["bedroom_0001"]
    assert [e["scene"] for e in manifest["excluded"]] == ["kitchen_0004"]


def test_an_empty_scene_folder_reached_through_a_link_is_recorded_once(
    make_raw_root: Callable[..., Path], tmp_path: Path
) -> None:
    root = make_raw_root({"bedroom_0001": ("nyu_0", 3)})
    (root / "office_0001").mkdir()  # not unpacked
    (root / "office_link").symlink_to("office_0001")
    manifest = build(root, tmp_path / "out", *ONE_SAMPLE)
    assert manifest["skipped"] == [{"item": "office_0001", "reason": "empty scene folder: no r-*.ppm or d-*.pgm file"}]


def test_a_hidden_link_loop_is_ignored_as_every_hidden_entry(
    make_raw_root: Callable[..., Path], tmp_path: Path
) -> None:
    root = make_raw_root({"bedroom_0001": ("nyu_0", 3)})
    (root / ".cache").symlink_to(".cache")
    assert build(root, tmp_path / "out", *ONE_SAMPLE)["totals"]["scenes"] == 1
