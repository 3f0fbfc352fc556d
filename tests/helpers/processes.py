"""Processes for the kill tests: the children of a process, whether one is alive, waiting for a condition,
and a two-worker build-shards caught once both workers run."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from helpers.paths import REPO
from helpers.rawscenes import write_two_raw_scenes


def children(pid: int) -> list[int]:
    """PIDs of the live processes whose parent is `pid` (Linux /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                found.append(int(entry.name))
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def wait_for(condition: Callable[[], bool], seconds: float) -> bool:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.1)
    return condition()


def start_two_worker_build(raw_depth: np.ndarray, tmp_path: Path, stderr: int) -> tuple[subprocess.Popen, list[int]]:
    """build-shards --workers 2 of two 40-frame scenes (enough that the workers are busy for a while),
    started once both worker processes run: (the build, their pids)."""
    root = tmp_path / "raw"
    write_two_raw_scenes(root, raw_depth, 40)
    build = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "indoordepth.cli.prep",
            "build-shards",
            str(root),
            str(tmp_path / "out"),
            "--stride",
            "1",
            "--source-offset",
            "1",
            "--no-progress",
            "--workers",
            "2",
        ],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=stderr,
        text=True,
    )
    workers: list[int] = []

    def started() -> bool:
        workers[:] = [pid for pid in children(build.pid) if b"LokyProcess" in Path(f"/proc/{pid}/cmdline").read_bytes()]
        return len(workers) == 2

    if not wait_for(started, 120):
        build.kill()
        pytest.fail("two worker processes start")
    time.sleep(1.0)  # into the first scenes
    return build, workers
