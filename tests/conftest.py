"""Shared fixtures: real NYU frames (tests/data) and raw-format scenes written from them."""

from __future__ import annotations

import errno
import os
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest

from indoordepth.pipeline.rawio import read_pgm
from indoordepth.pipeline.rawscene import write_raw_scene

DATA = Path(__file__).parent / "data"
RAW_FRAME = DATA / "nyu_raw_frame"
VIDEOS = DATA / "nyu_video"


def video_frames(name: str) -> list[np.ndarray]:
    """The 8 real RGB frames of tests/data/nyu_video/<name>, (480, 640, 3) uint8."""
    return [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in sorted((VIDEOS / name).glob("*.png"))]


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
    for k, video in enumerate(("nyu_0", "nyu_1")):
        frames = video_frames(video)
        write_raw_scene(
            root / f"scene_{k:04d}",
            [frames[i % 8] for i in range(12)],
            [raw_depth] * 12,
            start_time=1294851000.0 + 100 * k,
            seed=k,
        )
    return root


TINY_BUILD = ["--stride", "2", "--source-offset", "2", "--no-progress", "--workers", "1"]


@pytest.fixture(scope="session")
def tiny_shards(tmp_path_factory: pytest.TempPathFactory, tiny_raw_root: Path) -> Path:
    """build-shards of `tiny_raw_root`: one shard, 2 scenes × 4 samples (read only)."""
    from indoordepth.cli.prep import main as prep

    out = tmp_path_factory.mktemp("tiny_shards")
    assert prep(["build-shards", str(tiny_raw_root), str(out), *TINY_BUILD]) == 0
    return out


def synthetic_world_shards(
    root: Path,
    *,
    preset: str,
    scenes: int,
    frames: int,
    seed: int,
    build_options: list[str],
    frame_step: int = 1,
    render_step: int = 1,
) -> Path:
    """Render a synthetic world into root/world (one labeled test image) and build root/shards with depth."""
    from indoordepth.cli.prep import main as prep
    from indoordepth.synthetic.world import make_demo_world

    make_demo_world(
        root / "world",
        scenes=scenes,
        frames=frames,
        seed=seed,
        test_scenes=1,
        test_frames=1,
        progress=False,
        preset=preset,
        frame_step=frame_step,
        render_step=render_step,
    )
    assert (
        prep(
            [
                "build-shards",
                str(root / "world" / "raw"),
                str(root / "shards"),
                "--with-depth",
                *build_options,
                "--no-progress",
            ]
        )
        == 0
    )
    return root / "shards"
