"""`build-testset nyu` / `scannet` on tiny real-data inputs: order, bit-exact arrays, manifest, errors."""

from __future__ import annotations

import errno
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
import scipy.io

import indoordepth.files as files
from helpers.testsets import (
    SCANNET_ENTRIES,
    make_nyu_testset,
    make_scannet_root,
    nyu_like_frames,
    sun3d_frame,
    write_labeled_mat,
    write_list,
    write_splits_mat,
)
from indoordepth.camera import RGB_K
from indoordepth.cli.prep import main as prep_main
from indoordepth.files import WriteError
from indoordepth.pipeline.frames import resize_rgb
from indoordepth.pipeline.testset_builders import SCANNET_K, WriteOptions, build_nyu_testset, build_scannet_testset
from indoordepth.pipeline.testset_reader import TestSet, TestSetError, manifest_path
from indoordepth.provenance import sha256_file


def assert_only(folder: Path, names: set[str]) -> None:
    """The folder holds exactly these files (no temporary leftovers)."""
    assert {p.name for p in folder.iterdir()} == names


# ---------------------------------------------------------------------------------------- NYUv2


def test_nyu_testset_holds_the_test_images_in_splits_order(tmp_path: Path) -> None:
    out, rgbs, depths = make_nyu_testset(tmp_path)
    assert_only(tmp_path, {"labeled.mat", "splits.mat", "nyu_test.h5", "nyu_test.json"})
    with TestSet(out) as ts:
        assert len(ts) == 3 and ts.protocol == "nyu"
        assert ts.names == ["nyu_labeled_4", "nyu_labeled_1", "nyu_labeled_5"]
        assert ts.indices.tolist() == [4, 1, 5]
        np.testing.assert_array_equal(ts.intrinsics, RGB_K)
        for k, index in enumerate([4, 1, 5]):
            np.testing.assert_array_equal(ts.image(k), rgbs[index - 1])
            np.testing.assert_array_equal(ts.depth(k), depths[index - 1])
        assert ts.images.shape == (3, 480, 640, 3) and ts.images.dtype == np.uint8
        assert ts.depths.shape == (3, 480, 640) and ts.depths.dtype == np.float32
    manifest = TestSet(out).manifest
    assert manifest is not None
    assert manifest["sha256"] == sha256_file(out) and manifest["bytes"] == out.stat().st_size
    assert manifest["num_images"] == 3 and manifest["protocol"] == "nyu" and manifest["schema_version"] == 1
    assert manifest["inputs"]["labeled"]["sha256"] == sha256_file(tmp_path / "labeled.mat")
    assert manifest["inputs"]["splits"]["sha256"] == sha256_file(tmp_path / "splits.mat")
    assert manifest["intrinsics"] == pytest.approx([RGB_K[0, 0], RGB_K[1, 1], RGB_K[0, 2], RGB_K[1, 2]])
    assert manifest["git_commit"] and manifest["package_version"]


def _nyu_inputs(tmp: Path, rgbs: np.ndarray, depths: np.ndarray, test: list[int]) -> tuple[Path, Path]:
    labeled = write_labeled_mat(tmp / "labeled.mat", rgbs, depths)
    return labeled, write_splits_mat(tmp / "splits.mat", test, [2])


def test_nyu_bad_inputs_name_the_file_and_write_nothing(tmp_path: Path) -> None:
    rgbs, depths = nyu_like_frames(3)
    out = tmp_path / "out" / "nyu.h5"
    labeled, splits = _nyu_inputs(tmp_path, rgbs, depths, [1, 3])

    with h5py.File(tmp_path / "no_images.mat", "w") as f:
        f["depths"] = np.stack([d.T for d in depths])
    with pytest.raises(TestSetError, match=r"no_images\.mat: no 'images' dataset"):
        build_nyu_testset(tmp_path / "no_images.mat", splits, out)

    with h5py.File(tmp_path / "upright.mat", "w") as f:  # not transposed: (N, 3, 480, 640)
        f["images"] = np.stack([rgb.transpose(2, 0, 1) for rgb in rgbs])
        f["depths"] = np.stack([d.T for d in depths])
    with pytest.raises(TestSetError, match=r"upright\.mat: 'images' must be \(N, 3, 640, 480\) uint8"):
        build_nyu_testset(tmp_path / "upright.mat", splits, out)

    with h5py.File(tmp_path / "short_depths.mat", "w") as f:
        f["images"] = np.stack([rgb.transpose(2, 1, 0) for rgb in rgbs])
        f["depths"] = np.stack([d.T for d in depths[:2]])
    with pytest.raises(TestSetError, match=r"short_depths\.mat: 'depths' must be \(3, 640, 480\)"):
        build_nyu_testset(tmp_path / "short_depths.mat", splits, out)

    bad_splits = write_splits_mat(tmp_path / "bad_splits.mat", [0, 1, 4], [2])
    with pytest.raises(TestSetError, match=r"labeled\.mat: 2 test index\(es\) outside 1\.\.3: \[0, 4\]"):
        build_nyu_testset(labeled, bad_splits, out)

    scipy.io.savemat(tmp_path / "no_test.mat", {"trainNdxs": np.array([[1.0]])})
    with pytest.raises(TestSetError, match=r"no_test\.mat: no 'testNdxs' variable \(found: trainNdxs\)"):
        build_nyu_testset(labeled, tmp_path / "no_test.mat", out)

    (tmp_path / "junk.mat").write_bytes(b"junk")
    with pytest.raises(TestSetError, match=r"junk\.mat: not a readable MATLAB v5"):
        build_nyu_testset(labeled, tmp_path / "junk.mat", out)
    with pytest.raises(TestSetError, match=r"splits\.mat: not a MATLAB v7\.3 \(HDF5\) file"):
        build_nyu_testset(splits, splits, out)  # a v5 file where the v7.3 one belongs
    assert not out.parent.exists()


