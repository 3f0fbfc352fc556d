"""The .pt model file: one complete, atomically written dict, loaded without running code.

Two formats share it. A training checkpoint (`RUN/checkpoints/last.pt`; with --keep-checkpoints also
`step_NNNNNNN.pt`, training/checkpoint.py) holds both networks, optimiser, grad scaler, epoch, step,
the position inside the epoch, the RNG states, the resolved config and the data's checksums. An
exported model holds the depth net and config; `indoor-train export` writes nothing else,
`indoor-train import-authors` (training/authors.py) adds the pose net when the authors' folder has one
("pose_net", optional) and a "source" entry with the files' sha256s. Both load with
`torch.load(weights_only=True)`: plain tensors and containers, no pickled code. A run folder stands for
its last checkpoint (`resolve_checkpoint`). `open_depth_net` loads the depth net that evaluation and
prediction run, with the config the file carries (`checkpoint_config`).
"""

from __future__ import annotations

import hashlib
import io
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from indoordepth import __version__
from indoordepth.config import ConfigError, TrainConfig, config_from_dict
from indoordepth.files import atomic_write_bytes, check_replace
from indoordepth.model.depth_net import DepthNet
from indoordepth.model.weights import WeightsError, load_state_strict, load_weights
from indoordepth.provenance import git_commit

TRAINING_FORMAT = "indoordepth-training-checkpoint"
EXPORT_FORMAT = "indoordepth-depth-model"
VERSION = 1


class CheckpointError(WeightsError):
    """A checkpoint of another format or version, or with an unusable config (the file itself: WeightsError)."""


def serialize(state: dict[str, Any]) -> bytes:
    """The bytes torch.save writes for `state` (the same state, the same bytes)."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    return buffer.getvalue()


def save(path: Path, state: dict[str, Any]) -> None:
    """torch.save to a temporary file, then rename: a crash never leaves half a checkpoint."""
    atomic_write_bytes(Path(path), serialize(state))


def save_model_file(path: Path, state: dict[str, Any], force: bool, log: Callable[[str], None] = print) -> None:
    """`save` an export to OUT.pt under the writers' rule (`files.check_replace`): a file of other content
    there is refused, or with force replaced, saying so."""
    data = serialize(state)
    if check_replace(path, hashlib.sha256(data).hexdigest(), force):
        log(f"replacing {path}, which held other content (--force)")
    atomic_write_bytes(Path(path), data)


def load(path: Path) -> dict[str, Any]:
    """A checkpoint dict, loaded with weights_only=True onto the CPU (WeightsError if the file is not one)."""
    state = load_weights(path, "checkpoint")
    if not isinstance(state, dict) or state.get("format") not in (TRAINING_FORMAT, EXPORT_FORMAT):
        raise CheckpointError(f"{path}: not an indoordepth checkpoint")
    if state.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {state.get('version')}, this code reads {VERSION}")
    return state


def provenance() -> dict[str, str]:
    return {"package_version": __version__, "git_commit": git_commit()}


def run_checkpoint_path(run_dir: Path) -> Path:
    return Path(run_dir) / "checkpoints" / "last.pt"


def resolve_checkpoint(path: Path) -> Path:
    """A run folder means its last checkpoint, RUN/checkpoints/last.pt, and so does RUN/checkpoints; a file is
    itself. CheckpointError for a folder that is neither."""
    path = Path(path)
    if not path.is_dir():
        return path
    for candidate in (run_checkpoint_path(path), path / "last.pt"):
        if candidate.is_file():
            return candidate
    raise CheckpointError(
        f"{path}: a folder without a checkpoint (no checkpoints/last.pt or last.pt in it); give a "
        "run folder, a training checkpoint or an exported model (.pt)"
    )


def checkpoint_config(state: dict[str, Any], path: Path) -> TrainConfig:
    try:
        return config_from_dict(state["config"])
    except (KeyError, TypeError, ConfigError) as err:
        raise CheckpointError(f"{path}: checkpoint config is unusable ({err})") from err


def load_depth_net(path: Path, device: torch.device | str = "cpu") -> tuple[DepthNet, TrainConfig, dict[str, Any]]:
    """The depth net of a training checkpoint or an exported model, in eval mode on `device`."""
    state = load(path)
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
    (from `devices.resolve_device`)."""
    path = resolve_checkpoint(checkpoint)
    net, config, state = load_depth_net(path, device)
    return LoadedDepthNet(path, device, net, config, state)
