"""Faults: a full disk while writing shards, checkpoints and predictions; kill -9 of a build; stale temporaries."""

from __future__ import annotations

import errno
import os
import resource
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import cv2
import pytest

import indoordepth.files as files
from helpers.checkpoints import random_depth_net, write_checkpoint
from helpers.frames import nyu_frame
from helpers.paths import REPO
from helpers.processes import alive, children, start_two_worker_build, wait_for
from helpers.runs import TINY_TRAIN, tiny_config
from helpers.shards import TINY_BUILD
from indoordepth.cli.predict import main as predict_cli
from indoordepth.cli.train import main as train_cli
from indoordepth.run import checkpoint as ckpt
from indoordepth.training.trainer import TrainingError, train

pytestmark = pytest.mark.slow


def one_line(stderr: str, prog: str) -> str:
    err = stderr.strip()
    assert "\n" not in err and err.startswith(f"{prog}: error: "), err
    return err.removeprefix(f"{prog}: error: ")


def build_with_file_size_limit(root: Path, out: Path, limit: int) -> subprocess.CompletedProcess:
    """build-shards in a process that cannot write more than `limit` bytes to any file (EFBIG, as a full disk)."""

    def limited() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails instead of killing
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return subprocess.run(
        [sys.executable, "-m", "indoordepth.cli.prep", "build-shards", str(root), str(out), *TINY_BUILD],
        cwd=REPO,
        preexec_fn=limited,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_a_shard_write_that_fails_is_one_line_leaves_no_partial_file_and_does_not_crash(
    tiny_raw_root: Path, tiny_shards: Path, tmp_path: Path
) -> None:
    size = next((tiny_shards / "shards").glob("*.h5")).stat().st_size
    # Early and late in the frames.
    for limit in (size // 3, size * 9 // 10):
        out = tmp_path / f"out_{limit}"
        done = build_with_file_size_limit(tiny_raw_root, out, limit)
        assert done.returncode == 1, (limit, done.returncode, done.stderr)  # -11 was a segmentation fault
        shard = out / "shards" / "train-00000.h5"
        assert one_line(done.stderr, "indoor-prep build-shards") == f"{shard}: cannot write (File too large)"
        assert list((out / "shards").iterdir()) == [] and not (out / "manifest.json").exists()


class FullDisk:
    """open() for files.py (atomic_write_bytes) whose writes fail with ENOSPC for the temporaries of one file name."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.failed = 0

    def __call__(self, file: Path, mode: str = "r", *args, **kwargs):
        handle = open(file, mode, *args, **kwargs)
        if "w" not in mode or not Path(file).name.startswith(f".{self.name}."):
            return handle
        self.failed += 1

        def write(data: bytes) -> int:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        handle.write = write
        return handle


def test_a_full_disk_while_checkpointing_is_one_line_and_leaves_no_partial_checkpoint(
    tiny_shards: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    full = FullDisk("last.pt")
    monkeypatch.setattr(files, "open", full, raising=False)
    run = tmp_path / "run"
    assert (
        train_cli(
            [
                str(tiny_shards),
                "--run",
                str(run),
                *TINY_TRAIN,
                "--max-steps",
                "1",
                "--no-progress",
            ]
        )
        == 1
    )
    assert full.failed == 1
    last = ckpt.run_checkpoint_path(run)
    assert one_line(capsys.readouterr().err, "indoor-train") == f"{last}: cannot write (No space left on device)"
    assert list(last.parent.iterdir()) == []


def test_a_full_disk_while_predicting_is_one_line_and_leaves_no_file_of_that_image(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture
) -> None:
    model = write_checkpoint(tmp_path / "model.pt", random_depth_net())
    photos = tmp_path / "photos"
    photos.mkdir()
    for name in ("a", "b"):
        assert cv2.imwrite(str(photos / f"{name}.png"), cv2.resize(nyu_frame("1")[0], (160, 120)))
    full = FullDisk("b_depth.npy")
    monkeypatch.setattr(files, "open", full, raising=False)
    out = tmp_path / "out"
    assert predict_cli([str(model), str(photos), "--out", str(out), "--batch-size", "1", "--no-progress"]) == 1
    assert (
        one_line(capsys.readouterr().err, "indoor-predict")
        == f"{out / 'b_depth.npy'}: cannot write (No space left on device)"
    )
    assert sorted(p.name for p in out.iterdir()) == ["a_depth.npy", "a_depth.png", "a_depth_vis.png"]


def test_kill_9_of_a_two_worker_build_leaves_no_worker_process(raw_depth, tmp_path: Path) -> None:
    build, _ = start_two_worker_build(raw_depth, tmp_path, subprocess.DEVNULL)
    try:
        helpers = children(build.pid)  # the workers and their resource trackers
        assert build.poll() is None, "still building"
        build.send_signal(signal.SIGKILL)
        build.wait(timeout=30)
        assert wait_for(lambda: not any(alive(pid) for pid in helpers), 20), [pid for pid in helpers if alive(pid)]
    finally:
        for pid in children(build.pid) if build.poll() is None else []:
            os.kill(pid, signal.SIGKILL)


def test_a_build_worker_killed_from_outside_is_one_line_not_a_traceback(raw_depth, tmp_path: Path) -> None:
    build, workers = start_two_worker_build(raw_depth, tmp_path, subprocess.PIPE)
    try:
        os.kill(workers[0], signal.SIGKILL)  # as the out-of-memory killer would
        err = build.communicate(timeout=120)[1].strip()
        assert build.returncode == 1, err
        assert "\n" not in err and "a build worker process died" in err and "fewer --workers" in err, err
    finally:
        if build.poll() is None:
            build.kill()


def test_a_checkpoint_temporary_left_by_a_killed_write_is_removed_at_the_next_start(
    tiny_shards: Path, tmp_path: Path
) -> None:
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    # What atomic_write_bytes leaves when the process dies mid-write (kill -9: no handler runs).
    fd, stale = tempfile.mkstemp(dir=run / "checkpoints", prefix=".last.pt.", suffix=".tmp")
    os.write(fd, b"half a checkpoint")
    os.close(fd)
    messages: list[str] = []
    # A start that stops before the first step (8 samples, no batch of 16): the removal comes first.
    config = tiny_config(tiny_shards, batch_size=16)
    with pytest.raises(TrainingError, match="no full batch of 16"):
        train(config, run, progress=False, log=messages.append)
    assert list((run / "checkpoints").iterdir()) == []
    assert messages == [f"removed {stale}, left by an interrupted write"]
