"""The depth net that evaluation and prediction run, loaded from a run folder, a training checkpoint or
an exported model (the .pt file of `run/checkpoint.py`), with the config the file carries."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from indoordepth.config import TrainConfig
from indoordepth.model.depth_net import DepthNet
from indoordepth.model.weights import load_state_strict
from indoordepth.run.checkpoint import TRAINING_ONLY, CheckpointError, checkpoint_config, load, resolve_checkpoint


def load_depth_net(path: Path, device: torch.device | str = "cpu") -> tuple[DepthNet, TrainConfig, dict[str, Any]]:
    """The depth net of a training checkpoint or an exported model, in eval mode on `device`."""
    state = load(path, unread=TRAINING_ONLY)
    config = checkpoint_config(state, path)
    net = DepthNet(config.model.num_layers)
    if "depth_net" not in state:
        raise CheckpointError(f"{path}: no depth_net weights in the checkpoint")
    load_state_strict(net, state["depth_net"], f"{path}: depth_net does not match the code")
    net.eval().to(device)
    return net, config, state


@dataclass(frozen=True)
class LoadedDepthNet:
    """The depth net that `indoor-eval` and `indoor-predict` run, and the file it came from."""

    path: Path  # the checkpoint or export file (a run folder resolved to its last checkpoint)
    device: torch.device
    net: DepthNet
    config: TrainConfig
    state: dict[str, Any]

    @property
    def network_size(self) -> tuple[int, int]:
        """(W, H) the net was trained at."""
        return self.config.data.image_width, self.config.data.image_height

    def summary(self) -> str:
        """What was loaded, in one line."""
        return (
            f"checkpoint {self.path}: {self.state['format']}, step {self.state.get('step')}, "
            f"ResNet-{self.config.model.num_layers} depth net; device {self.device}"
        )


def open_depth_net(checkpoint: Path, device: torch.device) -> LoadedDepthNet:
    """The depth net of a run folder, a training checkpoint or an exported model, in eval mode on `device`
    (from `machine.resolve_device`)."""
    path = resolve_checkpoint(checkpoint)
    net, config, state = load_depth_net(path, device)
    return LoadedDepthNet(path, device, net, config, state)
