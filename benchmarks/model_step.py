"""Training-step cost of the IndoorDepth model: DepthNet + PoseNet + IndoorDepthLoss + Adam.

Times forward + backward + optimiser step on random data at the training resolution (320×256,
target and two sources, 512 plane and 128 line key sets) for several batch sizes and numbers of
residual pose blocks, on the CPU (threads = cores) and, when present, on CUDA with AMP (bfloat16
where supported, else float16 with a gradient scaler). Each configuration runs in a fresh process
so that its peak memory is its own. Prints one JSON object to stdout; progress goes to stderr.
The step is the trainer's on a non-logging step: one back-projection shared by every warp and the
plane/line terms, the logged-only stage-0 photometric term left out. --channels-last times the
networks in that memory format (the trainer's default; it changes the convolutions' rounding),
--amp off times CUDA in float32, --compile times torch.compile'd networks and loss.

    python benchmarks/model_step.py                        # defaults: batch 2 4 16, blocks 0 1 2
    python benchmarks/model_step.py --batch-sizes 2 4 --steps 2 --device cpu
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import resource
import sys
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path

import numpy as np
import torch

from indoordepth.camera import TRAIN_HEIGHT, TRAIN_K, TRAIN_WIDTH
from indoordepth.config import NUM_LINE_SETS, NUM_PLANE_SETS
from indoordepth.model.depth_net import DepthNet
from indoordepth.model.geometry import backproject
from indoordepth.model.losses import IndoorDepthLoss, LossConfig, LossFrames, default_stage_weights
from indoordepth.model.pose_net import PoseNet
from indoordepth.model.view_synthesis import POSE_CHAINS, synthesize_views

PLANE_SETS, LINE_SETS = NUM_PLANE_SETS, NUM_LINE_SETS  # key sets per sample (docs/model.md, "Key sets")
LEARNING_RATE = 1e-4
# A CPU configuration is skipped when its peak memory, extrapolated linearly in the batch size
# from the previous one, would exceed this share of the available memory.
CPU_MEMORY_HEADROOM = 0.8


@dataclass(frozen=True)
class Config:
    device: str
    residual_blocks: int
    batch_size: int
    steps: int
    warmup: int
    height: int
    width: int
    num_layers: int
    pose_chain: str
    threads: int
    channels_last: bool
    amp: bool
    compile: bool


def get_args_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[2, 4, 16])
    parser.add_argument("--residual-blocks", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--steps", type=int, default=3, help="timed steps per configuration")
    parser.add_argument("--warmup", type=int, default=1, help="untimed steps before timing")
    parser.add_argument(
        "--device",
        choices=["auto", "cpu", "cuda"],
        nargs="+",
        default=["auto"],
        help="auto = the CPU, plus CUDA when available",
    )
    parser.add_argument("--height", type=int, default=TRAIN_HEIGHT)
    parser.add_argument("--width", type=int, default=TRAIN_WIDTH)
    parser.add_argument("--num-layers", type=int, choices=[18, 34, 50], default=18)
    parser.add_argument("--pose-chain", choices=POSE_CHAINS, default="rewarp")
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="CPU threads")
    parser.add_argument("--channels-last", action="store_true", help="networks and images in channels_last")
    parser.add_argument(
        "--amp",
        choices=["on", "off"],
        default="on",
        help="CUDA mixed precision (bf16 where supported, else fp16 + grad scaler); the CPU runs float32",
    )
    parser.add_argument(
        "--compile",
        action="store_true",
        help="torch.compile the depth net, pose net and loss (compilation happens in the warm-up)",
    )
    return parser


def measure(config: Config) -> dict:
    """Run one configuration in this process and return its timings and peak memory."""
    device = torch.device(config.device)
    torch.manual_seed(0)
    if device.type == "cpu":
        torch.set_num_threads(config.threads)
    else:
        torch.backends.cudnn.benchmark = True
    depth_net = DepthNet(config.num_layers).to(device)
    pose_net = PoseNet(config.residual_blocks, config.num_layers).to(device)
    loss_fn = IndoorDepthLoss(LossConfig(stage_weights=default_stage_weights(config.residual_blocks)))
    optimizer = torch.optim.Adam([*depth_net.parameters(), *pose_net.parameters()], lr=LEARNING_RATE)
    amp = device.type == "cuda" and config.amp
    amp_dtype = torch.bfloat16 if amp and torch.cuda.is_bf16_supported() else torch.float16
    scaler = torch.amp.GradScaler(device.type, enabled=amp and amp_dtype == torch.float16)

    b, h, w = config.batch_size, config.height, config.width
    scale = np.diag([w / TRAIN_WIDTH, h / TRAIN_HEIGHT, 1.0])
    K = torch.tensor(scale @ TRAIN_K, dtype=torch.float32, device=device).expand(b, 3, 3).contiguous()
    K_inv = torch.linalg.inv(K)
    memory_format = torch.channels_last if config.channels_last else torch.contiguous_format
    depth_net.to(memory_format=memory_format)
    pose_net.to(memory_format=memory_format)
    target = torch.rand(b, 3, h, w, device=device).contiguous(memory_format=memory_format)
    sources = [torch.rand(b, 3, h, w, device=device).contiguous(memory_format=memory_format) for _ in range(2)]
    if config.compile:
        depth_net, pose_net, loss_fn = torch.compile(depth_net), torch.compile(pose_net), torch.compile(loss_fn)
    frames = LossFrames(
        target=target,
        sources=tuple(sources),
        plane_keysets=torch.randint(0, h * w, (b, 4, PLANE_SETS), device=device),
        line_keysets=torch.randint(0, h * w, (b, 3, LINE_SETS), device=device),
    )

    def step() -> None:
        with torch.autocast(device_type=device.type, dtype=amp_dtype, enabled=amp):
            depth = depth_net(target, K_inv)
            points = backproject(depth.depth, K_inv)
            chains = [
                synthesize_views(pose_net, target, s, points, K, config.pose_chain, source_before=before)
                for s, before in zip(sources, (True, False), strict=True)
            ]
        result = loss_fn(frames, depth, chains, points, weightless_terms=False)
        scaler.scale(result.total).backward()
        scaler.step(optimizer)
        scaler.update()
        optimizer.zero_grad(set_to_none=True)

    def synchronize() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    model_rss_mib = _peak_rss_mib()
    for _ in range(config.warmup):
        step()
    synchronize()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = []
    for _ in range(config.steps):
        start = time.perf_counter()
        step()
        synchronize()
        times.append(time.perf_counter() - start)
    memory = (
        {
            "peak_memory_mib": torch.cuda.max_memory_allocated(device) / 2**20,
            "memory_kind": "cuda_max_allocated",
            "amp_dtype": str(amp_dtype).removeprefix("torch.") if amp else "off",
        }
        if device.type == "cuda"
        else {
            "peak_memory_mib": _peak_rss_mib(),
            "memory_kind": "cpu_peak_rss",
            "rss_before_first_step_mib": model_rss_mib,
        }
    )
    return {
        "step_s_mean": sum(times) / len(times),
        "step_s_min": min(times),
        "samples_per_s": config.batch_size * len(times) / sum(times),
        **memory,
    }


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def _available_memory_mib() -> float | None:
    meminfo = Path("/proc/meminfo")
    if not meminfo.exists():
        return None
    for line in meminfo.read_text().splitlines():
        if line.startswith("MemAvailable:"):
            return int(line.split()[1]) / 1024
    return None


def _child(config: Config, connection: Connection) -> None:
    try:
        connection.send({"status": "ok", **measure(config)})
    except torch.OutOfMemoryError:
        connection.send({"status": "out_of_memory"})
    finally:
        connection.close()


def run_isolated(config: Config) -> dict:
    """Measure `config` in a fresh process; a killed process (e.g. out of memory) is reported."""
    context = multiprocessing.get_context("spawn")
    receiver, sender = context.Pipe(duplex=False)
    process = context.Process(target=_child, args=(config, sender))
    process.start()
    sender.close()
    try:
        outcome = receiver.recv()
    except EOFError:
        process.join()
        return {"status": f"process died (exit code {process.exitcode})"}
    process.join()
    return outcome


def _cpu_skip_reason(previous: tuple[int, float] | None, batch_size: int) -> str | None:
    """Why a CPU batch size would not fit, from the previous batch size's (size, peak MiB)."""
    available = _available_memory_mib()
    if previous is None or available is None:
        return None
    predicted = previous[1] * batch_size / previous[0]
    if predicted <= CPU_MEMORY_HEADROOM * available:
        return None
    return f"skipped: predicted {predicted:.0f} MiB > {CPU_MEMORY_HEADROOM:.0%} of {available:.0f} MiB available"


