"""build-shards options for tiny builds, and the two-scene raw root of the build tests."""

from __future__ import annotations

from pathlib import Path

from indoordepth.cli.prep import main as prep

# The session's tiny shards (conftest's tiny_shards): 12 frames a scene, every 2nd a target, sources ±2.
TINY_BUILD = ["--stride", "2", "--source-offset", "2", "--no-progress", "--workers", "1"]
# 10 frames a scene, targets every 2nd frame with sources ±2: targets 2, 4, 6 → 3 samples, 5 frames.
SMALL = ["--stride", "2", "--source-offset", "2", "--no-progress"]
TWO_SCENES = {"bedroom_0001": ("nyu_0", 10), "living_room_0001": ("nyu_1", 10)}


def build(root: Path, out: Path, *extra: str) -> int:
    """build-shards of `root` into `out` with the SMALL options and one worker."""
    return prep(["build-shards", str(root), str(out), *SMALL, "--workers", "1", *extra])
