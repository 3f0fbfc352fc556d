"""Frame spacing for footage: offsets and strides in frames or seconds, `auto` offsets from image motion,
and static samples.

`--source-offset 10` (frames), `0.33s` (seconds: the nearest whole number of the sequence's median
frame interval) or `auto`: per scene, the offset whose sources move the picture about as much as
NYU's do (`REFERENCE_MOTION_PX`), measured as the median optical-flow magnitude between targets
and the frames that far from them. A sample is static when its target barely differs from a
source (`grey_difference` below `--static-threshold`): a camera held still teaches nothing and
lets the pose explain nothing.
"""

from __future__ import annotations

import argparse
import re
from collections.abc import Callable, Sequence

import cv2
import numpy as np

# Median optical-flow magnitude, in pixels at 320×256, between adjacent frames of the two real NYU
# clips in tests/data/nyu_video (14 pairs; test_spacing measures it again). Those clips are
# consecutive frames of the authors' NYU training sequences; the 7-Scenes kitchen moves as much in
# 10 of its 30 Hz frames (18 px).
REFERENCE_MOTION_PX = 17.6
MOTION_SIZE = (160, 128)  # (W, H) at which the flow is measured, then scaled to 320 px wide
AUTO_CANDIDATES = (1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25, 30, 40, 50, 60)
AUTO_TARGETS = 16  # targets spread over the scene at which each candidate is measured
STATIC_SIZE = (80, 64)
_SECONDS = re.compile(r"^(?P<value>\d+(?:\.\d*)?|\.\d+)s$")


def parse_spacing(text: str) -> int | str:
    """argparse type: a whole number of frames (≥ 1) as int, or seconds as text ('0.33s')."""
    text = str(text).strip()
    if text.isdigit():
        value = int(text)
        if value < 1:
            raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
        return value
    match = _SECONDS.match(text)
    if match is None or float(match["value"]) <= 0:
        raise argparse.ArgumentTypeError(f"expected frames (e.g. 10) or seconds (e.g. 0.33s), got {text!r}")
    return text


def parse_offset(text: str) -> int | str:
    """argparse type: `parse_spacing`, or 'auto'."""
    return "auto" if str(text).strip() == "auto" else parse_spacing(text)


def frames_of(spacing: int | str, timestamps: Sequence[float]) -> int:
    """A spacing in frames: itself, or seconds over the median frame interval, rounded, at least 1."""
    if isinstance(spacing, int):
        return spacing
    seconds = float(spacing.removesuffix("s"))
    intervals = np.diff(np.asarray(timestamps, dtype=np.float64))
    interval = float(np.median(intervals)) if len(intervals) else 1.0
    return max(int(round(seconds / interval)), 1) if interval > 0 else 1


def motion_image(rgb: np.ndarray) -> np.ndarray:
    """A frame at the motion-measuring size: grey, area-resized to MOTION_SIZE."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    return cv2.resize(grey, MOTION_SIZE, interpolation=cv2.INTER_AREA)


def image_motion(a: np.ndarray, b: np.ndarray) -> float:
    """Median optical-flow magnitude (Farnebäck) from `a` to `b`, in pixels of a 320-wide image."""
    flow = cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 4, 15, 3, 5, 1.2, 0)
    return float(np.median(np.hypot(flow[..., 0], flow[..., 1]))) * (320.0 / MOTION_SIZE[0])


def choose_offset(
    num_frames: int, image: Callable[[int], np.ndarray], reference: float = REFERENCE_MOTION_PX
) -> tuple[int, dict[int, float]]:
    """The smallest offset (frames) whose median motion over AUTO_TARGETS targets reaches `reference`, or the
    one before it where that is nearer (in log ratio); the largest usable if none does. Also returns the
    motion measured at each candidate tried. `image(i)`: frame i at MOTION_SIZE.

    The first crossing, not the nearest value overall: the flow of far-apart frames is underestimated
    (large displacements fall outside Farnebäck's pyramid), so a large offset can look as small as NYU's.
    """
    usable = [k for k in AUTO_CANDIDATES if 2 * k < num_frames]
    if not usable:
        return 1, {}
    measured: dict[int, float] = {}
    previous = None
    for k in usable:
        count = min(AUTO_TARGETS, num_frames - k)
        targets = sorted({int(t) for t in np.linspace(0, num_frames - 1 - k, count).round()})
        measured[k] = float(np.median([image_motion(image(t), image(t + k)) for t in targets]))
        if measured[k] >= reference:
            if previous is not None and np.log(reference / max(measured[previous], 1e-3)) < np.log(
                measured[k] / reference
            ):
                return previous, measured
            return k, measured
        previous = k
    return usable[-1], measured


def static_image(rgb: np.ndarray) -> np.ndarray:
    """A frame at the size its stillness is measured at: grey float32, area-resized to STATIC_SIZE."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    return cv2.resize(grey, STATIC_SIZE, interpolation=cv2.INTER_AREA).astype(np.float32)


def grey_difference(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute grey-level difference (0..255) of two `static_image`s."""
    return float(np.mean(np.abs(a - b)))
