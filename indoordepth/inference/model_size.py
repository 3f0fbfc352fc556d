"""Bounds on the network sizes read from model files, and the memory a size needs; no torch.

A model file names the size its network runs at (a .pt's config, an .onnx's metadata and graph). A crafted
or damaged file could name any size, and the forward pass allocates about `BYTES_PER_PIXEL` per pixel of
each image in a batch (measured: 470-550 bytes for the ResNet-18 depth net on the CPU, torch or
onnxruntime), so the sides are bounded (`size_bound_problem`) when the file loads and the memory a batch
needs is checked against what the machine has free (`memory_problem`) before the first forward pass.
"""

from __future__ import annotations

from pathlib import Path

from indoordepth.network_size import size_text

MAX_NETWORK_SIDE = 4096  # 12.8× the paper's 320 px: far beyond any size the networks are trained at
BYTES_PER_PIXEL = 1024  # the measured ~550 with a margin for the allocator and the runtime
_MEMINFO = Path("/proc/meminfo")


def size_bound_problem(width: int, height: int) -> str | None:
    """Why W×H is not a size a model file may name (each side 1 to MAX_NETWORK_SIDE), or None."""
    if all(isinstance(side, int) and 0 < side <= MAX_NETWORK_SIDE for side in (width, height)):
        return None
    return f"{width}x{height} is out of bounds: each side must be between 1 and {MAX_NETWORK_SIDE} px"


def available_memory() -> int | None:
    """Bytes of memory available to new allocations (Linux MemAvailable), or None where unknown."""
    try:
        for line in _MEMINFO.read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def memory_problem(size: tuple[int, int], batch_size: int) -> str | None:
    """Why a forward pass of `batch_size` images at size = (W, H) would not fit the free memory, or None."""
    needed = size[0] * size[1] * batch_size * BYTES_PER_PIXEL
    free = available_memory()
    if free is None or needed <= free:
        return None
    return (
        f"a forward pass of {batch_size} image(s) at {size_text(size)} needs about {needed / 2**30:.1f} GiB, "
        f"this machine has {free / 2**30:.1f} GiB free"
    )