def main(argv: list[str] | None = None) -> None:
    parser = get_args_parser()
    args = parser.parse_args(argv)
    if args.steps < 1 or args.warmup < 0 or min(args.batch_sizes) < 1 or min(args.residual_blocks) < 0:
        parser.error("--steps must be ≥ 1, --warmup ≥ 0, batch sizes ≥ 1, residual blocks ≥ 0")
    devices: list[str] = []
    for name in args.device:
        if name == "auto":
            expanded = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
        else:
            expanded = [name]
        devices += [d for d in expanded if d not in devices]
    if "cuda" in devices and not torch.cuda.is_available():
        parser.error("--device cuda given but CUDA is not available")

    results = []
    for device in devices:
        for blocks in args.residual_blocks:
            previous: tuple[int, float] | None = None
            for batch_size in sorted(args.batch_sizes):
                entry: dict[str, object] = {
                    "device": device,
                    "residual_blocks": blocks,
                    "batch_size": batch_size,
                }
                skip = _cpu_skip_reason(previous, batch_size) if device == "cpu" else None
                if skip is not None:
                    entry["status"] = skip
                else:
                    print(f"model_step: {device} blocks={blocks} batch={batch_size} …", file=sys.stderr, flush=True)
                    config = Config(
                        device,
                        blocks,
                        batch_size,
                        args.steps,
                        args.warmup,
                        args.height,
                        args.width,
                        args.num_layers,
                        args.pose_chain,
                        args.threads,
                        args.channels_last,
                        args.amp == "on",
                        args.compile,
                    )
                    entry |= run_isolated(config)
                    if entry["status"] == "ok":
                        previous = (batch_size, entry["peak_memory_mib"])
                results.append(entry)

    report = {
        "benchmark": "model_step",
        "torch": torch.__version__,
        "cuda_device": torch.cuda.get_device_name(0) if "cuda" in devices else None,
        "cpu_threads": args.threads,
        "steps": args.steps,
        "warmup": args.warmup,
        "height": args.height,
        "width": args.width,
        "num_layers": args.num_layers,
        "pose_chain": args.pose_chain,
        "channels_last": args.channels_last,
        "amp": args.amp,
        "compile": args.compile,
        "results": results,
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