def test_a_test_set_that_cannot_be_written_is_one_line_naming_it_and_leaves_no_temporary(tmp_path: Path) -> None:
    labeled, splits = _nyu_inputs(tmp_path, *nyu_like_frames(3), [1, 3])
    out = tmp_path / "out" / "nyu.h5"
    out.mkdir(parents=True)  # a folder where the file belongs
    with pytest.raises(WriteError) as caught:
        build_nyu_testset(labeled, splits, out, write=WriteOptions(progress=False))
    assert str(caught.value) == f"{out}: cannot write (Is a directory)"
    assert_only(out.parent, {"nyu.h5"})


def test_a_damaged_labeled_image_is_an_error_of_that_input_not_of_writing(tmp_path: Path) -> None:
    rgbs, depths = nyu_like_frames(3)
    labeled = tmp_path / "labeled.mat"
    with h5py.File(labeled, "w", userblock_size=512) as f:
        f.create_dataset(
            "images",
            data=np.stack([rgb.transpose(2, 1, 0) for rgb in rgbs]),
            chunks=(1, 3, 640, 480),
            compression="gzip",
        )
        f["depths"] = np.stack([d.T for d in depths]).astype(np.float32)
        chunk = f["images"].id.get_chunk_info(2)  # image 3's compressed bytes
    with open(labeled, "r+b") as f:
        f.seek(chunk.byte_offset + chunk.size // 2)
        f.write(b"\xff" * 64)
    splits = write_splits_mat(tmp_path / "splits.mat", [1, 3], [2])
    out = tmp_path / "out" / "nyu.h5"
    with pytest.raises(TestSetError, match=rf"^{labeled}: cannot read labeled image 3 \(.+\)$"):
        build_nyu_testset(labeled, splits, out, write=WriteOptions(progress=False))
    assert_only(out.parent, set())


def test_nyu_cli_builds_and_reports_errors_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    rgbs, depths = nyu_like_frames(2)
    labeled, splits = _nyu_inputs(tmp_path, rgbs, depths, [2])
    out = tmp_path / "t.h5"
    argv = ["build-testset", "nyu", "--labeled", str(labeled), "--splits", str(splits), "--no-progress"]
    assert prep_main([*argv, str(out)]) == 0
    assert "1 nyu test images" in capsys.readouterr().out
    assert manifest_path(out).is_file()
    assert (
        prep_main(
            [
                "build-testset",
                "nyu",
                "--labeled",
                str(tmp_path / "missing.mat"),
                "--splits",
                str(splits),
                str(tmp_path / "u.h5"),
            ]
        )
        == 1
    )
    err = capsys.readouterr().err
    assert err.startswith("indoor-prep build-testset: error: ") and "missing.mat: file not found" in err
    assert err.count("\n") == 1


def build_nyu_cli(labeled: Path, splits: Path, out: Path) -> list[str]:
    return ["build-testset", "nyu", "--labeled", str(labeled), "--splits", str(splits), "--no-progress", str(out)]


def build_with_file_size_limit(labeled: Path, splits: Path, out: Path, limit: int) -> subprocess.CompletedProcess:
    """build-testset nyu in a process that cannot write more than `limit` bytes to a file (EFBIG, as a full disk)."""

    def limited() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails instead of killing
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run(
        [sys.executable, "-m", "indoordepth.cli.prep", *build_nyu_cli(labeled, splits, out)],
        cwd=Path(__file__).parent.parent,
        preexec_fn=limited,
        capture_output=True,
        text=True,
        timeout=300,
    )


@pytest.mark.slow
def test_a_test_set_that_fills_the_disk_is_one_line_leaves_no_file_and_does_not_crash(tmp_path: Path) -> None:
    labeled, splits = _nyu_inputs(tmp_path, *nyu_like_frames(6), [1, 3, 4, 5, 6])
    size = build_nyu_testset(labeled, splits, tmp_path / "whole" / "nyu.h5", write=WriteOptions(progress=False))[
        "bytes"
    ]
    for limit in (size // 3, size * 9 // 10):  # early and late in the images
        out = tmp_path / f"out_{limit}" / "nyu.h5"
        done = build_with_file_size_limit(labeled, splits, out, limit)
        assert done.returncode == 1, (limit, done.returncode, done.stderr)  # -11 was a segmentation fault
        assert done.stderr == f"indoor-prep build-testset: error: {out}: cannot write (File too large)\n", limit
        assert_only(out.parent, set())


# What HDF5 raises when the disk fills while a file closes (seen on a full tmpfs): a RuntimeError, errno in its text.
HDF5_FULL_AT_CLOSE = (
    "Unable to flush raw data (file write failed: time = Sat Dec 19 02:26:21 2026\n, filename = "
    "'{}', file descriptor = 4, errno = 28, error message = 'No space left on device', buf = "
    "0x55d1ea3fdc90, total write size = 677462, bytes this sub-write = 677462, offset = 1060864)"
)


def test_a_full_disk_when_the_test_set_closes_is_one_line_and_leaves_no_file_open(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    labeled, splits = _nyu_inputs(tmp_path, *nyu_like_frames(2), [1])
    out = tmp_path / "out" / "nyu.h5"
    close = h5py.File.close
    failed: list[str] = []

    def full_at_first_close(f: h5py.File) -> None:
        if Path(f.filename).name.startswith(f".{out.name}.") and not failed:
            failed.append(f.filename)
            raise RuntimeError(HDF5_FULL_AT_CLOSE.format(f.filename))  # and leaves the file open, as HDF5 does
        close(f)

    monkeypatch.setattr(h5py.File, "close", full_at_first_close)
    assert prep_main(build_nyu_cli(labeled, splits, out)) == 1
    err = capsys.readouterr().err
    assert err == f"indoor-prep build-testset: error: {out}: cannot write (No space left on device)\n"
    assert len(failed) == 1
    assert_only(out.parent, set())
    assert failed[0].encode() not in [f.name for f in h5py.h5f.get_obj_ids(types=h5py.h5f.OBJ_FILE)]


def test_a_test_set_under_a_file_is_one_line_naming_it(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    labeled, splits = _nyu_inputs(tmp_path, *nyu_like_frames(2), [1])
    notes = tmp_path / "notes.txt"
    notes.write_text("a file where a folder belongs")
    for out in (notes / "nyu.h5", notes / "deeper" / "nyu.h5"):
        assert prep_main(build_nyu_cli(labeled, splits, out)) == 1
        assert capsys.readouterr().err == f"indoor-prep build-testset: error: {out}: cannot write (Not a directory)\n"
    root, entries = make_scannet_root(tmp_path / "root", "flat")
    with pytest.raises(WriteError, match=rf"^{notes / 'scannet.h5'}: cannot write \(Not a directory\)$"):
        build_scannet_testset(
            root, write_list(tmp_path / "list.txt", entries), notes / "scannet.h5", write=WriteOptions(progress=False)
        )


def test_a_test_set_in_a_read_only_folder_is_one_line_naming_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    labeled, splits = _nyu_inputs(tmp_path, *nyu_like_frames(2), [1])
    out = tmp_path / "read_only" / "nyu.h5"
    out.parent.mkdir()

    def denied(*args: object, **kwargs: object) -> None:  # root ignores permission bits: simulate them
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES))

    monkeypatch.setattr(files.tempfile, "mkstemp", denied)
    assert prep_main(build_nyu_cli(labeled, splits, out)) == 1
    assert capsys.readouterr().err == f"indoor-prep build-testset: error: {out}: cannot write (Permission denied)\n"
    assert_only(out.parent, set())


# -------------------------------------------------------------------------------------- ScanNet


@pytest.fixture(scope="module")
def scannet_sets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The same three frames built from the nested and from the flat layout."""
    out = {}
    for layout in ("nested", "flat"):
        tmp = tmp_path_factory.mktemp(layout)
        root, entries = make_scannet_root(tmp / "root", layout)
        out[layout] = tmp / "scannet.h5"
        build_scannet_testset(
            root, write_list(tmp / "list.txt", entries), out[layout], write=WriteOptions(progress=False)
        )
    return out


@pytest.mark.parametrize("layout", ["nested", "flat"])
def test_scannet_testset_in_both_layouts(scannet_sets: dict[str, Path], layout: str) -> None:
    path = scannet_sets[layout]
    root = path.parent / "root"
    with TestSet(path) as ts:
        assert ts.protocol == "scannet" and len(ts) == 3
        assert ts.names == [entry for entry, _, _ in SCANNET_ENTRIES]
        assert ts.indices.tolist() == [0, 1, 2]
        np.testing.assert_allclose(ts.intrinsics, SCANNET_K)
        for k, (entry, frame, size) in enumerate(SCANNET_ENTRIES):
            scene, _, name = entry.split("/")
            number = name.removesuffix(".jpg")
            colour = (
                root / scene / "color" / f"{number}.jpg" if layout == "nested" else root / f"{scene}_color_{number}.jpg"
            )
            decoded = cv2.cvtColor(cv2.imread(str(colour)), cv2.COLOR_BGR2RGB)
            expected = decoded if size == (640, 480) else resize_rgb(decoded, (640, 480))
            np.testing.assert_array_equal(ts.image(k), expected)
            np.testing.assert_array_equal(ts.depth(k), sun3d_frame(frame)[1].astype(np.float32) / 1000)
        manifest = ts.manifest
    assert manifest["sha256"] == sha256_file(path) and manifest["inputs"]["layouts"] == [layout]
    files = manifest["inputs"]["files"]
    assert [f["color_size"] for f in files] == [list(size) for _, _, size in SCANNET_ENTRIES]
    assert all(f["color_bytes"] == (root / f["color"]).stat().st_size for f in files)
    assert all(f["depth_bytes"] == (root / f["depth"]).stat().st_size for f in files)


def test_scannet_layouts_give_identical_arrays(scannet_sets: dict[str, Path]) -> None:
    with TestSet(scannet_sets["nested"]) as a, TestSet(scannet_sets["flat"]) as b:
        np.testing.assert_array_equal(a.images[:], b.images[:])
        np.testing.assert_array_equal(a.depths[:], b.depths[:])


def test_scannet_missing_entries_are_listed_in_one_line(tmp_path: Path) -> None:
    root, entries = make_scannet_root(tmp_path / "root", "nested")
    (root / "scene0011_00" / "depth" / "620.png").unlink()
    entries = [*entries, "scene0999_00/color/5.jpg"]
    out = tmp_path / "out.h5"
    with pytest.raises(TestSetError) as err:
        build_scannet_testset(root, write_list(tmp_path / "list.txt", entries), out, write=WriteOptions(progress=False))
    message = str(err.value)
    assert "\n" not in message and "list.txt: 2 of 4 entries missing under" in message
    assert "scene0011_00/depth/620.png (depth)" in message and "scene0999_00/color/5.jpg (colour)" in message
    assert_only(tmp_path, {"root", "list.txt"})


def test_scannet_bad_files_leave_nothing_half_written(tmp_path: Path) -> None:
    root, entries = make_scannet_root(tmp_path / "root", "flat")
    bad = root / "scene0707_00_depth_10.png"  # the last frame: found only while writing
    cv2.imwrite(str(bad), np.zeros((480, 640), np.uint8))
    out = tmp_path / "out.h5"
    with pytest.raises(TestSetError, match=r"scene0707_00_depth_10\.png: depth must be 640×480 uint16 mm"):
        build_scannet_testset(root, write_list(tmp_path / "list.txt", entries), out, write=WriteOptions(progress=False))
    assert_only(tmp_path, {"root", "list.txt"})
    write_list(tmp_path / "list.txt", ["scene0011_00/depth/1860.png"])
    with pytest.raises(TestSetError, match=r"list\.txt:2: expected 'scene/color/<frame>\.jpg'"):
        build_scannet_testset(root, tmp_path / "list.txt", out, write=WriteOptions(progress=False))


def test_reader_refuses_other_files(tmp_path: Path) -> None:
    with h5py.File(tmp_path / "other.h5", "w") as f:
        f["images"] = np.zeros((1, 480, 640, 3), np.uint8)
    with pytest.raises(TestSetError, match=r"other\.h5: not an indoordepth-testset file"):
        TestSet(tmp_path / "other.h5")
    with pytest.raises(TestSetError, match="file not found"):
        TestSet(tmp_path / "none.h5")
