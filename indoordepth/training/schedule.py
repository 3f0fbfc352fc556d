"""The learning rate of every optimiser step: a pure function of the step and epoch, so resuming
needs no scheduler state (nanoGPT's `get_lr`)."""

from __future__ import annotations

import math

from indoordepth.training.config import TrainConfig


def learning_rate(config: TrainConfig, step: int, epoch: int, total_steps: int) -> float:
    """lr of optimiser step `step` (0-based) in `epoch` (0-based) of a run of `total_steps` steps.

    "step" (the paper's): lr × lr_decay after each of lr_decay_epochs; "cosine": from lr down to
    lr × lr_decay over the run. Both start with a linear warm-up over lr_warmup_steps steps.
    """
    if config.lr_schedule == "step":
        lr = config.lr * config.lr_decay ** sum(epoch >= e for e in config.lr_decay_epochs)
    else:
        progress = min(step / max(total_steps - 1, 1), 1.0)
        final = config.lr * config.lr_decay
        lr = final + 0.5 * (config.lr - final) * (1.0 + math.cos(math.pi * progress))
    if config.lr_warmup_steps:
        lr *= min(1.0, (step + 1) / config.lr_warmup_steps)
    return lr
