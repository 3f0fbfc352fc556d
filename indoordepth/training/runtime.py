"""Where a run executes: the device, the mixed-precision type and (under torchrun) the rank."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from indoordepth.errors import TrainingError
from indoordepth.machine import resolve_device


@dataclass
class Placement:
    """The device and precision of this process, and its rank among the run's processes."""

    device: torch.device
    amp_dtype: torch.dtype | None
    rank: int = 0
    world_size: int = 1
    distributed: bool = False

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def amp_name(self) -> str:
        return str(self.amp_dtype).replace("torch.", "") if self.amp_dtype else "off"


def setup_placement(device_name: str, amp: str) -> Placement:
    """Device, precision and (under torchrun) the process group."""
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    rank = int(os.environ.get("RANK", "0"))
    device = resolve_device(device_name, int(os.environ.get("LOCAL_RANK", "0")), distributed)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if distributed and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    world_size = dist.get_world_size() if distributed else 1
    if amp == "auto":
        amp = ("bf16" if torch.cuda.is_bf16_supported() else "fp16") if device.type == "cuda" else "off"
    amp_dtype = {"bf16": torch.bfloat16, "fp16": torch.float16, "off": None}[amp]
    if amp_dtype is torch.float16 and device.type != "cuda":
        raise TrainingError("--amp fp16 needs a CUDA device (use bf16 or off on the CPU)")
    return Placement(device, amp_dtype, rank, world_size, distributed)
