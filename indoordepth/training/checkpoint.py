"""Checkpoints: one complete, atomically written dict, loaded without running code.

A training checkpoint (`RUN/checkpoints/last.pt`) holds both networks, optimiser, scheduler,
grad scaler, epoch, step, the position inside the epoch, the RNG states, the resolved config and
the data's checksums. An exported model (`indoor-train export`) holds the depth net and config
only. Both load with `torch.load(weights_only=True)`: plain tensors and containers, no pickled code.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import torch
from torch import nn

from indoordepth.model.depth_net import DepthNet
from indoordepth.provenance import atomic_write_bytes, git_commit, package_version
from indoordepth.training.config import ConfigError, TrainConfig, config_from_dict

TRAINING_FORMAT = "indoordepth-training-checkpoint"
EXPORT_FORMAT = "indoordepth-depth-model"
VERSION = 1


class CheckpointError(Exception):
    """A checkpoint that is missing, unreadable, of another format, or that does not match the code."""


def save(path: Path, state: dict[str, Any]) -> None:
    """torch.save to a temporary file, then rename: a crash never leaves half a checkpoint."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    atomic_write_bytes(Path(path), buffer.getvalue())


def load(path: Path) -> dict[str, Any]:
    """A checkpoint dict, loaded with weights_only=True onto the CPU."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # unpickling errors of any kind: not a checkpoint we can trust
        raise CheckpointError(f"{path}: not a loadable checkpoint ({type(err).__name__}: {err})") from err
    if not isinstance(state, dict) or state.get("format") not in (TRAINING_FORMAT, EXPORT_FORMAT):
        raise CheckpointError(f"{path}: not an indoordepth checkpoint")
    if state.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {state.get('version')}, this code reads {VERSION}")
    return state


def load_state_strict(module: nn.Module, state_dict: dict[str, torch.Tensor], what: str, path: Path) -> None:
    """load_state_dict that names missing, unexpected and mis-shaped keys instead of dropping them."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(own))
    shapes = sorted(k for k in set(own) & set(state_dict) if own[k].shape != state_dict[k].shape)
    if missing or unexpected or shapes:
        parts = []
        for label, keys in (("missing", missing), ("unexpected", unexpected), ("shape mismatch", shapes)):
            if keys:
                parts.append(f"{label}: {', '.join(keys[:5])}{' …' if len(keys) > 5 else ''} ({len(keys)})")
        raise CheckpointError(f"{path}: {what} does not match the code — {'; '.join(parts)}")
    module.load_state_dict(state_dict)


def checkpoint_config(state: dict[str, Any], path: Path) -> TrainConfig:
    try:
        return config_from_dict(state["config"])
    except (KeyError, TypeError, ConfigError) as err:
        raise CheckpointError(f"{path}: checkpoint config is unusable ({err})") from err


def rng_state() -> dict[str, Any]:
    state: dict[str, Any] = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])


def provenance() -> dict[str, str]:
    return {"package_version": package_version(), "git_commit": git_commit()}


def export_depth_model(checkpoint: Path, out: Path) -> dict[str, Any]:
    """Write the depth net's weights and the config of a training checkpoint (loads anywhere, no CUDA)."""
    state = load(checkpoint)
    if state["format"] != TRAINING_FORMAT:
        raise CheckpointError(f"{checkpoint}: already an exported model")
    config = checkpoint_config(state, checkpoint)
    export = {"format": EXPORT_FORMAT, "version": VERSION, "config": config.to_dict(),
              "depth_net": state["depth_net"], "step": state["step"], "epoch": state["epoch"],
              "dataset_sha256": state.get("dataset_sha256", []), **provenance()}
    save(out, export)
    return export


def load_depth_net(path: Path, device: torch.device | str = "cpu") -> tuple[DepthNet, TrainConfig, dict[str, Any]]:
    """The depth net of a training checkpoint or an exported model, in eval mode on `device`."""
    state = load(path)
    config = checkpoint_config(state, path)
    net = DepthNet(config.num_layers)
    if "depth_net" not in state:
        raise CheckpointError(f"{path}: no depth_net weights in the checkpoint")
    load_state_strict(net, state["depth_net"], "depth_net", path)
    net.eval().to(device)
    return net, config, state


def run_checkpoint_path(run_dir: Path) -> Path:
    return Path(run_dir) / "checkpoints" / "last.pt"


def resolve_checkpoint(path: Path) -> Path:
    """A run folder means its last checkpoint; a file is itself."""
    path = Path(path)
    return run_checkpoint_path(path) if path.is_dir() else path

