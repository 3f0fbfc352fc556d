"""Where the repository and the tests' real data (tests/data) are."""

from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parent.parent.parent
DATA = REPO / "tests" / "data"
RAW_FRAME = DATA / "nyu_raw_frame"
VIDEOS = DATA / "nyu_video"
RGBD = DATA / "rgbd"
CONFIGS = REPO / "configs"
