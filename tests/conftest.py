"""Shared fixtures: raw-format scenes written from the real NYU frames (tests/data) and their shards, and
the check that the suite leaves no temporary files behind.

Tests import builders from tests/helpers, never from this file."""

from __future__ import annotations

import multiprocessing.util
import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from helpers.frames import video_frames
from helpers.paths import RAW_FRAME
from helpers.rawscenes import write_two_raw_scenes
from helpers.shards import TINY_BUILD
from indoordepth.pipeline.rawio import read_pgm
from indoordepth.pipeline.rawscene import write_raw_scene

# The suite removes what it creates: a passing test's tmp_path goes when it ends (pyproject.toml:
# tmp_path_retention_policy), and what the code under test puts in the system's temporary folder
# (tempfile, and the subprocesses the tests start, through TMPDIR) goes to a folder of this session's own,
# which must hold at most this many bytes when the session ends.
LEFTOVER_BYTES = 16 * 2**20


def tree_bytes(folder: Path) -> int:
    """The bytes of the files under `folder` (links not followed; an entry gone meanwhile counts 0)."""
    total = 0
    for where, _, files in os.walk(folder):
        for name in files:
            try:
                total += os.lstat(os.path.join(where, name)).st_size
            except OSError:
                pass
    return total


@pytest.fixture(scope="session", autouse=True)
def session_temporary_folder(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The system temporary folder of this session and its subprocesses: a folder of its basetemp that no
    other process uses, so that what is left in it at the end was left by the suite (an error past
    LEFTOVER_BYTES, naming the largest entries), and that pytest's retention removes with the basetemp.
    torch.compile's cache (torchinductor_USER, which torch rebuilds) is removed first, uncounted; this
    process's multiprocessing folder stays in the system's, which it leaves when it exits, after pytest's cleanup."""
    folder = tmp_path_factory.mktemp("system_tmp", numbered=False)
    multiprocessing.util.get_temp_dir()
    saved = os.environ.get("TMPDIR"), tempfile.tempdir
    os.environ["TMPDIR"] = tempfile.tempdir = str(folder)
    try:
        yield folder
    finally:
        if saved[0] is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = saved[0]
        tempfile.tempdir = saved[1]
    for cache in folder.glob("torchinductor_*"):
        shutil.rmtree(cache, ignore_errors=True)
    left = tree_bytes(folder)
    if left > LEFTOVER_BYTES:
        sizes = sorted(((tree_bytes(p) if p.is_dir() else p.lstat().st_size), p.name) for p in folder.iterdir())
        largest = ", ".join(f"{name} ({size / 2**20:.1f} MiB)" for size, name in sizes[::-1][:3])
        pytest.fail(
            f"the suite left {left / 2**20:.1f} MiB in its temporary folder {folder} (at most "
            f"{LEFTOVER_BYTES / 2**20:.0f} MiB): {largest}; a test, or the code it runs, does not remove "
            "what it creates there",
            pytrace=False,
        )


@pytest.fixture(scope="session")
def raw_depth() -> np.ndarray:
    return read_pgm(RAW_FRAME / "NYU_depth.pgm")


@pytest.fixture
def make_raw_root(tmp_path: Path, raw_depth: np.ndarray) -> Callable[..., Path]:
    """Write a raw NYUv2 root: {scene_name: (video, num_frames)}, frames cycling through the video."""

    def make(scenes: dict[str, tuple[str, int]], parts: bool = False) -> Path:
        root = tmp_path / "raw"
        for k, (scene, (video, count)) in enumerate(sorted(scenes.items())):
            frames = video_frames(video)
            rgb = [frames[i % len(frames)] for i in range(count)]
            folder = root / (f"{scene.split('_')[0]}s_part1" if parts else "") / scene
            write_raw_scene(folder, rgb, [raw_depth] * count, start_time=1294851000.0 + 100 * k, seed=k)
        return root

    return make


@pytest.fixture(scope="session")
def tiny_raw_root(tmp_path_factory: pytest.TempPathFactory, raw_depth: np.ndarray) -> Path:
    """Two raw scenes of 12 real frames each (read only: copy it to change it)."""
    root = tmp_path_factory.mktemp("tiny_raw")
    return write_two_raw_scenes(root, raw_depth, 12)


@pytest.fixture(scope="session")
def tiny_shards(tmp_path_factory: pytest.TempPathFactory, tiny_raw_root: Path) -> Path:
    """build-shards of `tiny_raw_root`: one shard, 2 scenes × 4 samples (read only)."""
    from indoordepth.cli.prep import main as prep

    out = tmp_path_factory.mktemp("tiny_shards")
    assert prep(["build-shards", str(tiny_raw_root), str(out), *TINY_BUILD]) == 0
    return out


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """The GPU tests (marker `cuda`) run only when -m names them (`pytest -m cuda`): any other selection,
    none included, deselects them, so `pytest -m "not slow"` leaves them out as plain `pytest` does."""
    if "cuda" in config.getoption("markexpr"):
        return
    cuda = [item for item in items if item.get_closest_marker("cuda")]
    if cuda:
        config.hook.pytest_deselected(items=cuda)
        items[:] = [item for item in items if not item.get_closest_marker("cuda")]
