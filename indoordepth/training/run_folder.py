"""The run folder: RUN/config.json, RUN/run.json, RUN/metrics.jsonl, RUN/checkpoints/last.pt.

What may be trained into a folder (a new run into an empty one, a resume into its own), what an
interrupted write left behind, and the records written at the start of every run.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from indoordepth.files import atomic_write_bytes, atomic_write_json, remove_stale_temporaries
from indoordepth.training.checkpoint import run_checkpoint_path
from indoordepth.training.runtime import TrainingError

RECORDS = ("config.json", "run.json", "metrics.jsonl")


def check_run_folder(run_dir: Path, resume: bool) -> None:
    """Refuse a run folder that is a file, or that holds a run when a new one is asked for."""
    if run_dir.exists() and not run_dir.is_dir():
        raise TrainingError(f"{run_dir}: the run folder (--run) is a file")
    if not resume and run_checkpoint_path(run_dir).exists():
        raise TrainingError(f"{run_dir} already holds a run; resume it with --resume {run_dir} or choose another --run")


def remove_interrupted_writes(run_dir: Path, log: Callable[[str], None]) -> None:
    """Delete the temporaries that writes killed midway (kill -9, power loss) left behind."""
    for path in (run_checkpoint_path(run_dir), *(run_dir / name for name in RECORDS)):
        for stale in remove_stale_temporaries(path):
            log(f"removed {stale}, left by an interrupted write")


def check_same_data(run_dir: Path, provenance: list[dict[str, str]]) -> None:
    """Refuse to resume on shards whose dataset_sha256 is not the one recorded in RUN/run.json."""
    path = run_dir / "run.json"
    try:
        recorded = [entry["dataset_sha256"] for entry in json.loads(path.read_text())["shards"]]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise TrainingError(f"{path}: unreadable ({type(err).__name__}: {err}), so the shards cannot be checked "
                            "against the ones the run was trained on") from err
    for k, shards in enumerate(provenance):
        now, then = shards["dataset_sha256"], recorded[k] if k < len(recorded) else None
        if now != then:
            raise TrainingError(f"cannot resume {run_dir}: the shards in {shards['folder']} have dataset_sha256 "
                                f"{now[:12]}…, the run was trained on {str(then)[:12]}… ({path}); rebuild the run's "
                                "shards or start a new run")


def write_run_records(run_dir: Path, config: dict[str, Any], run: dict[str, Any]) -> None:
    """RUN/config.json (the resolved config) and RUN/run.json (provenance, placement, sizes)."""
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    atomic_write_json(run_dir / "config.json", config)
    atomic_write_json(run_dir / "run.json", run)


class MetricsLog:
    """RUN/metrics.jsonl (one JSON line per logging step) and TensorBoard events when installed."""

    def __init__(self, run_dir: Path, resume_step: int | None) -> None:
        self.path = run_dir / "metrics.jsonl"
        if resume_step is not None and self.path.exists():
            # Lines written after the checkpoint by the interrupted run are replaced by the resumed one.
            kept = [line for line in self.path.read_text().splitlines()
                    if line.strip() and json.loads(line).get("step", 0) <= resume_step]
            atomic_write_bytes(self.path, "".join(line + "\n" for line in kept).encode())
        self._file = open(self.path, "a")
        try:
            from torch.utils.tensorboard import SummaryWriter

            self._tensorboard = SummaryWriter(str(run_dir / "tensorboard"))
        except ImportError:  # tensorboard is an optional extra
            self._tensorboard = None

    def write(self, record: dict[str, Any]) -> None:
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        if self._tensorboard is not None:
            for key, value in record.items():
                if isinstance(value, (int, float)) and key not in ("step", "epoch"):
                    self._tensorboard.add_scalar(key, value, record["step"])

    def close(self) -> None:
        self._file.close()
        if self._tensorboard is not None:
            self._tensorboard.close()
