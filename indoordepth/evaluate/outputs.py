"""The output folder of an evaluation (`indoor-eval --out`): one evaluation at a time, never two mixed.

`eval_folder` holds OUT/.lock while an evaluation runs (a second one into the same folder is
refused). Its outputs go to a staging folder OUT/.partial-<random> and are moved into place when
it completes (`EvalFolder.commit`), so an evaluation that fails or is killed leaves the earlier
results as they were. What the earlier evaluation wrote and this one does not write again (vis/,
ply/ of other images) is removed, saying so. A folder holding the results of another evaluation (another
checkpoint, test set or protocol) is refused unless `replace` (--force): the rule of every writer
that would replace files of other content (README, "Replacing files").

`EvalOutputs` keeps what the outputs need of the scored images (the worst and best for the grids
vis/{worst,best}.png, the first point clouds ply/*.ply) and writes per_image.csv and metrics.json.
"""

from __future__ import annotations

import csv
import heapq
import io
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from indoordepth.errors import IndoorDepthError
from indoordepth.evaluate.metrics import METRIC_NAMES
from indoordepth.evaluate.protocols import Protocol, Score
from indoordepth.evaluate.scoring import ImageRow
from indoordepth.files import LockHeld, WriteError, atomic_write_bytes, atomic_write_json, hold_lock, make_folder
from indoordepth.inference.point_cloud import depth_to_points, write_ply
from indoordepth.pictures import colourise, draw_caption, write_png
from indoordepth.pipeline.testset_reader import TestSet

LOCK = ".lock"
STAGING_PREFIX = ".partial-"
METRICS = "metrics.json"
# What an evaluation writes into OUT, metrics.json last (glob patterns, relative to OUT).
OUTPUT_PATTERNS = ("per_image.csv", "vis/worst.png", "vis/best.png", "ply/[0-9][0-9][0-9][0-9]_*.ply", METRICS)
FORMAT = "indoordepth-eval"  # metrics.json's "format"
# AbsRel error maps share one fixed colour range so that rows and runs compare; ≥ 0.5 saturates.
ERROR_VMAX = 0.5
VIS_PANEL_SIZE = (320, 240)  # (W, H) of each grid panel: the 640×480 frame at half size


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


# ------------------------------------------------------------------------------------ what an evaluation writes


def _panel(rgb: np.ndarray, caption: str) -> np.ndarray:
    small = cv2.resize(rgb, VIS_PANEL_SIZE, interpolation=cv2.INTER_AREA)
    draw_caption(small, caption)
    return small


def render_row(
    rgb: np.ndarray, pred: np.ndarray, gt: np.ndarray, mask: np.ndarray, name: str, abs_rel: float
) -> np.ndarray:
    """One grid row, (240, 1280, 3) uint8: input | predicted depth | GT | AbsRel error.

    rgb (480, 640, 3) uint8; pred, gt (480, 640) metres (0 = none); mask: the scored pixels.
    Prediction and GT share one colour range, [min, max] of both over the scored pixels.
    """
    vmin = float(min(gt[mask].min(), pred[mask].min()))
    vmax = float(max(gt[mask].max(), pred[mask].max()))
    error = np.zeros_like(gt)
    error[mask] = np.abs(pred[mask] - gt[mask]) / gt[mask]
    ascii_name = name.encode("ascii", "replace").decode()
    return np.concatenate(
        [
            _panel(rgb, ascii_name),
            _panel(colourise(pred, pred > 0, vmin, vmax), f"pred {vmin:.2f}-{vmax:.2f} m"),
            _panel(colourise(gt, gt > 0, vmin, vmax), f"GT {vmin:.2f}-{vmax:.2f} m"),
            _panel(colourise(error, mask, 0.0, ERROR_VMAX), f"AbsRel {abs_rel:.3f} (0-{ERROR_VMAX})"),
        ],
        axis=1,
    )


