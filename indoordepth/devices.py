"""The device a command runs on, from its --device text: one resolution for training and inference."""

from __future__ import annotations

from typing import TYPE_CHECKING

from indoordepth.errors import IndoorDepthError

if TYPE_CHECKING:
    import torch

# Every --device option's help; the module loads torch only to resolve a device (indoor-predict's
# ONNX path never does).
DEVICE_HELP = "auto (CUDA if present), cpu, cuda or cuda:N"


class DeviceError(IndoorDepthError):
    """A --device that names no usable device."""


def resolve_device(name: str, local_rank: int = 0, distributed: bool = False) -> torch.device:
    """'auto' | 'cpu' | 'cuda' | 'cuda:N' → torch.device, or DeviceError saying why it is unusable.

    'auto' and, under torchrun, a bare 'cuda' take the process's LOCAL_RANK GPU.
    """
    import torch

    if name == "auto":
        return torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise DeviceError(f"--device {name}: not a device; use {DEVICE_HELP}") from None
    if device.type not in ("cpu", "cuda"):
        raise DeviceError(f"--device {name}: unsupported; use {DEVICE_HELP}")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise DeviceError(f"--device {name} asked for, but no CUDA device is available")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise DeviceError(f"--device {name}: only {torch.cuda.device_count()} CUDA device(s) present")
        if distributed and device.index is None:
            device = torch.device(f"cuda:{local_rank}")
    return device
