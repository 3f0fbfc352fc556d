"""Writing scenes in the raw NYUv2 layout: timestamped `r-`/`d-`/`a-` files and INDEX.txt.

Used by the tests and the demo to turn a handful of real frames into a raw-format scene, and by
the synthetic world (`indoordepth.synthetic`) for its rendered scenes, so the whole pipeline runs
on the same kind of input as the 400 GB download.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from indoordepth.files import atomic_write_bytes, make_folder
from indoordepth.pipeline.rawio import write_index, write_pgm, write_ppm

KINECT_FPS = 30.0


def raw_name(kind: str, timestamp: float, counter: int) -> str:
    """`r-1294851097.528505-2321469380.ppm` style name (microsecond timestamp)."""
    ext = {"r": "ppm", "d": "pgm", "a": "dump"}[kind]
    return f"{kind}-{timestamp:.6f}-{counter}.{ext}"


def write_raw_scene(
    scene_dir: Path,
    rgb_frames: Sequence[np.ndarray],
    depth_frames: Sequence[np.ndarray],
    start_time: float = 1294851097.0,
    seed: int = 0,
    jitter_s: float = 0.003,
    rgb_times: Sequence[float] | None = None,
    depth_times: Sequence[float] | None = None,
) -> list[str]:
    """Write RGB (H, W, 3) uint8 and raw Kinect depth (H, W) uint16 frames as one raw scene.

    By default the two streams run at ~30 Hz from `start_time`, asynchronously: depth lags RGB by
    ~5 ms and each timestamp has uniform jitter of ±`jitter_s`. `rgb_times` / `depth_times`
    (Unix seconds, one per frame, increasing) replace those generated times for their stream;
    `seed` also draws the device counters. One accelerometer dump per depth frame, at its time.
    Frames are read one at a time, so lazy sequences stream. Returns the file names written, as
    listed in INDEX.txt.
    """
    if len(rgb_frames) != len(depth_frames):
        raise ValueError(f"{len(rgb_frames)} RGB frames but {len(depth_frames)} depth frames")
    for stream, times in (("RGB", rgb_times), ("depth", depth_times)):
        if times is not None and len(times) != len(rgb_frames):
            raise ValueError(f"{len(times)} {stream} timestamps for {len(rgb_frames)} frames")
        if times is not None and np.any(np.diff(np.asarray(times, dtype=np.float64)) <= 0):
            raise ValueError(f"{stream} timestamps must increase")
    rng = np.random.default_rng(seed)
    scene_dir = Path(scene_dir)
    make_folder(scene_dir)
    names = []
    counter = int(rng.integers(1_000_000, 2_000_000_000))
    for i, (rgb, depth) in enumerate(zip(rgb_frames, depth_frames, strict=True)):
        # The jitter is drawn even when times are given, so the counters depend on `seed` only.
        t_rgb = start_time + i / KINECT_FPS + rng.uniform(-jitter_s, jitter_s)
        t_depth = start_time + i / KINECT_FPS + 0.005 + rng.uniform(-jitter_s, jitter_s)
        if rgb_times is not None:
            t_rgb = float(rgb_times[i])
        if depth_times is not None:
            t_depth = float(depth_times[i])
        counter += int(rng.integers(30_000_000, 40_000_000))
        r, d, a = (
            raw_name("r", t_rgb, counter),
            raw_name("d", t_depth, counter + 1),
            raw_name("a", t_depth, counter + 2),
        )
        write_ppm(scene_dir / r, rgb)
        write_pgm(scene_dir / d, depth)
        atomic_write_bytes(scene_dir / a, np.array([0.0, -9.81, 0.0, 0.0], dtype="<f8").tobytes(), durable=False)
        names += [a, d, r]
    names.sort()
    write_index(scene_dir, names)
    return names
