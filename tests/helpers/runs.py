"""indoor-train runs for tests: tiny but real runs of the session's tiny shards, as flags and as a TrainConfig."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from indoordepth.config import TrainConfig

# 64×64 network input, batch 2, no residual pose block.
TINY_NET = ["--image-size", "64x64", "--batch-size", "2", "--residual-blocks", "0"]
# ... trained in this process (no loader workers) on the CPU; each test adds its steps, logging and checks.
TINY_TRAIN = [*TINY_NET, "--workers", "0", "--device", "cpu"]
# TINY_TRAIN as TrainConfig fields (tests/test_train_inputs.py checks that the two agree).
TINY_TRAIN_FIELDS: dict[str, Any] = dict(
    image_width=64, image_height=64, batch_size=2, residual_blocks=0, workers=0, device="cpu"
)


def train_config(shards: Path | str | None = None, **fields: Any) -> TrainConfig:
    """A TrainConfig of `fields` (the paper's defaults for the rest), training on the shards folder `shards`."""
    return TrainConfig.of(**fields) if shards is None else TrainConfig.of(shards=(str(shards),), **fields)


def tiny_config(shards: Path | str, **changes: Any) -> TrainConfig:
    """TINY_TRAIN's run on `shards` as a TrainConfig, with `changes`."""
    return train_config(shards, **{**TINY_TRAIN_FIELDS, **changes})
