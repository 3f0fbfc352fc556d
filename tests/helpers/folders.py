"""A folder that behaves as read-only."""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest


def read_only_folder(monkeypatch: pytest.MonkeyPatch, folder: Path) -> Path:
    """Create `folder`, and make mkdir of anything directly in it fail as in a read-only folder
    (Permission denied; the tests run as root, which ignores permission bits)."""
    folder.mkdir(parents=True)
    real_mkdir = Path.mkdir

    def mkdir(self: Path, *args, **kwargs) -> None:
        if self.parent == folder:
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(self))
        real_mkdir(self, *args, **kwargs)

    monkeypatch.setattr(Path, "mkdir", mkdir)
    return folder
