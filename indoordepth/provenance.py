"""Where a result came from: package version, git commit, atomic writes and file checksums."""

from __future__ import annotations

import glob
import hashlib
import json
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Any

from indoordepth import __version__

_SOURCE_ROOT = Path(__file__).resolve().parent.parent


def git_commit() -> str:
    """Commit of the source tree the package runs from (`+dirty` if modified), or 'unknown'."""
    try:
        head = subprocess.run(["git", "-C", str(_SOURCE_ROOT), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(_SOURCE_ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def package_version() -> str:
    return __version__


def sha256_file(path: Path, chunk_bytes: int = 1 << 22) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk_bytes):
            digest.update(block)
    return digest.hexdigest()


def sha256_json(value: Any) -> str:
    """Hex sha256 of a JSON value in canonical form (sorted keys, no spaces)."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


class WriteError(OSError):
    """A file that could not be written (disk full, no permission, a folder in its place); one line naming it."""

    def __init__(self, path: Path | str, errno: int | None, reason: str) -> None:
        super().__init__(errno, reason, str(path))

    @classmethod
    def from_os_error(cls, path: Path | str, err: OSError) -> "WriteError":
        """The error of writing `path` from the OSError that stopped it (HDF5's multi-line texts shortened)."""
        reason = os.strerror(err.errno) if err.errno else (str(err).splitlines() or [type(err).__name__])[0]
        return cls(path, err.errno, reason)

    def __str__(self) -> str:
        return f"{self.filename}: cannot write ({self.strerror})"

    def __reduce__(self) -> tuple[type["WriteError"], tuple[str, int | None, str]]:
        return (WriteError, (self.filename, self.errno, self.strerror))


def _temporary_prefix(path: Path) -> str:
    return f".{path.name}."


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` through a temporary file in the same folder and a rename.

    Any failure (a full disk, a folder in the way) leaves `path` as it was and no temporary file,
    and raises WriteError naming `path`. A process killed while writing leaves `.<name>.*.tmp`,
    which `remove_stale_temporaries(path)` deletes.
    """
    path = Path(path)
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=_temporary_prefix(path), suffix=".tmp")
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as err:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError) and not isinstance(err, WriteError):
            raise WriteError.from_os_error(path, err) from err
        raise


def remove_stale_temporaries(path: Path) -> list[Path]:
    """Delete the temporary files that writes of `path` killed midway left beside it; returns them."""
    path = Path(path)
    stale = sorted(path.parent.glob(f"{glob.escape(_temporary_prefix(path))}*.tmp"))
    for tmp in stale:
        tmp.unlink(missing_ok=True)
    return stale


def atomic_write_json(path: Path, value: Any) -> None:
    """Write a JSON document atomically (indented, sorted keys, trailing newline)."""
    atomic_write_bytes(path, (json.dumps(value, indent=1, sort_keys=True) + "\n").encode())
