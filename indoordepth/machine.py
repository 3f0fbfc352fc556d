"""The machine a command runs on: how many CPUs it may use, the device its --device text names (one
resolution for training and inference), worker processes that end with their owner."""

from __future__ import annotations

import os
import select
import threading
import time
from typing import TYPE_CHECKING

from joblib import cpu_count

from indoordepth.errors import IndoorDepthError

if TYPE_CHECKING:
    import torch

DEVICE_HELP = "auto (CUDA if present), cpu, cuda or cuda:N"


class DeviceError(IndoorDepthError):
    """A --device that names no usable device."""


def available_cpus() -> int:
    """CPUs this process may use: affinity (taskset) and container CPU quotas counted, at least 1."""
    return max(cpu_count(), 1)


def resolve_device(name: str, local_rank: int = 0, distributed: bool = False) -> torch.device:
    """'auto' | 'cpu' | 'cuda' | 'cuda:N' → torch.device, or DeviceError saying why it is unusable.

    'auto' and, under torchrun, a bare 'cuda' take the process's LOCAL_RANK GPU.
    """
    import torch  # here, not at the top: indoor-prep counts CPUs with this module and loads no torch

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


def exit_with(pid: int) -> None:
    """End this process (`os._exit(1)`) as soon as process `pid` exits, even by kill -9.

    For worker initializers, given the pid of the process that owns the workers: a daemon
    thread waits for it. `pid` need not be this process's parent (a forkserver's children).
    """
    threading.Thread(target=_exit_after, args=(pid,), name=f"exit-with-{pid}", daemon=True).start()


def _exit_after(pid: int) -> None:
    _wait_for_exit(pid)
    os._exit(1)


def _wait_for_exit(pid: int) -> None:
    """Return once process `pid` has exited (at once if it already has)."""
    try:
        pidfd = os.pidfd_open(pid)
    except ProcessLookupError:
        return
    except (AttributeError, OSError):  # no pidfd (not Linux >= 5.3, or refused by a seccomp filter): poll,
        # which, unlike a pidfd, takes an exited process for alive until its parent reaps it
        while _exists(pid):
            time.sleep(0.2)
        return
    # A pidfd turns readable when its process exits (a zombie counts) and, unlike a pid, is never reused.
    waiter = select.poll()
    waiter.register(pidfd, select.POLLIN)
    waiter.poll()


def _exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: it exists
        pass
    return True
