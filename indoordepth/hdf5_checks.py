"""HDF5 files that hold their data themselves: the one check of every reader of shards and test sets.

HDF5 lets a file's datasets point elsewhere: an external link (to an object of another HDF5
file), a soft link (to another name), a virtual dataset (mapped from other files) and external
raw storage (the bytes of any file, `/etc/passwd` included, read as the dataset's). A checksum of
the file covers none of what they point to, so the tools refuse them all: the files they write
never hold one.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import h5py

from indoordepth.errors import IndoorDepthError

MAX_LINKS = 10_000  # far more than a shard (13 datasets) or a test set (5) holds


def open_failure(err: OSError) -> str:
    """Why h5py could not open a file, in words (HDF5's own text has buffer addresses and times)."""
    text = str(err)
    truncated = re.search(r"truncated file: eof = (\d+).*stored_eof = (\d+)", text)
    if truncated:
        return f"a truncated HDF5 file ({truncated[1]} of its {truncated[2]} bytes)"
    if "file signature not found" in text:
        return "not an HDF5 file"
    if err.errno:
        return os.strerror(err.errno)
    return (text.splitlines() or [type(err).__name__])[0]


def _text(value: bytes | str) -> str:
    return value.decode("utf-8", "backslashreplace") if isinstance(value, bytes) else value


def _link_problem(f: h5py.File, name: bytes, link_type: int) -> str | None:
    """What makes link `name` of `f` point outside the file, or None."""
    shown = _text(name)
    if link_type == h5py.h5l.TYPE_EXTERNAL:
        filename, target = f.id.links.get_val(name)
        return f"'{shown}' is an HDF5 external link (to {_text(filename)}:{_text(target)})"
    if link_type == h5py.h5l.TYPE_SOFT:
        return f"'{shown}' is a soft link (to {_text(f.id.links.get_val(name))})"
    if link_type != h5py.h5l.TYPE_HARD:
        return f"'{shown}' is a user-defined link (type {link_type})"
    obj = h5py.h5o.open(f.id, name)
    if not isinstance(obj, h5py.h5d.DatasetID):
        return None
    plist = obj.get_create_plist()
    if plist.get_layout() == h5py.h5d.VIRTUAL:
        sources = sorted({_text(plist.get_virtual_filename(i)) for i in range(plist.get_virtual_count())})
        return f"dataset '{shown}' is a virtual dataset (mapped from {', '.join(sources)})"
    if plist.get_external_count():
        return f"dataset '{shown}' keeps its data in an external file ({_text(plist.get_external(0)[0])})"
    return None


def outside_reference(f: h5py.File) -> str | None:
    """The first object of `f` whose data lies outside the file (a link, a virtual dataset, external
    storage), described in words, or None when the file holds all its data itself."""
    problems: list[str] = []
    count = 0

    def visit(name: bytes, info: h5py.h5l.LinkInfo) -> int | None:
        nonlocal count
        count += 1
        if count > MAX_LINKS:
            problems.append(f"more than {MAX_LINKS} objects")
            return 1
        problem = _link_problem(f, name, info.type)
        if problem is not None:
            problems.append(problem)
            return 1
        return None

    f.id.links.visit(visit, info=True)
    return problems[0] if problems else None


def check_self_contained(f: h5py.File, path: Path, error: type[IndoorDepthError], kind: str) -> None:
    """Raise `error`, one line naming `path` and the object, unless `f` holds all its data itself.

    kind: what the file is, in the message ("shard", "test set").
    """
    problem = outside_reference(f)
    if problem is not None:
        raise error(
            f"{path}: {problem}; a {kind} must hold its data itself (links, virtual datasets and external "
            "storage are refused): rebuild it"
        )
