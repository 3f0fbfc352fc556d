"""Raw-format NYUv2 scenes written from the real frames of tests/data."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from helpers.frames import video_frames
from indoordepth.pipeline.rawscene import write_raw_scene


def write_two_raw_scenes(root: Path, raw_depth: np.ndarray, frames: int) -> Path:
    """root/scene_0000 and root/scene_0001: `frames` real frames each (cycling through the 8 of nyu_0 and of
    nyu_1), every one with the real raw depth `raw_depth`, the second scene's clock 100 s later."""
    for k, video in enumerate(("nyu_0", "nyu_1")):
        rgb = video_frames(video)
        write_raw_scene(
            root / f"scene_{k:04d}",
            [rgb[i % 8] for i in range(frames)],
            [raw_depth] * frames,
            start_time=1294851000.0 + 100 * k,
            seed=k,
        )
    return root
