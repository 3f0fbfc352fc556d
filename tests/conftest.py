"""Shared fixtures: raw-format scenes written from the real NYU frames (tests/data) and their shards.

Tests import builders from tests/helpers, never from this file."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from helpers.frames import video_frames
from helpers.paths import RAW_FRAME
from helpers.rawscenes import write_two_raw_scenes
from helpers.shards import TINY_BUILD
from indoordepth.pipeline.rawio import read_pgm
from indoordepth.pipeline.rawscene import write_raw_scene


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
