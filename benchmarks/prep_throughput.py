"""Prep throughput on real NYU frames: per-stage times, the whole chain per worker, shard size and read speed.

Prints one JSON object. Run: `.venv/bin/python benchmarks/prep_throughput.py [--repeats N]`.
Single-threaded (one worker = one core), as build-shards runs each worker.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import sys
import tempfile
import time
from pathlib import Path

import cv2

from indoordepth.pipeline.frames import DepthToRgbProjector, RgbUndistorter, prepare_depth, prepare_rgb, to_gray
from indoordepth.pipeline.lines import compute_lines
from indoordepth.pipeline.planes import SuperpixelParams, compute_planes
from indoordepth.pipeline.planning import PlannedFrame, PrepConfig, ScenePlan
from indoordepth.pipeline.processing import process_scene
from indoordepth.pipeline.rawio import list_scene, read_pgm, read_ppm, synchronise
from indoordepth.pipeline.rawscene import write_raw_scene
from indoordepth.pipeline.shards import COMPRESSIONS, ShardReader, ShardWriter

DATA = Path(__file__).resolve().parent.parent / "tests" / "data"


def per_call_ms(fn, repeats: int) -> float:
    fn()  # warm-up (lazy initialisation, caches)
    start = time.perf_counter()
    for _ in range(repeats):
        fn()
    return 1000 * (time.perf_counter() - start) / repeats


def stage_times(repeats: int) -> dict[str, float]:
    ppm, pgm = DATA / "nyu_raw_frame" / "NYU_color.ppm", DATA / "nyu_raw_frame" / "NYU_depth.pgm"
    raw_rgb, raw_depth = read_ppm(ppm), read_pgm(pgm)
    undistort = RgbUndistorter()
    prepared = prepare_rgb(raw_rgb, undistort)
    gray = to_gray(prepared.crop)
    projector = DepthToRgbProjector()
    return {
        "decode_ppm": per_call_ms(lambda: read_ppm(ppm), repeats),
        "decode_pgm": per_call_ms(lambda: read_pgm(pgm), repeats),
        "undistort": per_call_ms(lambda: undistort(raw_rgb), repeats),
        "undistort_crop_resize": per_call_ms(lambda: prepare_rgb(raw_rgb, undistort), repeats),
        "superpixels_320x256": per_call_ms(lambda: compute_planes(prepared.crop, SuperpixelParams("320x256")), repeats),
        "superpixels_384x288": per_call_ms(lambda: compute_planes(prepared.crop, SuperpixelParams("384x288")), repeats),
        "lsd": per_call_ms(lambda: compute_lines(gray), repeats),
        "depth_projection": per_call_ms(lambda: prepare_depth(raw_depth, projector), repeats),
    }


def real_scene(folder: Path, count: int) -> ScenePlan:
    """A raw-format scene of `count` real video frames, every frame planned (no sampling)."""
    frames = [
        cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB)
        for name in ("nyu_0", "nyu_1")
        for p in sorted((DATA / "nyu_video" / name).glob("*.png"))
    ]
    depth = read_pgm(DATA / "nyu_raw_frame" / "NYU_depth.pgm")
    write_raw_scene(folder / "scene", [frames[i % len(frames)] for i in range(count)], [depth] * count)
    listing = list_scene(folder / "scene")
    pairs = synchronise(listing.depth, listing.rgb)
    planned = [PlannedFrame(listing.rgb[r], listing.depth[d]) for d, r in pairs]
    return ScenePlan("scene", folder / "scene", "scene", planned, [(i, i, i) for i in range(count)])


def chain_and_shards(count: int) -> dict:
    result: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        plan = real_scene(Path(tmp), count)
        for with_depth in (False, True):
            config = PrepConfig(with_depth=with_depth)
            start = time.perf_counter()
            scene = process_scene(plan, config).arrays
            seconds = time.perf_counter() - start
            key = "with_depth" if with_depth else "rgb_only"
            result[f"chain_frames_per_s_{key}"] = count / seconds
            if not with_depth:
                continue
            for compression in COMPRESSIONS:
                path = Path(tmp) / f"{compression}.h5"
                start = time.perf_counter()
                with ShardWriter(path, compression, with_depth=True) as writer:
                    writer.add_scene(scene)
                write_ms = 1000 * (time.perf_counter() - start) / count
                reader = ShardReader(path)
                start = time.perf_counter()
                for i in range(len(reader)):
                    reader.sample(i)
                read_per_s = len(reader) / (time.perf_counter() - start)
                reader.close()
                result[f"shard_{compression}"] = {
                    "bytes_per_frame_with_depth": path.stat().st_size / count,
                    "write_ms_per_frame": write_ms,
                    "read_samples_per_s": read_per_s,
                }
            # Bytes per frame without depth, the default build.
            for compression in COMPRESSIONS:
                path = Path(tmp) / f"rgb-{compression}.h5"
                scene.depth = None
                with ShardWriter(path, compression, with_depth=False) as writer:
                    writer.add_scene(scene)
                result[f"shard_{compression}"]["bytes_per_frame"] = path.stat().st_size / count
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--repeats", type=int, default=10, help="timed calls per stage")
    parser.add_argument("--frames", type=int, default=32, help="frames through the whole chain")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    stages = stage_times(args.repeats)
    chain = chain_and_shards(args.frames)
    report = {
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "opencv": cv2.__version__,
        },
        "threads_per_worker": 1,
        "stage_ms": {k: round(v, 2) for k, v in stages.items()},
        "chain_frames_per_s_per_worker": {
            k.removeprefix("chain_frames_per_s_"): round(v, 2) for k, v in chain.items() if k.startswith("chain_")
        },
        "shards": {
            k.removeprefix("shard_"): {kk: round(vv, 1) for kk, vv in v.items()}
            for k, v in chain.items()
            if k.startswith("shard_")
        },
        "goal_frames_per_s_per_core": 5.0,
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    # Stopped by SIGTERM (timeout, a cancelled job), exit as Ctrl-C would: the `with` blocks remove the scratch.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    main()
