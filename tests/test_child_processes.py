"""kill -9 of `indoor-train --workers 2`: no process it started (loader workers, forkserver, resource tracker)
outlives it."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from helpers.paths import REPO
from helpers.processes import alive, children, wait_for
from helpers.runs import TINY_NET

pytestmark = pytest.mark.slow

OPTIONS = [
    *TINY_NET,
    "--workers",
    "2",
    "--log-every",
    "1",
    "--device",
    "cpu",
    "--no-progress",
    "--no-verify-shards",
    "--max-steps",
    "10000",
]


def descendants(pid: int) -> list[int]:
    """PIDs of the live processes below `pid`: its children, theirs, and so on (Linux /proc)."""
    found: list[int] = []
    generation = children(pid)
    while generation:
        found += generation
        generation = [child for parent in generation for child in children(parent)]
    return found


def logged_a_step(run: Path) -> bool:
    metrics = run / "metrics.jsonl"
    return metrics.is_file() and '"loss"' in metrics.read_text()


def test_kill_9_of_a_training_run_with_loader_workers_leaves_no_process_it_started(
    tiny_shards: Path, tmp_path: Path
) -> None:
    run, stderr = tmp_path / "run", tmp_path / "stderr.txt"
    with stderr.open("w") as err:  # a file, not a pipe: a surviving worker would hold a pipe open
        trainer = subprocess.Popen(
            [sys.executable, "-m", "indoordepth.cli.train", str(tiny_shards), "--run", str(run), *OPTIONS],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=err,
        )
    started: list[int] = []
    try:
        deadline = time.monotonic() + 300
        while not logged_a_step(run):
            assert trainer.poll() is None and time.monotonic() < deadline, stderr.read_text()
            time.sleep(0.1)
        started = descendants(trainer.pid)
        assert len(started) >= 3, f"two loader workers and the forkserver, got {started}"  # the test has teeth
        trainer.send_signal(signal.SIGKILL)
        trainer.wait(timeout=30)
        assert wait_for(lambda: not any(alive(pid) for pid in started), 10), [pid for pid in started if alive(pid)]
    finally:
        leftovers = descendants(trainer.pid) if trainer.poll() is None else started
        trainer.kill()
        trainer.wait()
        for pid in leftovers:
            with contextlib.suppress(ProcessLookupError):
                if alive(pid):
                    os.kill(pid, signal.SIGKILL)
