"""The output folder of an evaluation (`indoor-eval --out`): one evaluation at a time, never two mixed.

`eval_folder` holds OUT/.lock while an evaluation runs (a second one into the same folder is
refused). Its outputs go to a staging folder OUT/.partial-<random> and are moved into place when
it completes (`EvalFolder.commit`), so an evaluation that fails or is killed leaves the earlier
results as they were. What the earlier evaluation wrote and this one does not write again (vis/,
ply/ of other images) is removed, saying so. A folder holding the results of another evaluation (another
checkpoint, test set or protocol) is refused unless `replace` (--force): the rule of every writer
that would replace files of other content (README, "Replacing files").
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from indoordepth.errors import IndoorDepthError
from indoordepth.files import LockHeld, WriteError, hold_lock, make_folder

LOCK = ".lock"
STAGING_PREFIX = ".partial-"
METRICS = "metrics.json"
# What an evaluation writes into OUT, metrics.json last (glob patterns, relative to OUT).
OUTPUT_PATTERNS = ("per_image.csv", "vis/worst.png", "vis/best.png", "ply/[0-9][0-9][0-9][0-9]_*.ply", METRICS)
FORMAT = "indoordepth-eval"  # metrics.json's "format"


class EvalFolderError(IndoorDepthError):
    """An output folder that another evaluation holds, or that holds the results of another evaluation."""


@contextmanager
def eval_folder_lock(out: Path) -> Iterator[None]:
    """Create OUT and hold OUT/.lock for the block: one evaluation at a time writes a folder."""
    make_folder(out)
    try:
        with hold_lock(out / LOCK, str(os.getpid())):
            yield
    except LockHeld as held:
        raise EvalFolderError(
            f"{out}: another indoor-eval is writing this folder (pid {held.holder or '?'}); wait "
            "for it to end or choose another --out"
        ) from None


def _recorded_identity(metrics: Path) -> dict[str, Any] | None:
    """checkpoint, test set and protocol of the evaluation whose metrics.json this is; None if not indoor-eval's."""
    try:
        recorded = json.loads(metrics.read_text())
        return (
            {
                "checkpoint": recorded["run"].get("checkpoint"),
                "testset": recorded["testset"]["path"],
                "protocol": recorded["protocol"]["name"],
            }
            if recorded.get("format") == FORMAT
            else None
        )
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None


def _differences(recorded: dict[str, Any], identity: dict[str, Any]) -> list[str]:
    names = {"checkpoint": "checkpoint", "testset": "test set", "protocol": "protocol"}
    return [
        f"{names[key]} {recorded.get(key)}, this one {value}"
        for key, value in identity.items()
        if recorded.get(key) != value
    ]


def _check_earlier_results(out: Path, identity: dict[str, Any], replace: bool, log: Callable[[str], None]) -> None:
    """EvalFolderError if OUT holds another evaluation's results (or a metrics.json not of indoor-eval),
    unless `replace`, which says what it replaces."""
    metrics = out / METRICS
    if not metrics.exists():
        return
    recorded = _recorded_identity(metrics)
    if recorded is None:
        what = f"a {METRICS} that indoor-eval did not write"
    else:
        differences = _differences(recorded, identity)
        if not differences:
            return
        what = f"the results of another evaluation ({'; '.join(differences)})"
    if not replace:
        raise EvalFolderError(f"{out}: holds {what}; give --force to replace them, or choose another --out")
    log(f"replacing {what} in {out} (--force)")


@dataclass(frozen=True)
class EvalFolder:
    """OUT while one evaluation writes it (`eval_folder`): outputs are staged, then `commit`ted."""

    out: Path
    staging: Path
    log: Callable[[str], None]

    def path(self, relative: str) -> Path:
        """Where to write output `relative` (e.g. "ply/0000_x.ply") until `commit` moves it into OUT."""
        return self.staging / relative

    def commit(self) -> None:
        """Move the staged outputs into OUT, metrics.json last, and remove the earlier evaluation's others."""
        new = {p.relative_to(self.staging).as_posix() for p in self.staging.rglob("*") if p.is_file()}
        earlier = {
            p.relative_to(self.out).as_posix()
            for pattern in OUTPUT_PATTERNS
            for p in self.out.glob(pattern)
            if p.is_file()
        }
        stale = sorted(earlier - new)
        try:
            (self.out / METRICS).unlink(missing_ok=True)  # first: never a metrics.json beside a half-moved set
            for name in stale:
                (self.out / name).unlink()
            for name in sorted(new - {METRICS}) + [METRICS]:
                make_folder((self.out / name).parent)
                os.replace(self.staging / name, self.out / name)
            for folder in ("vis", "ply"):
                if (self.out / folder).is_dir() and not any((self.out / folder).iterdir()):
                    (self.out / folder).rmdir()
        except OSError as err:
            raise WriteError.from_os_error(self.out, err) from err
        if stale:
            self.log(
                f"removed {len(stale)} file(s) of the earlier evaluation in {self.out} that this one does not "
                f"write: {', '.join(stale[:5])}{', …' if len(stale) > 5 else ''}"
            )


@contextmanager
def eval_folder(
    out: Path, identity: dict[str, Any], replace: bool = False, log: Callable[[str], None] = print
) -> Iterator[EvalFolder]:
    """OUT locked, checked against its earlier results and with a fresh staging folder, for the block.

    identity: {"checkpoint", "testset", "protocol"} of this evaluation, as metrics.json records them.
    Whatever is not committed (a failure, Ctrl-C) is removed with the staging folder.
    """
    out = Path(out)
    with eval_folder_lock(out):
        _check_earlier_results(out, identity, replace, log)
        for stale in out.glob(f"{STAGING_PREFIX}*"):  # left by an evaluation that was killed
            shutil.rmtree(stale, ignore_errors=True)
        try:
            staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
        except OSError as err:
            raise WriteError.from_os_error(out, err) from err
        try:
            yield EvalFolder(out, staging, log)
        finally:
            shutil.rmtree(staging, ignore_errors=True)
