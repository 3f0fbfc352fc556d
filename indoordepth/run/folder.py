"""The run folder: RUN/config.json, RUN/run.json, RUN/metrics.jsonl, RUN/checkpoints/last.pt, RUN/.lock.

What a new run may be trained into (an empty folder or one its own interrupted start left; a
resume's rules are `run/resume.py`'s), the lock that keeps out a second live training, what an
interrupted write left behind, and the records written at the start of every run.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TextIO

from indoordepth.config import TrainConfig, config_from_dict
from indoordepth.errors import IndoorDepthError, TrainingError
from indoordepth.files import (
    LockHeld,
    WriteError,
    atomic_write_bytes,
    atomic_write_json,
    hold_lock,
    make_folder,
    remove_stale_temporaries,
)
from indoordepth.run.checkpoint import RUN_LOCK, run_checkpoint_path
from indoordepth.run.resume import changes_run

RECORDS = ("config.json", "run.json", "metrics.jsonl")


def check_new_run_folder(run_dir: Path, config: TrainConfig) -> None:
    """Refuse a run folder for a new run when it holds a run, or the records of a start stopped before
    its first checkpoint with other options (a new run replaces the records of its own interrupted
    start: same options, those a resume may change aside, `changes_run`)."""
    if run_checkpoint_path(run_dir).exists():
        raise TrainingError(f"{run_dir} already holds a run; resume it with --resume {run_dir} or choose another --run")
    path = run_dir / "config.json"
    if not path.is_file():
        return
    try:
        recorded = config_from_dict(json.loads(path.read_text())).flat()
        others = sorted(name for name, value in config.flat().items() if changes_run(name, recorded[name], value))
    except (OSError, ValueError, IndoorDepthError):  # unreadable records, or a version's this code cannot read
        others = ["its config.json is unreadable"]
    if others:
        raise TrainingError(
            f"{run_dir} holds the records of a run started with other options ({', '.join(others[:3])}"
            f"{', …' if len(others) > 3 else ''}) and stopped before its first checkpoint; choose "
            "another --run, or delete the folder to reuse it"
        )


@contextmanager
def run_folder_lock(run_dir: Path) -> Iterator[None]:
    """Hold RUN/.lock for the whole training: a second training into the same folder is refused.

    A run folder this call created is removed again if the run is refused before writing anything.
    """
    if run_dir.exists() and not run_dir.is_dir():
        raise TrainingError(f"{run_dir}: the run folder (--run) is a file")
    created = not run_dir.exists()
    make_folder(run_dir)
    try:
        with hold_lock(run_dir / RUN_LOCK, str(os.getpid())):
            try:
                yield
            finally:
                if created and os.listdir(run_dir) == [RUN_LOCK]:  # refused before writing: leave no trace
                    (run_dir / RUN_LOCK).unlink()
                    run_dir.rmdir()
    except LockHeld as held:
        raise TrainingError(
            f"{run_dir}: another training is running in this folder (pid {held.holder or '?'}); wait "
            "for it to end or choose another --run"
        ) from None


def remove_interrupted_writes(run_dir: Path, log: Callable[[str], None]) -> None:
    """Delete the temporaries that writes killed midway (kill -9, power loss) left behind."""
    for path in (run_checkpoint_path(run_dir), *(run_dir / name for name in RECORDS)):
        for stale in remove_stale_temporaries(path):
            log(f"removed {stale}, left by an interrupted write")


def write_run_records(run_dir: Path, config: dict[str, Any], run: dict[str, Any]) -> None:
    """RUN/config.json (the resolved config) and RUN/run.json (provenance, placement, sizes)."""
    make_folder(run_dir / "checkpoints")
    atomic_write_json(run_dir / "config.json", config)
    atomic_write_json(run_dir / "run.json", run)


def kept_metrics(path: Path, resume_step: int, log: Callable[[str], None]) -> list[str]:
    """The lines of metrics.jsonl up to the checkpoint's step; a torn last line (a write cut by a full
    disk or a kill) is dropped, saying so; a damaged line before it is a TrainingError naming it."""
    lines = [line for line in path.read_text(errors="replace").splitlines() if line.strip()]
    kept = []
    for number, line in enumerate(lines, start=1):
        try:
            record = json.loads(line)
        except ValueError:
            if number < len(lines):
                raise TrainingError(f"{path}:{number}: not a JSON line; repair or remove it to resume") from None
            log(f"dropped the torn last line of {path} (an interrupted write)")
            break
        if record.get("step", 0) <= resume_step:
            kept.append(line)
    return kept


class MetricsLog:
    """RUN/metrics.jsonl (one JSON line per logging step) and TensorBoard events when installed.

    A new run starts the file afresh; a resumed one keeps the lines up to its checkpoint (the
    interrupted run's later ones are replaced by the resumed run's).
    """

    def __init__(self, run_dir: Path, resume_step: int | None, log: Callable[[str], None] = print) -> None:
        self.path = run_dir / "metrics.jsonl"
        kept = kept_metrics(self.path, resume_step, log) if resume_step is not None and self.path.exists() else []
        atomic_write_bytes(self.path, "".join(line + "\n" for line in kept).encode())
        self._file: TextIO = self._open()
        try:
            from torch.utils.tensorboard import SummaryWriter

            self._tensorboard: SummaryWriter | None = SummaryWriter(str(run_dir / "tensorboard"))
        except ImportError:  # tensorboard is an optional extra
            self._tensorboard = None

    def _open(self) -> TextIO:
        try:
            return open(self.path, "a")
        except OSError as err:
            raise WriteError.from_os_error(self.path, err) from err

    def write(self, record: dict[str, Any]) -> None:
        try:
            self._file.write(json.dumps(record) + "\n")
            self._file.flush()
        except OSError as err:
            raise WriteError.from_os_error(self.path, err) from err
        if self._tensorboard is not None:
            for key, value in record.items():
                if isinstance(value, (int, float)) and key not in ("step", "epoch"):
                    self._tensorboard.add_scalar(key, value, record["step"])

    def close(self) -> None:
        try:
            self._file.close()
        except OSError:  # a full disk: the write that failed has already been reported
            pass
        if self._tensorboard is not None:
            self._tensorboard.close()
