"""Where a run executes: the device, the mixed-precision type and (under torchrun) the rank."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from indoordepth.training.config import TrainConfig
from indoordepth.training.dataset import IMAGE_FIELDS, TrainBatch
from indoordepth.training.objective import resize_batch


class TrainingError(Exception):
    """A run that cannot start or must stop (bad input, a foreign run folder, diverged losses)."""


@dataclass
class Runtime:
    device: torch.device
    amp_dtype: torch.dtype | None
    rank: int = 0
    world_size: int = 1
    distributed: bool = False

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def setup_runtime(config: TrainConfig) -> Runtime:
    """Device, precision and (under torchrun) the process group."""
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if config.device == "auto":
        device = torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    else:
        device = torch.device(config.device)
        if device.type == "cuda" and not torch.cuda.is_available():
            raise TrainingError("--device cuda asked for, but no CUDA device is available")
        if device.type == "cuda" and distributed and device.index is None:
            device = torch.device(f"cuda:{local_rank}")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if distributed and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    world_size = dist.get_world_size() if distributed else 1
    amp = config.amp
    if amp == "auto":
        amp = ("bf16" if torch.cuda.is_bf16_supported() else "fp16") if device.type == "cuda" else "off"
    amp_dtype = {"bf16": torch.bfloat16, "fp16": torch.float16, "off": None}[amp]
    if amp_dtype is torch.float16 and device.type != "cuda":
        raise TrainingError("--amp fp16 needs a CUDA device (use bf16 or off on the CPU)")
    return Runtime(device, amp_dtype, rank, world_size, distributed)


def prepare_batch(batch: TrainBatch, config: TrainConfig, runtime: Runtime) -> TrainBatch:
    """The batch on the run's device at the configured size (channels_last images on CUDA when asked)."""
    batch = resize_batch(batch.to(runtime.device), config.image_width, config.image_height)
    if runtime.device.type == "cuda" and config.channels_last:
        batch = TrainBatch(**{**batch.__dict__, **{name: getattr(batch, name).contiguous(memory_format=torch.channels_last)
                                                   for name in IMAGE_FIELDS}})
    return batch
