"""Training-loader throughput on shards built from the real NYU frames of tests/data.

Prints one JSON object on stdout (the shard build logs to stderr): samples/s of `ShardDataset`
alone in this process (one OpenCV and one torch thread, as in a worker), of the shard reads
alone, and of `make_loader` (augmentation on, shuffled, batch 16 by default) for each worker
count. The shards are built in a temporary folder with `indoor-prep build-shards`. Run:
`.venv/bin/python benchmarks/loader_throughput.py [--workers 0,1,2]`; unchanged on a GPU machine
(memory is then pinned, as in training). The training goal is ≥ 500 samples/s from the loader
on a 16-core machine.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import signal
import sys
import tempfile
import time
from pathlib import Path

import cv2
import torch

from indoordepth.cli.prep import main as prep_main
from indoordepth.pipeline.rawio import read_pgm
from indoordepth.pipeline.rawscene import write_raw_scene
from indoordepth.training.batch import collate
from indoordepth.training.dataset import ShardDataset, make_loader

DATA = Path(__file__).resolve().parent.parent / "tests" / "data"
GOAL_SAMPLES_PER_S = 500


def worker_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated worker counts, got {text!r}") from None
    if not values or min(values) < 0:
        raise argparse.ArgumentTypeError(f"worker counts must be >= 0, got {text!r}")
    return values


def build_shards(root: Path, scenes: int, frames_per_scene: int) -> Path:
    """Raw-format scenes cycling through the 16 real video frames, then build-shards (stride 1, sources ±2)."""
    frames = [
        cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB)
        for name in ("nyu_0", "nyu_1")
        for p in sorted((DATA / "nyu_video" / name).glob("*.png"))
    ]
    depth = read_pgm(DATA / "nyu_raw_frame" / "NYU_depth.pgm")
    for k in range(scenes):
        rgb = [frames[(i + 5 * k) % len(frames)] for i in range(frames_per_scene)]
        write_raw_scene(
            root / "raw" / f"bedroom_{k + 1:04d}",
            rgb,
            [depth] * frames_per_scene,
            start_time=1294851000.0 + 1000 * k,
            seed=k,
        )
    out = root / "shards"
    with contextlib.redirect_stdout(sys.stderr):  # stdout carries the JSON report alone
        code = prep_main(
            [
                "build-shards",
                str(root / "raw"),
                str(out),
                "--stride",
                "1",
                "--source-offset",
                "2",
                "--no-progress",
                "--workers",
                "0",
                "--exclude-scenes",
                "none",
            ]
        )
    if code != 0:
        raise SystemExit(f"build-shards failed with exit code {code}")
    return out


def dataset_rate(dataset: ShardDataset, count: int) -> dict[str, float]:
    """Samples/s of __getitem__, of the shard reads alone, and ms per collate of 16, in this process."""
    n = len(dataset)
    dataset[(0, 0)]  # open the files
    start = time.perf_counter()
    for i in range(count):
        dataset[(1 + i // n, i % n)]
    full = count / (time.perf_counter() - start)
    start = time.perf_counter()
    for i in range(count):
        reader_index = i % len(dataset.readers)
        reader = dataset.readers[reader_index]
        reader.sample(i % len(reader))
    reads = count / (time.perf_counter() - start)
    samples = [dataset[(0, i % n)] for i in range(16)]
    start = time.perf_counter()
    for _ in range(10):
        collate(samples)
    return {
        "getitem_samples_per_s": full,
        "read_samples_per_s": reads,
        "collate_ms_per_batch_of_16": 100 * (time.perf_counter() - start),
    }


def loader_rate(dataset: ShardDataset, workers: int, batch_size: int, count: int, prefetch: int) -> float:
    """Samples/s of the loader over ≥ count samples, after its first batch (worker start-up excluded)."""
    loader = make_loader(
        dataset,
        batch_size=batch_size,
        shuffle=True,
        num_workers=workers,
        seed=0,
        drop_last=True,
        prefetch_factor=prefetch,
    )
    seen, epoch, start = 0, 0, None
    while seen < count:
        loader.sampler.set_epoch(epoch)
        for batch in loader:
            if start is None:
                start = time.perf_counter()
                continue
            seen += len(batch)
            if seen >= count:
                break
        epoch += 1
    return seen / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument(
        "--workers", type=worker_list, default=[0, 1, 2], help="comma-separated DataLoader worker counts"
    )
    parser.add_argument("--batch-size", type=int, default=16)
    parser.add_argument("--samples", type=int, default=320, help="samples timed per measurement")
    parser.add_argument("--scenes", type=int, default=2, help="raw scenes built into shards")
    parser.add_argument("--frames-per-scene", type=int, default=40, help="frames per scene (samples = frames − 4)")
    parser.add_argument("--prefetch", type=int, default=4, help="batches prefetched per worker")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = build_shards(Path(tmp), args.scenes, args.frames_per_scene)
        start = time.perf_counter()
        dataset = ShardDataset([out], seed=0)
        verify_s = time.perf_counter() - start
        cv_threads, torch_threads = cv2.getNumThreads(), torch.get_num_threads()
        cv2.setNumThreads(1)  # one OpenCV and one torch thread, as in a loader worker
        torch.set_num_threads(1)
        alone = dataset_rate(dataset, args.samples)
        cv2.setNumThreads(cv_threads)
        torch.set_num_threads(torch_threads)
        loaders = {str(w): loader_rate(dataset, w, args.batch_size, args.samples, args.prefetch) for w in args.workers}
        num_samples = len(dataset)
    report = {
        "machine": {
            "cpu": platform.processor() or platform.machine(),
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "torch": torch.__version__,
            "cuda": torch.cuda.is_available(),
        },
        "dataset": {
            "samples": num_samples,
            "batch_size": args.batch_size,
            "augment": True,
            "pin_memory": torch.cuda.is_available(),
            "verify_s": round(verify_s, 3),
        },
        "dataset_alone_one_thread": {k: round(v, 1) for k, v in alone.items()},
        "loader_samples_per_s": {k: round(v, 1) for k, v in loaders.items()},
        "loader_samples_per_s_per_worker": {k: round(v / int(k), 1) for k, v in loaders.items() if int(k) > 0},
        "goal_samples_per_s": GOAL_SAMPLES_PER_S,
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    # Stopped by SIGTERM (timeout, a cancelled job), exit as Ctrl-C would: the `with` blocks remove the scratch.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    main()
