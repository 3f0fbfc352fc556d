"""The learning rate of every optimiser step: a pure function of the step and epoch, so resuming
needs no scheduler state (nanoGPT's `get_lr`)."""

from __future__ import annotations

import math
from typing import Protocol


class Schedule(Protocol):
    """What the learning rate depends on (`OptimConfig` is one)."""

    @property
    def lr(self) -> float: ...
    @property
    def lr_schedule(self) -> str: ...
    @property
    def lr_decay(self) -> float: ...
    @property
    def lr_decay_epochs(self) -> tuple[int, ...]: ...
    @property
    def lr_warmup_steps(self) -> int: ...


def learning_rate(optim: Schedule, step: int, epoch: int, total_steps: int) -> float:
    """lr of optimiser step `step` (0-based) in `epoch` (0-based) of a run of `total_steps` steps.

    "step" (the paper's): lr × lr_decay after each of lr_decay_epochs; "cosine": from lr down to
    lr × lr_decay over the run. Both start with a linear warm-up over lr_warmup_steps steps.
    """
    if optim.lr_schedule == "step":
        lr = optim.lr * optim.lr_decay ** sum(epoch >= e for e in optim.lr_decay_epochs)
    else:
        progress = min(step / max(total_steps - 1, 1), 1.0)
        final = optim.lr * optim.lr_decay
        lr = final + 0.5 * (optim.lr - final) * (1.0 + math.cos(math.pi * progress))
    if optim.lr_warmup_steps:
        lr *= min(1.0, (step + 1) / optim.lr_warmup_steps)
    return lr