class Extremes:
    """The n worst and n best images by AbsRel seen so far, with their scaled predictions."""

    def __init__(self, n: int) -> None:
        self.n = n
        self._worst: list[tuple[float, int]] = []  # min-heap of (abs_rel, i): the root is evicted first
        self._best: list[tuple[float, int]] = []  # min-heap of (−abs_rel, i)
        self.preds: dict[int, np.ndarray] = {}

    def add(self, i: int, abs_rel: float, pred: np.ndarray) -> None:
        if self.n == 0:
            return
        for heap, key in ((self._worst, abs_rel), (self._best, -abs_rel)):
            if len(heap) < self.n:
                heapq.heappush(heap, (key, i))
            else:
                heapq.heappushpop(heap, (key, i))
        kept = {j for _, j in self._worst} | {j for _, j in self._best}
        if i in kept:
            self.preds[i] = pred
        self.preds = {j: p for j, p in self.preds.items() if j in kept}

    def worst(self) -> list[int]:
        return [i for _, i in sorted(self._worst, reverse=True)]

    def best(self) -> list[int]:
        return [i for _, i in sorted(self._best, reverse=True)]


def _write_grids(
    folder: EvalFolder, testset: TestSet, protocol: Protocol, rows: list[ImageRow], extremes: Extremes
) -> None:
    for title, order in (("worst", extremes.worst()), ("best", extremes.best())):
        if not order:
            continue
        grid = []
        for i in order:
            gt = testset.depth(i)
            metrics = rows[i].metrics
            assert metrics is not None  # the extremes are scored images
            grid.append(
                render_row(
                    testset.image(i),
                    extremes.preds[i],
                    gt,
                    protocol.valid_mask(gt),
                    rows[i].name,
                    metrics["abs_rel"],
                )
            )
        write_png(folder.path(f"vis/{title}.png"), np.concatenate(grid, axis=0))


def _safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name)


def _write_csv(path: Path, rows: list[ImageRow]) -> None:
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(["name", "index", "valid_pixels", "scale", *METRIC_NAMES])
    for row in rows:
        values = [row.metrics[k] for k in METRIC_NAMES] if row.metrics else [""] * len(METRIC_NAMES)
        writer.writerow(
            [
                row.name,
                row.index,
                row.valid_pixels,
                "" if row.scale is None else repr(row.scale),
                *(repr(v) if v != "" else v for v in values),
            ]
        )
    atomic_write_bytes(path, text.getvalue().encode())


class EvalOutputs:
    """What an evaluation writes into its folder: the point clouds of the first scored images as they are
    scored, the worst and best images' grids, per_image.csv and metrics.json, then committed."""

    def __init__(
        self,
        folder: EvalFolder | None,
        testset: TestSet,
        protocol: Protocol,
        save_vis: int,
        save_ply: int,
        binary: bool,
    ) -> None:
        self.folder, self.testset, self.protocol, self.binary = folder, testset, protocol, binary
        self.extremes = Extremes(save_vis)
        self.plys_left = save_ply

    def add(self, i: int, pred: np.ndarray, score: Score, rgb: np.ndarray) -> None:
        """Keep scored image i's median-scaled prediction where the grids or the point clouds want it."""
        if not (self.extremes.n or self.plys_left):
            return
        assert score.metrics is not None  # called for scored images only
        inside = pred > 0
        scaled = np.zeros_like(pred)
        scaled[inside] = np.clip(pred[inside] * score.scale, *self.protocol.clamp)
        self.extremes.add(i, score.metrics["abs_rel"], scaled)
        if self.plys_left:
            assert self.folder is not None  # save_ply needs out_dir (checked by `evaluate`)
            points, pixels = depth_to_points(scaled, self.testset.image_intrinsics(i))
            write_ply(
                self.folder.path(f"ply/{i:04d}_{_safe_name(self.testset.names[i])}.ply"),
                points,
                rgb.reshape(-1, 3)[pixels],
                binary=self.binary,
            )
            self.plys_left -= 1

    def write(self, rows: list[ImageRow], metrics: dict[str, Any]) -> None:
        """The grids (with save_vis), per_image.csv and metrics.json staged, then committed into OUT."""
        assert self.folder is not None  # written only with out_dir
        if self.extremes.n:
            _write_grids(self.folder, self.testset, self.protocol, rows, self.extremes)
        _write_csv(self.folder.path("per_image.csv"), rows)
        atomic_write_json(self.folder.path("metrics.json"), metrics)
        self.folder.commit()
