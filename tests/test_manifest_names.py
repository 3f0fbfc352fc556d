"""A manifest names its shards `shards/NAME.h5` inside its own folder, in the fields build-shards writes:
merge, verify, preview and the loader refuse anything else in one line, and never read or write outside
the folders given. One training takes each dataset once; preview --out replaces only its own pictures."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from helpers.shards import TINY_BUILD
from indoordepth.cli.prep import main as prep_cli
from indoordepth.cli.train import main as train_cli
from indoordepth.pipeline import merge as merge_module
from indoordepth.pipeline.manifest import dataset_digest

SHARD = "shards/train-00000.h5"
TRAIN = ["--max-steps", "1", "--image-size", "64x64", "--batch-size", "2", "--device", "cpu", "--no-progress"]
Edit = Callable[[dict[str, Any]], None]


def one_line(capsys: pytest.CaptureFixture, prog: str) -> str:
    """The command's stderr, checked to be exactly one `<prog>: error:` line."""
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith(f"{prog}: error: "), err
    return err.removeprefix(f"{prog}: error: ")


def read_manifest(folder: Path) -> dict[str, Any]:
    return json.loads((folder / "manifest.json").read_text())


def edited(source: Path, folder: Path, edit: Edit) -> Path:
    """A copy of shard folder `source` at `folder`, its manifest changed by `edit`."""
    shutil.copytree(source, folder)
    manifest = read_manifest(folder)
    edit(manifest)
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


def shard_file(name: str) -> Edit:
    def edit(manifest: dict[str, Any]) -> None:
        manifest["shards"][0]["file"] = name

    return edit


