"""Atomic writes (indoordepth/files.py): permissions, failures that leave the old file, stale temporaries."""

from __future__ import annotations

import errno
import os
import pickle
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

from indoordepth.errors import IndoorDepthError
from indoordepth.files import WriteError, atomic_path, atomic_write_bytes, atomic_write_json, remove_stale_temporaries


@pytest.fixture
def umask_027() -> Iterator[None]:
    old = os.umask(0o027)
    try:
        yield
    finally:
        os.umask(old)


def test_a_written_file_has_the_permissions_a_plain_open_gives(tmp_path: Path, umask_027: None) -> None:
    atomic_write_bytes(tmp_path / "a.bin", b"x")
    with atomic_path(tmp_path / "b.h5") as tmp:
        tmp.write_bytes(b"y")
    (tmp_path / "plain").write_bytes(b"z")
    expected = stat.S_IMODE((tmp_path / "plain").stat().st_mode)
    assert expected == 0o640
    assert [stat.S_IMODE((tmp_path / n).stat().st_mode) for n in ("a.bin", "b.h5")] == [expected, expected]


def test_a_write_goes_through_a_temporary_beside_the_file_and_creates_its_folder(tmp_path: Path) -> None:
    path = tmp_path / "new" / "out.json"
    with atomic_path(path) as tmp:
        assert tmp.parent == path.parent and tmp.name.startswith(".out.json.") and tmp.suffix == ".tmp"
        assert tmp.exists() and not path.exists()
        tmp.write_text("{}")
    assert path.read_text() == "{}" and os.listdir(path.parent) == ["out.json"]
    atomic_write_json(path, {"b": 1, "a": [2]})
    assert path.read_text() == '{\n "a": [\n  2\n ],\n "b": 1\n}\n'


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "shard.h5"
    path.write_bytes(b"old")
    with pytest.raises(WriteError) as caught:
        with atomic_path(path) as tmp:
            tmp.write_bytes(b"half")
            raise OSError(errno.ENOSPC, "HDF5 error\nwith a second line")
    assert str(caught.value) == f"{path}: cannot write (No space left on device)"
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["shard.h5"]


def test_an_error_that_is_not_an_os_error_passes_unchanged_and_removes_the_temporary(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="bad frame"):
        with atomic_path(tmp_path / "x.mat") as tmp:
            tmp.write_bytes(b"half")
            raise ValueError("bad frame")
    assert os.listdir(tmp_path) == []


def test_a_folder_in_the_way_is_one_line_naming_the_file(tmp_path: Path) -> None:
    (tmp_path / "out.png").mkdir()
    with pytest.raises(WriteError, match=r"out\.png: cannot write \(Is a directory\)$"):
        atomic_write_bytes(tmp_path / "out.png", b"png")
    assert os.listdir(tmp_path) == ["out.png"]


def test_a_write_error_is_an_os_error_and_a_user_error_and_survives_pickling(tmp_path: Path) -> None:
    err = WriteError(tmp_path / "a", errno.EACCES, "Permission denied")
    assert isinstance(err, OSError) and isinstance(err, IndoorDepthError)
    copy = pickle.loads(pickle.dumps(err))
    assert type(copy) is WriteError and str(copy) == str(err) == f"{tmp_path / 'a'}: cannot write (Permission denied)"


def test_the_temporary_of_an_unfinished_write_is_what_remove_stale_temporaries_removes(tmp_path: Path) -> None:
    path = tmp_path / "last.pt"
    unfinished = atomic_path(path)
    left = unfinished.__enter__()  # a process killed here runs no cleanup
    left.write_bytes(b"half a checkpoint")
    others = [tmp_path / "last.pt.tmp", tmp_path / ".other.pt.1.tmp", tmp_path / "last.pt"]
    for other in others:
        other.write_bytes(b"keep")
    assert remove_stale_temporaries(path) == [left]
    assert sorted(os.listdir(tmp_path)) == sorted(p.name for p in others)
