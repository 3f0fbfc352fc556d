"""Real frames from tests/data, and image and video files written from them."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from helpers.paths import RGBD, VIDEOS


def video_frames(name: str) -> list[np.ndarray]:
    """The 8 real RGB frames of tests/data/nyu_video/<name>, (480, 640, 3) uint8."""
    return [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in sorted((VIDEOS / name).glob("*.png"))]


def nyu_frame(name: str) -> tuple[np.ndarray, np.ndarray]:
    """Real NYUv2 keyframe: (480, 640, 3) uint8 RGB, (480, 640) float32 metres (0 = none)."""
    rgb = cv2.cvtColor(cv2.imread(str(RGBD / "nyuraw_slambook_1" / "color" / f"{name}.png")), cv2.COLOR_BGR2RGB)
    depth = cv2.imread(str(RGBD / "nyuraw_slambook_1" / "depth" / f"{name}.pgm"), cv2.IMREAD_UNCHANGED)
    return rgb, depth.astype(np.float32) / 1000


def real_rgb(size: tuple[int, int], frame: str = "1") -> np.ndarray:
    """A real NYU frame resized to size = (W, H), (H, W, 3) uint8 RGB."""
    return cv2.resize(nyu_frame(frame)[0], size, interpolation=cv2.INTER_AREA)


def write_rgb(path: Path, rgb: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return path


def write_video(path: Path, frames: list[np.ndarray]) -> Path:
    """An MJPG .avi of (H, W, 3) uint8 RGB frames."""
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (width, height))
    assert writer.isOpened()
    for frame in frames:
        writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
    writer.release()
    return path