def folder_tree(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture(scope="module")
def partitions(tiny_raw_root: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Partitions 1/2 and 2/2 of the tiny root, one shard each (train-00000.h5, train-00001.h5; read only)."""
    base = tmp_path_factory.mktemp("partitions")
    for i in (1, 2):
        build = ["build-shards", str(tiny_raw_root), str(base / f"p{i}"), *TINY_BUILD, "--shard-frames", "5"]
        assert prep_cli([*build, "--partition", f"{i}/2"]) == 0
    return base / "p1", base / "p2"


def test_merge_of_a_partition_whose_manifest_names_a_shard_outside_its_folder_is_refused(
    partitions: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """The issue's case: p1's manifest lists ../p2/shards/train-00001.h5; merge linked it outside --into."""
    p1 = edited(partitions[0], tmp_path / "p1", shard_file("../p2/shards/train-00001.h5"))
    p2 = tmp_path / "p2"
    shutil.copytree(partitions[1], p2)
    before = folder_tree(tmp_path)
    into = tmp_path / "nested" / "merged"
    assert prep_cli(["merge", str(p1), str(p2), "--into", str(into)]) == 1
    err = one_line(capsys, "indoor-prep merge")
    assert err.startswith(f'{p1 / "manifest.json"}: shard file "../p2/shards/train-00001.h5" is not a plain file')
    assert folder_tree(tmp_path) == before  # nothing created, in --into or beside it


OUTSIDE_NAMES = {
    "parent": "../shards/train-00000.h5",
    "absolute": "/etc/passwd.h5",
    "up and back": "shards/../shards/train-00000.h5",
    "another folder": "elsewhere/train-00000.h5",
    "the folder itself": "shards",
    "empty": "",
    "not .h5": "shards/train-00000.txt",
    "a backslash": "shards\\..\\train-00000.h5",
    "a NUL byte": "shards/train-00000.h5\x00.txt",
    "a dot": "shards/.",
}


@pytest.mark.parametrize("command", ["verify", "preview"])
@pytest.mark.parametrize("case", OUTSIDE_NAMES)
def test_a_shard_file_name_that_is_not_a_plain_name_in_shards_is_refused(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, command: str, case: str
) -> None:
    name = OUTSIDE_NAMES[case]
    folder = edited(tiny_shards, tmp_path / "shards", shard_file(name))
    extra = ["--out", str(tmp_path / "p.png")] if command == "preview" else []
    assert prep_cli([command, str(folder), *extra]) == 1
    err = one_line(capsys, f"indoor-prep {command}")
    assert err == (
        f"{folder / 'manifest.json'}: shard file {json.dumps(name)} is not a plain file name in shards/ "
        f"(shards/NAME.h5 inside {folder}); refusing to read or write outside the folder"
    )


def test_a_shard_file_name_outside_the_folder_is_refused_by_the_unverified_loader(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    folder = edited(tiny_shards, tmp_path / "shards", shard_file(f"../{tiny_shards.name}/{SHARD}"))
    assert train_cli([str(folder), "--run", str(tmp_path / "run"), "--no-verify-shards", *TRAIN]) == 1
    assert "is not a plain file name in shards/" in one_line(capsys, "indoor-train")


@pytest.mark.parametrize("link", ["the shard file", "shards/"])
def test_a_symlink_out_of_the_shard_folder_is_refused_by_verify(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, link: str
) -> None:
    folder, outside = tmp_path / "shards", tmp_path / "outside"
    shutil.copytree(tiny_shards, folder)
    if link == "shards/":
        (folder / "shards").rename(outside)
        (folder / "shards").symlink_to(outside)
    else:
        outside.mkdir()
        (folder / SHARD).rename(outside / "train-00000.h5")
        (folder / SHARD).symlink_to(outside / "train-00000.h5")
    assert prep_cli(["verify", str(folder)]) == 1
    assert one_line(capsys, "indoor-prep verify").startswith(
        f"{folder / SHARD}: a symlink out of {folder} (to {outside / 'train-00000.h5'})"
    )


def test_a_symlink_loop_in_place_of_the_shard_is_one_line(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    folder = tmp_path / "shards"
    shutil.copytree(tiny_shards, folder)
    (folder / SHARD).unlink()
    (folder / SHARD).symlink_to(folder / SHARD)
    assert prep_cli(["verify", str(folder)]) == 1
    assert one_line(capsys, "indoor-prep verify").startswith(f"{folder / SHARD}: ")


def pop(key: str, shard: bool = True) -> Edit:
    def edit(manifest: dict[str, Any]) -> None:
        (manifest["shards"][0] if shard else manifest).pop(key)

    return edit


def put(key: str, value: Any, shard: bool = True) -> Edit:
    def edit(manifest: dict[str, Any]) -> None:
        (manifest["shards"][0] if shard else manifest)[key] = value

    return edit


def twice(manifest: dict[str, Any]) -> None:
    manifest["shards"].append(dict(manifest["shards"][0]))


MALFORMED: dict[str, tuple[Edit, str]] = {
    "no file": (pop("file"), "malformed manifest: shards[0].file is missing or not a string"),
    "a number as file": (put("file", 3), "malformed manifest: shards[0].file is missing or not a string"),
    "no bytes": (pop("bytes"), "malformed manifest: shards[0].bytes is missing or not an integer"),
    "bytes in words": (put("bytes", "12"), "malformed manifest: shards[0].bytes is missing or not an integer"),
    "no scenes": (pop("scenes"), "malformed manifest: shards[0].scenes is missing or not a list of scenes"),
    "shards null": (put("shards", None, shard=False), "malformed manifest: 'shards' is not a list"),
    "a shard in words": (put("shards", ["x"], shard=False), "malformed manifest: shards[0] is not an object"),
    "no totals": (pop("totals", shard=False), "malformed manifest: 'totals' is missing or not an object"),
    "no skipped": (pop("skipped", shard=False), "malformed manifest: 'skipped' is missing or not a list"),
    "no plan": (pop("plan", shard=False), "malformed manifest: 'plan' is missing or has no sha256"),
    "the same shard twice": (twice, "shard file shards/train-00000.h5 is listed twice"),
}


@pytest.mark.parametrize("command", ["verify", "preview"])
@pytest.mark.parametrize("case", MALFORMED)
def test_a_manifest_with_a_field_missing_or_of_the_wrong_type_is_one_line(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, command: str, case: str
) -> None:
    edit, words = MALFORMED[case]
    folder = edited(tiny_shards, tmp_path / "shards", edit)
    extra = ["--out", str(tmp_path / "p.png")] if command == "preview" else []
    assert prep_cli([command, str(folder), *extra]) == 1
    assert one_line(capsys, f"indoor-prep {command}").startswith(f"{folder / 'manifest.json'}: {words}")
    assert not (tmp_path / "p.png").exists()


def test_merge_of_two_partitions_that_list_the_same_shard_file_is_refused(
    partitions: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    p1, p2 = tmp_path / "p1", tmp_path / "p2"
    shutil.copytree(partitions[0], p1)
    shutil.copytree(partitions[1], p2)
    (p2 / "shards" / "train-00001.h5").rename(p2 / SHARD)  # p2's shard under p1's shard's name
    manifest = read_manifest(p2)
    manifest["shards"][0]["file"] = SHARD
    manifest["dataset_sha256"] = dataset_digest(manifest["shards"])
    (p2 / "manifest.json").write_text(json.dumps(manifest))
    assert prep_cli(["verify", str(p2)]) == 0
    capsys.readouterr()
    assert prep_cli(["merge", str(p1), str(p2), "--into", str(tmp_path / "merged")]) == 1
    assert one_line(capsys, "indoor-prep merge") == (
        f"{p2 / 'manifest.json'}: lists {SHARD}, as {p1 / 'manifest.json'} does: the partitions would overwrite "
        "each other's shard"
    )
    assert not (tmp_path / "merged").exists()


@pytest.mark.parametrize("record", ["a symlink out of the folder", "another shard's record"])
def test_merge_refuses_a_build_record_that_is_not_the_shards_own(
    partitions: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture, record: str
) -> None:
    p1, p2 = tmp_path / "p1", tmp_path / "p2"
    shutil.copytree(partitions[0], p1)
    shutil.copytree(partitions[1], p2)
    path = p2 / ".build" / "train-00001.json"
    secret = tmp_path / "secret.json"
    if record == "a symlink out of the folder":
        secret.write_text('{"password": "x"}')
        path.unlink()
        path.symlink_to(secret)
    else:
        shutil.copy(p1 / ".build" / "train-00000.json", path)
    into = tmp_path / "merged"
    assert prep_cli(["merge", str(p1), str(p2), "--into", str(into)]) == 1
    assert one_line(capsys, "indoor-prep merge").startswith(f"{path}: ")
    assert not (into / "shards").exists() and not (into / ".build" / "train-00001.json").exists()


def test_a_merge_interrupted_after_its_first_write_runs_again(
    partitions: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    """A kill between a shard's link and its build record left a shard file no build recorded: the same
    merge then refused to run. The record goes first, so a kill anywhere leaves a merge that runs again."""
    p1, p2 = tmp_path / "p1", tmp_path / "p2"
    shutil.copytree(partitions[0], p1)
    shutil.copytree(partitions[1], p2)
    into = tmp_path / "merged"
    writes = 0
    real_link, real_write = merge_module._link_or_copy, merge_module.atomic_write_bytes

    def interrupted(real: Callable[[Path, Any], None]) -> Callable[[Path, Any], None]:
        def write(path: Path, data: Any) -> None:
            nonlocal writes
            writes += 1
            if writes == 2:
                raise KeyboardInterrupt  # as a kill: nothing after it runs
            real(path, data)

        return write

    monkeypatch.setattr(merge_module, "_link_or_copy", interrupted(real_link))
    monkeypatch.setattr(merge_module, "atomic_write_bytes", interrupted(real_write))
    with pytest.raises(KeyboardInterrupt):
        merge_module.merge([p1, p2], into)
    monkeypatch.undo()
    assert prep_cli(["merge", str(p1), str(p2), "--into", str(into)]) == 0, capsys.readouterr().err
    assert prep_cli(["verify", str(into)]) == 0


def test_two_shard_folders_of_one_dataset_are_refused_by_indoor_train(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(tiny_shards, copy)
    assert train_cli([str(tiny_shards), str(copy), "--run", str(tmp_path / "run"), *TRAIN]) == 1
    digest = read_manifest(tiny_shards)["dataset_sha256"]
    assert one_line(capsys, "indoor-train") == (
        f"shard folders {tiny_shards} and {copy} hold the same dataset (dataset_sha256 {digest[:12]}…): every frame "
        "would be used twice; give each dataset once"
    )
    assert not (tmp_path / "run").exists()


def test_one_shard_folder_given_twice_is_refused_by_indoor_train(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    assert train_cli([str(tiny_shards), str(tiny_shards), "--run", str(tmp_path / "run"), *TRAIN]) == 1
    assert one_line(capsys, "indoor-train").startswith(f"shard folders {tiny_shards} and {tiny_shards} hold the same")


def test_a_merged_folder_and_one_of_its_partitions_are_refused_by_indoor_train(
    partitions: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """Their dataset_sha256 differ, but the partition's shard is the merged folder's first: its frames twice."""
    merged = tmp_path / "merged"
    assert prep_cli(["merge", *map(str, partitions), "--into", str(merged)]) == 0
    capsys.readouterr()
    assert train_cli([str(merged), str(partitions[0]), "--run", str(tmp_path / "run"), *TRAIN]) == 1
    assert one_line(capsys, "indoor-train").startswith(
        f"{partitions[0] / SHARD} holds the same frames as {merged / SHARD} (content_sha256 "
    )


def test_preview_refuses_an_out_that_is_not_a_png_and_leaves_it_as_it_was(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    photo, text = tmp_path / "photos" / "img0.jpg", tmp_path / "pv.txt"
    photo.parent.mkdir()
    assert cv2.imwrite(str(photo), np.full((8, 8, 3), 200, np.uint8))
    text.write_text("notes")
    before = photo.read_bytes()
    for out in (photo, text):
        assert prep_cli(["preview", str(tiny_shards), "--out", str(out), "--force"]) == 1
        assert one_line(capsys, "indoor-prep preview") == (
            f"{out}: preview writes a PNG picture; give --out a file name ending in .png"
        )
    assert photo.read_bytes() == before and text.read_text() == "notes"


def test_preview_replaces_its_own_picture_and_refuses_another_png_unless_force(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    own, other = tmp_path / "preview.png", tmp_path / "holiday.PNG"
    assert prep_cli(["preview", str(tiny_shards), "--out", str(own), "--samples", "1"]) == 0
    assert prep_cli(["preview", str(tiny_shards), "--out", str(own)]) == 0  # afresh, 4 samples now
    assert cv2.imread(str(own)).shape[0] == 4 * 256
    assert cv2.imwrite(str(other), np.full((8, 8, 3), 200, np.uint8))
    holiday = other.read_bytes()
    capsys.readouterr()
    assert prep_cli(["preview", str(tiny_shards), "--out", str(other)]) == 1
    assert one_line(capsys, "indoor-prep preview") == (
        f"{other}: already exists and is not a preview that indoor-prep wrote; give --force to replace it, or "
        "write to another file"
    )
    assert other.read_bytes() == holiday
    assert prep_cli(["preview", str(tiny_shards), "--out", str(other), "--force"]) == 0
    assert f"replacing {other}, which held other content (--force)" in capsys.readouterr().out
    assert cv2.imread(str(other)).shape == (4 * 256, 5 * 320, 3)


def test_preview_replaces_a_picture_that_an_earlier_version_of_preview_wrote(tiny_shards: Path, tmp_path: Path) -> None:
    """Unmarked, but a grid of 320×256 tiles, 5 wide: what preview wrote before it marked its pictures."""
    earlier = tmp_path / "preview.png"
    assert cv2.imwrite(str(earlier), np.zeros((2 * 256, 5 * 320, 3), np.uint8))
    assert prep_cli(["preview", str(tiny_shards), "--out", str(earlier)]) == 0
    assert cv2.imread(str(earlier)).shape[0] == 4 * 256


@pytest.mark.parametrize("case", ["a folder named .png", "too many samples"])
def test_preview_refuses_a_folder_as_out_and_more_samples_than_a_picture_holds(
    tiny_shards: Path, tmp_path: Path, capsys: pytest.CaptureFixture, case: str
) -> None:
    out = tmp_path / "p.png"
    if case == "a folder named .png":
        out.mkdir()
        assert prep_cli(["preview", str(tiny_shards), "--out", str(out), "--force"]) == 1
        assert one_line(capsys, "indoor-prep preview") == f"{out}: a folder; give --out a file name ending in .png"
    else:
        assert prep_cli(["preview", str(tiny_shards), "--out", str(out), "--samples", "101"]) == 1
        assert one_line(capsys, "indoor-prep preview") == "--samples 101: a preview draws 1 to 100 samples"
        assert not os.path.lexists(out)
