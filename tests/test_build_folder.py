"""build-shards and merge never overwrite another dataset, never reuse a shard of changed raw input,
and say in one line why a folder cannot be written or is in use, make-demo's folder included."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from helpers.folders import read_only_folder
from helpers.shards import TINY_BUILD, TWO_SCENES, build
from indoordepth.cli.prep import main
from indoordepth.pipeline.build_folder import hold_folder
from indoordepth.pipeline.manifest import LOCK
from indoordepth.pipeline.rawio import list_scene, synchronise
from indoordepth.provenance import sha256_file

PARTS = [*TINY_BUILD, "--shard-frames", "5"]  # tiny_raw_root: one scene per shard, two shards


def one_line(capsys: pytest.CaptureFixture, prog: str) -> str:
    """The command's stderr, checked to be exactly one `<prog>: error:` line."""
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"{prog}: error: "), err
    return err.removeprefix(f"{prog}: error: ")


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under `folder` and its bytes, the lock of build-shards and merge aside."""
    return {
        p.relative_to(folder).as_posix(): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and p.relative_to(folder) != LOCK
    }


@pytest.fixture(scope="module")
def partitions(tmp_path_factory: pytest.TempPathFactory, tiny_raw_root: Path) -> tuple[Path, Path]:
    """Partitions 1/2 and 2/2 of tiny_raw_root (read only: merge them --into another folder)."""
    folders = tmp_path_factory.mktemp("parts") / "p1", tmp_path_factory.mktemp("parts") / "p2"
    for i, folder in enumerate(folders, start=1):
        assert main(["build-shards", str(tiny_raw_root), str(folder), *PARTS, "--partition", f"{i}/2"]) == 0
    return folders


def merge(partitions: tuple[Path, Path], *extra: str) -> int:
    return main(["merge", *map(str, partitions), *extra])


@pytest.fixture
def two_scene_root(make_raw_root):
    return make_raw_root(TWO_SCENES)


def used_rgb_frame(scene: Path, pair: int) -> Path:
    """The RGB file of the `pair`-th synchronised frame (with SMALL: 2, 4, 6 targets, 8 a source of the last)."""
    listing = list_scene(scene)
    return listing.rgb[synchronise(listing.depth, listing.rgb)[pair][1]].path


# ---------------------------------------------------------------- merge --into another dataset


@pytest.mark.slow
def test_merge_into_a_folder_holding_another_build_is_refused_and_leaves_it_as_it_was(
    partitions, tiny_raw_root, tmp_path, capsys
):
    other = tmp_path / "other"
    assert main(["build-shards", str(tiny_raw_root), str(other), *PARTS, "--max-lines", "10"]) == 0
    before = snapshot(other)
    capsys.readouterr()
    assert merge(partitions, "--into", str(other)) == 1
    err = one_line(capsys, "indoor-prep merge")
    assert err.startswith(
        f"{other}: its manifest.json describes another dataset (other parameters: "
        "lines.max_lines 10 (the partitions merged: 255))"
    ), err
    assert snapshot(other) == before


def test_merge_refuses_to_overwrite_a_shard_file_that_no_build_recorded(partitions, tmp_path, capsys):
    dest = tmp_path / "dest"
    (dest / "shards").mkdir(parents=True)
    (dest / "shards" / "train-00001.h5").write_bytes(b"mine")
    assert merge(partitions, "--into", str(dest)) == 1
    err = one_line(capsys, "indoor-prep merge")
    assert err == (
        f"{dest / 'shards' / 'train-00001.h5'}: a shard file that no build of this folder recorded "
        "(no .build/train-00001.json); refusing to overwrite it: merge into another folder"
    )
    assert snapshot(dest) == {"shards/train-00001.h5": b"mine"}


@pytest.mark.slow
def test_merge_into_a_new_folder_again_and_into_a_partition_folder_still_works(partitions, tmp_path):
    dest = tmp_path / "new" / "merged"
    assert merge(partitions, "--into", str(dest)) == 0
    assert merge(partitions, "--into", str(dest)) == 0  # the same merge again: its own files
    copies = [tmp_path / "p1", tmp_path / "p2"]
    for src, dst in zip(partitions, copies, strict=True):
        shutil.copytree(src, dst)
    assert merge(copies) == 0  # into the first partition folder
    merged = [json.loads((d / "manifest.json").read_text())["dataset_sha256"] for d in (dest, copies[0])]
    assert merged[0] == merged[1] and main(["verify", str(dest)]) == 0


# ---------------------------------------------------------------- stale shards of changed raw input


@pytest.mark.slow
def test_a_repaired_frame_is_rebuilt_and_its_samples_come_back(two_scene_root, tmp_path, capsys):
    frame = used_rgb_frame(two_scene_root / "bedroom_0001", 8)
    good = frame.read_bytes()
    frame.write_bytes(good[:1000])  # truncated
    out = tmp_path / "out"
    assert build(two_scene_root, out) == 0
    assert json.loads((out / "manifest.json").read_text())["totals"]["samples"] == 5
    frame.write_bytes(good)  # repaired
    capsys.readouterr()
    assert build(two_scene_root, out) == 0
    printed = capsys.readouterr().out
    assert (
        f"train-00000: rebuilding it, its raw input changed (bedroom_0001/{frame.name}: 1000 bytes when the "
        f"shard was built, {len(good)} now)"
    ) in printed
    assert "1 written, 0 reused" in printed
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["totals"]["samples"] == 6 and manifest["skipped"] == []
    assert build(two_scene_root, tmp_path / "fresh") == 0
    assert (
        manifest["dataset_sha256"] == json.loads((tmp_path / "fresh" / "manifest.json").read_text())["dataset_sha256"]
    )


@pytest.mark.slow
def test_with_hash_inputs_a_frame_changed_in_place_is_rebuilt_and_its_sha256_recorded(two_scene_root, tmp_path, capsys):
    out = tmp_path / "out"
    assert build(two_scene_root, out, "--hash-inputs") == 0
    frame = used_rgb_frame(two_scene_root / "living_room_0001", 2)
    data = bytearray(frame.read_bytes())
    data[-1] ^= 0xFF  # one pixel: the same size
    frame.write_bytes(bytes(data))
    capsys.readouterr()
    assert build(two_scene_root, out, "--hash-inputs") == 0
    printed = capsys.readouterr().out
    assert f"living_room_0001/{frame.name}: same size, another sha256" in printed and "1 written, 0 reused" in printed
    manifest = json.loads((out / "manifest.json").read_text())
    [entry] = [f for sh in manifest["shards"] for s in sh["scenes"] for f in s["files"] if f["name"] == frame.name]
    assert entry["sha256"] == sha256_file(frame)


@pytest.mark.slow
def test_unchanged_raw_input_is_still_reused_with_hash_inputs(two_scene_root, tmp_path, capsys):
    out = tmp_path / "out"
    assert build(two_scene_root, out, "--hash-inputs") == 0
    capsys.readouterr()
    assert build(two_scene_root, out, "--hash-inputs") == 0
    printed = capsys.readouterr().out
    assert "0 written, 1 reused" in printed and "rebuilding" not in printed


# ---------------------------------------------------------------- folders that cannot be written


def test_an_out_dir_whose_parent_is_a_file_is_one_line(tiny_raw_root, tmp_path, capsys):
    (tmp_path / "afile").write_text("mine")
    out = tmp_path / "afile" / "out"
    assert main(["build-shards", str(tiny_raw_root), str(out), *TINY_BUILD]) == 1
    assert one_line(capsys, "indoor-prep build-shards") == f"{out}: cannot write (Not a directory)"
    assert (tmp_path / "afile").read_text() == "mine"


def test_a_read_only_out_dir_is_one_line(tiny_raw_root, tmp_path, capsys, monkeypatch):
    out = read_only_folder(monkeypatch, tmp_path / "readonly")
    assert main(["build-shards", str(tiny_raw_root), str(out), *TINY_BUILD]) == 1
    assert one_line(capsys, "indoor-prep build-shards") == f"{out}: cannot write (Permission denied)"
    assert list(out.iterdir()) == []


@pytest.mark.slow
def test_make_demo_into_a_read_only_folder_is_one_line(tmp_path, capsys, monkeypatch):
    out = read_only_folder(monkeypatch, tmp_path / "readonly")
    assert main(["make-demo", str(out), "--scenes", "1", "--frames", "3", "--no-progress"]) == 1
    assert one_line(capsys, "indoor-prep make-demo") == f"{out / 'labeled'}: cannot write (Permission denied)"
    assert list(out.iterdir()) == []


def test_merge_into_a_read_only_folder_is_one_line(partitions, tmp_path, capsys, monkeypatch):
    into = read_only_folder(monkeypatch, tmp_path / "readonly")
    assert merge(partitions, "--into", str(into)) == 1
    assert one_line(capsys, "indoor-prep merge") == f"{into}: cannot write (Permission denied)"
    assert list(into.iterdir()) == []


def test_merge_into_a_file_is_one_line(partitions, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("mine")
    assert merge(partitions, "--into", str(afile)) == 1
    assert one_line(capsys, "indoor-prep merge") == f"{afile}: cannot write (Not a directory)"
    assert afile.read_text() == "mine"


# ---------------------------------------------------------------- a folder in use, other parameters


@pytest.mark.slow
def test_a_build_or_merge_into_a_folder_another_one_holds_names_the_holder_and_the_lock(
    partitions, tiny_raw_root, tmp_path, capsys
):
    out = tmp_path / "out"
    lock = out / LOCK
    with hold_folder(out, "build-shards"):
        assert main(["build-shards", str(tiny_raw_root), str(out), *TINY_BUILD]) == 1
        assert one_line(capsys, "indoor-prep build-shards") == (
            f"{out}: another build-shards (pid {os.getpid()}) holds this folder (lock {lock})"
        )
        assert merge(partitions, "--into", str(out)) == 1
        assert one_line(capsys, "indoor-prep merge") == (
            f"{out}: another build-shards (pid {os.getpid()}) holds this folder (lock {lock})"
        )
        assert not (out / "shards").exists()
    assert main(["build-shards", str(tiny_raw_root), str(out), *TINY_BUILD]) == 0  # released


@pytest.mark.slow
def test_a_build_into_another_datasets_folder_names_the_parameters_that_differ(two_scene_root, tmp_path, capsys):
    out = tmp_path / "out"
    assert build(two_scene_root, out) == 0
    capsys.readouterr()
    assert build(two_scene_root, out, "--stride", "1", "--max-lines", "10") == 1
    assert one_line(capsys, "indoor-prep build-shards") == (
        f"{out / 'manifest.json'} describes another dataset (other parameters: lines.max_lines 255 (this build: 10), "
        "sampling.stride 2 (this build: 1)); use another OUT_DIR"
    )
