"""indoor-predict's CPU speed, PyTorch vs onnxruntime: the same model and images, side by side in one run.

Times `predict_torch.predict_depth` (the DepthNet) and `predict_onnx.predict_depth` (its ONNX
export through onnxruntime) on the same images: decoded frames in, depth at their size out (the
area-resize to the network size, the network, the disparity resized back), as indoor-predict
runs them, without the file writing. The two alternate, round after round, so that a change in
the machine's load touches both. The model: --checkpoint (a run, a checkpoint or a .pt export),
or a seeded random-weight ResNet-18 depth net (speed does not depend on the weights). The images:
the test data's 8 real NYU frames (640×480), repeated. Prints one JSON object, with the max
relative difference of the two depths.

    python benchmarks/onnx_speed.py                                   # 16 images, batch 8, 3 rounds
    python benchmarks/onnx_speed.py --checkpoint runs/indoordepth --threads 2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import onnxruntime
import torch

from indoordepth.config import TrainConfig
from indoordepth.inference.model_file import load_depth_net
from indoordepth.inference.onnx_export import export_onnx
from indoordepth.inference.predict import default_intrinsics
from indoordepth.inference.predict_onnx import OnnxDepthModel
from indoordepth.inference.predict_onnx import predict_depth as onnx_depth
from indoordepth.inference.predict_torch import predict_depth as torch_depth
from indoordepth.model.depth_net import DepthNet
from indoordepth.run.checkpoint import EXPORT_FORMAT, VERSION, provenance, resolve_checkpoint, save

FRAMES = Path(__file__).resolve().parent.parent / "tests" / "data" / "nyu_video" / "nyu_0"


def random_export(path: Path, seed: int) -> Path:
    """A .pt export of a seeded random-weight ResNet-18 depth net with the default config (320×256)."""
    torch.manual_seed(seed)
    save(
        path,
        {
            "format": EXPORT_FORMAT,
            "version": VERSION,
            "config": TrainConfig.of().to_dict(),
            "depth_net": DepthNet(18).state_dict(),
            "step": 0,
            "epoch": 0,
            "dataset_sha256": [],
            **provenance(),
        },
    )
    return path


def read_frames(count: int) -> list[np.ndarray]:
    """`count` RGB frames: the test data's NYU frames, repeated."""
    frames = [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in sorted(FRAMES.glob("*.png"))]
    return [frames[i % len(frames)] for i in range(count)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--checkpoint",
        type=Path,
        default=None,
        help="run, checkpoint or .pt export (default: a seeded random-weight ResNet-18)",
    )
    parser.add_argument("--images", type=int, default=16, help="images per round")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--rounds", type=int, default=3, help="timed rounds of each runtime, alternating")
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="CPU threads of each runtime")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    images = read_frames(args.images)
    K_list = [default_intrinsics(rgb.shape[1], rgb.shape[0]) for rgb in images]
    with tempfile.TemporaryDirectory() as tmp:
        source = resolve_checkpoint(args.checkpoint) if args.checkpoint else random_export(Path(tmp) / "model.pt", 0)
        net, config, _ = load_depth_net(source)
        info = export_onnx(source, Path(tmp) / "model.onnx")
        model = OnnxDepthModel.load(Path(tmp) / "model.onnx", threads=args.threads)
    size = (config.data.image_width, config.data.image_height)
    runtimes = {
        "torch": lambda: torch_depth(net, images, K_list, batch_size=args.batch_size, network_size=size),
        "onnxruntime": lambda: onnx_depth(model, images, K_list, batch_size=args.batch_size),
    }
    depths = {name: run() for name, run in runtimes.items()}  # warm-up, and the depths compared
    seconds: dict[str, list[float]] = {name: [] for name in runtimes}
    for _ in range(args.rounds):
        for name, run in runtimes.items():
            start = time.perf_counter()
            run()
            seconds[name].append(time.perf_counter() - start)
    per_second = {name: round(args.images / statistics.median(times), 2) for name, times in seconds.items()}
    max_rel = max(float(np.max(np.abs(o - t) / t)) for o, t in zip(depths["onnxruntime"], depths["torch"], strict=True))
    print(
        json.dumps(
            {
                "machine": {
                    "cpu": platform.processor() or platform.machine(),
                    "cores": os.cpu_count(),
                    "threads": args.threads,
                    "torch": torch.__version__,
                    "onnxruntime": onnxruntime.__version__,
                },
                "model": str(args.checkpoint) if args.checkpoint else "random-weight ResNet-18 (seed 0)",
                "network_size": f"{size[0]}x{size[1]}",
                "onnx_opset": info.opset,
                "input_size": "640x480",
                "images": args.images,
                "batch_size": args.batch_size,
                "rounds": args.rounds,
                "images_per_s": per_second,
                "seconds_per_round": {k: [round(t, 3) for t in v] for k, v in seconds.items()},
                "onnxruntime_vs_torch": round(per_second["onnxruntime"] / per_second["torch"], 2),
                "max_rel_depth_difference": max_rel,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    # Stopped by SIGTERM (timeout, a cancelled job), exit as Ctrl-C would: the `with` blocks remove the scratch.
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))
    main()
