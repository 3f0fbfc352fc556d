"""Writing files atomically: a temporary file in the same folder, fsync, rename.

Readers see the old file or the new one, never part of one. The temporary is `.<name>.<random>.tmp`
beside the file, with the permissions a plain open() would give (mkstemp makes it 0600). Any
failure removes it, leaves the old file as it was and raises WriteError, one line naming the file.
A process killed mid-write leaves its temporary, which `remove_stale_temporaries` deletes.

`check_replace` is the rule of every writer whose output file may already exist (README,
"Replacing files"): the same bytes are simply written again, other content is refused unless
--force.
"""

from __future__ import annotations

import errno
import fcntl
import glob
import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from indoordepth.errors import IndoorDepthError
from indoordepth.provenance import sha256_file

_TEMPORARY_SUFFIX = ".tmp"


class WriteError(OSError, IndoorDepthError):
    """A file that could not be written (disk full, no permission, a folder in its place); one line naming it."""

    def __init__(self, path: Path | str, errno: int | None, reason: str) -> None:
        super().__init__(errno, reason, str(path))
        self.reason = reason

    @classmethod
    def from_os_error(cls, path: Path | str, err: OSError) -> WriteError:
        """The error of writing `path` from the OSError that stopped it (HDF5's multi-line texts shortened)."""
        reason = os.strerror(err.errno) if err.errno else (str(err).splitlines() or [type(err).__name__])[0]
        return cls(path, err.errno, reason)

    def __str__(self) -> str:
        return f"{self.filename}: cannot write ({self.strerror})"

    def __reduce__(self) -> tuple[type[WriteError], tuple[str, int | None, str]]:
        return (WriteError, (self.filename, self.errno, self.reason))


class ReplaceRefused(IndoorDepthError):
    """An output file that exists with other content than the command would write, without --force."""


def check_replace(path: Path, sha256: str, force: bool) -> bool:
    """Before writing content of hex digest `sha256` to `path`: whether it replaces a file of other content.

    No file, or one of the same bytes (the same command run again): False. Other content:
    ReplaceRefused naming the file and both digests, or, with force, True (the caller says so).
    """
    path = Path(path)
    if not path.is_file():
        return False
    theirs = sha256_file(path)
    if theirs == sha256:
        return False
    if not force:
        raise ReplaceRefused(
            f"{path}: already exists with other content (sha256 {theirs[:12]}…, this one "
            f"{sha256[:12]}…); give --force to replace it, or write to another file"
        )
    return True


def make_folder(path: Path) -> Path:
    """mkdir -p `path`, or WriteError naming it (a file in the way, no permission, a full disk)."""
    try:
        Path(path).mkdir(parents=True, exist_ok=True)
    except FileExistsError:  # a file where the folder (or one of its parents) should be
        raise WriteError(path, errno.ENOTDIR, os.strerror(errno.ENOTDIR)) from None
    except OSError as err:
        raise WriteError.from_os_error(path, err) from err
    return Path(path)


class LockHeld(IndoorDepthError):
    """A lock another process holds; `holder` is what it wrote into the lock file ("" if nothing)."""

    def __init__(self, lock: Path, holder: str) -> None:
        super().__init__(f"{lock}: held by {holder or 'another process'}")
        self.holder = holder


@contextmanager
def hold_lock(lock: Path, holder: str) -> Iterator[None]:
    """Hold the flock of file `lock` (created with its folder) for the block, `holder` written into it.

    LockHeld if another process holds it; WriteError if it cannot be created. The lock goes with
    the process, even on kill -9.
    """
    make_folder(lock.parent)
    try:
        handle = open(lock, "a+")
    except OSError as err:
        raise WriteError.from_os_error(lock, err) from err
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            raise LockHeld(lock, handle.read().strip()) from None
        handle.seek(0)
        handle.truncate()
        handle.write(holder)
        handle.flush()
        yield


def lock_holder(lock: Path) -> str | None:
    """What the process holding the flock of file `lock` wrote into it ("" if nothing), or None if no process
    holds it (or there is no such file). Takes the lock for a moment when it is free."""
    try:
        handle = open(lock)
    except OSError:
        return None
    with handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return handle.read().strip()
        return None


def _temporary_prefix(path: Path) -> str:
    return f".{path.name}."


def _new_temporary(path: Path) -> Path:
    """A new empty file beside `path`, named for `remove_stale_temporaries`, with open()'s permissions."""
    fd, name = tempfile.mkstemp(dir=path.parent, prefix=_temporary_prefix(path), suffix=_TEMPORARY_SUFFIX)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
    finally:
        os.close(fd)
    return Path(name)


def _fsync(path: Path) -> None:
    with open(path, "rb") as f:
        os.fsync(f.fileno())


@contextmanager
def atomic_path(path: Path, durable: bool = True) -> Iterator[Path]:
    """A temporary path beside `path` for the block to write (h5py, cv2, …), renamed onto `path` if it succeeds.

    The temporary exists, empty, when the block starts. An OSError raised in the block (so it
    should only write) or by the rename becomes WriteError naming `path`; any failure removes the
    temporary and leaves `path` as it was. durable: fsync the file before the rename (off for bulk
    test and synthetic data, which a crash may lose).
    """
    path = Path(path)
    tmp: Path | None = None
    try:
        make_folder(path.parent)
        tmp = _new_temporary(path)
        yield tmp
        if durable:
            _fsync(tmp)
        os.replace(tmp, path)
    except BaseException as err:
        if tmp is not None:
            tmp.unlink(missing_ok=True)
        if isinstance(err, OSError) and not isinstance(err, WriteError):
            raise WriteError.from_os_error(path, err) from err
        raise


def atomic_write_bytes(path: Path, data: bytes, durable: bool = True) -> None:
    """Write `data` to `path` atomically (see `atomic_path`)."""
    with atomic_path(path, durable) as tmp, open(tmp, "wb") as f:
        f.write(data)


def atomic_write_json(path: Path, value: Any) -> None:
    """Write a JSON document atomically (indented, sorted keys, trailing newline)."""
    atomic_write_bytes(path, (json.dumps(value, indent=1, sort_keys=True) + "\n").encode())


def remove_stale_temporaries(path: Path) -> list[Path]:
    """Delete the temporary files that writes of `path` killed midway left beside it; returns them."""
    path = Path(path)
    stale = sorted(path.parent.glob(f"{glob.escape(_temporary_prefix(path))}*{_TEMPORARY_SUFFIX}"))
    for tmp in stale:
        tmp.unlink(missing_ok=True)
    return stale
