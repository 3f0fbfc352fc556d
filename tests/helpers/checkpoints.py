"""Model files: a randomly initialised DepthNet saved as an exported model or a training checkpoint."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from indoordepth.config import TrainConfig
from indoordepth.model.depth_net import DepthNet
from indoordepth.run import checkpoint as ckpt
from indoordepth.run.checkpoint import EXPORT_FORMAT, TRAINING_FORMAT, VERSION, save

DATA_SHA = ["ab" * 32]  # stands for the sha256 of the training shards' manifest


def random_depth_net(seed: int = 0) -> DepthNet:
    torch.manual_seed(seed)
    return DepthNet(18).eval()


def write_checkpoint(path: Path, net: DepthNet, fmt: str = EXPORT_FORMAT, step: int = 0, **config: object) -> Path:
    """An exported model (default) or a training checkpoint holding `net`'s weights and TrainConfig.of(**config)."""
    state: dict[str, object] = {
        "format": fmt,
        "version": VERSION,
        "config": TrainConfig.of(**config).to_dict(),
        "depth_net": net.state_dict(),
        "step": step,
        "epoch": 0,
        "dataset_sha256": DATA_SHA,
        "package_version": "0.1.0",
        "git_commit": "test",
    }
    if fmt == TRAINING_FORMAT:
        state["batches_done"] = 0
    save(path, state)
    return path


def count_checkpoint_reads(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    """The paths of every checkpoint file read from now on (`run.checkpoint.load_weights`), in order."""
    reads: list[Path] = []
    read_file = ckpt.load_weights

    def counted(path: Path, kind: str) -> object:
        reads.append(Path(path))
        return read_file(path, kind)

    monkeypatch.setattr(ckpt, "load_weights", counted)
    return reads
