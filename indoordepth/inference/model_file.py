"""The .pt model file: one complete, atomically written dict, loaded without running code.

Two formats share it. A training checkpoint (`RUN/checkpoints/last.pt`; with --keep-checkpoints also
`step_NNNNNNN.pt`, training/checkpoint.py) holds both networks, optimiser, grad scaler, epoch, step,
the position inside the epoch, the RNG states, the resolved config and the data's checksums. An
exported model holds the depth net and config; `indoor-train export` writes nothing else,
`indoor-train import-authors` (training/authors.py) adds the pose net when the authors' folder has one
("pose_net", optional) and a "source" entry with the files' sha256s. Both load with
`torch.load(weights_only=True)`: plain tensors and containers, no pickled code. Every file `save` writes
carries "content_sha256", the sha256 of each other entry it holds (`content_sha256`: the weights, optimiser
and RNG tensors by dtype, shape and bytes, the config and counters by value), which `load` checks: a file
with flipped bits is refused in one line instead of predicting another depth. Evaluation and prediction
skip the entries they do not read (a training checkpoint's optimiser, pose net, RNG: `TRAINING_ONLY`), so a
run folder loads for them at the cost of hashing its depth net (0.06 s for ResNet-18). A file written before the
checksum existed loads with a note saying how to add it (export it again). A run folder stands for
its last checkpoint (`resolve_checkpoint`). `open_depth_net` loads the depth net that evaluation and
prediction run, with the config the file carries (`checkpoint_config`).
"""

from __future__ import annotations

import hashlib
import io
import sys
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from indoordepth import __version__
from indoordepth.config import ConfigError, TrainConfig, config_from_dict
from indoordepth.files import atomic_write_bytes, check_replace, lock_holder
from indoordepth.inference.model_size import size_bound_problem
from indoordepth.model.depth_net import DepthNet
from indoordepth.model.weights import WeightsError, load_state_strict, load_weights
from indoordepth.provenance import git_commit

TRAINING_FORMAT = "indoordepth-training-checkpoint"
EXPORT_FORMAT = "indoordepth-depth-model"
VERSION = 1
CHECKSUM = "content_sha256"
# The entries of a training checkpoint that evaluation and prediction do not read (their checksums unchecked there).
TRAINING_ONLY = ("pose_net", "optimizer", "scaler", "rng")


class CheckpointError(WeightsError):
    """A checkpoint of another format or version, or with an unusable config (the file itself: WeightsError)."""


def _digest(value: Any, sha: Any) -> None:
    """Feed `value` to `sha`: mappings by sorted key, sequences in order, tensors by dtype, shape and bytes."""
    if isinstance(value, torch.Tensor):
        tensor = value.detach().cpu().contiguous()
        sha.update(f"T{tensor.dtype}{tuple(tensor.shape)}".encode())
        sha.update(tensor.reshape(-1).view(torch.uint8).numpy().data)
    elif isinstance(value, Mapping):
        sha.update(f"M{len(value)}".encode())
        for key in sorted(value, key=repr):
            sha.update(f"K{key!r}".encode())
            _digest(value[key], sha)
    elif isinstance(value, (list, tuple)):
        sha.update(f"L{len(value)}".encode())
        for item in value:
            _digest(item, sha)
    else:
        sha.update(f"V{type(value).__name__}:{value!r}".encode())


def entry_sha256(value: Any) -> str:
    """sha256 of one entry of a model file (about 1 GB/s)."""
    sha = hashlib.sha256()
    _digest(value, sha)
    return sha.hexdigest()


def content_sha256(state: Mapping[str, Any]) -> dict[str, str]:
    """What a model file's CHECKSUM entry holds: the `entry_sha256` of each of its other entries, by name."""
    return {key: entry_sha256(value) for key, value in state.items() if key != CHECKSUM}


def serialize(state: dict[str, Any]) -> bytes:
    """The bytes torch.save writes for `state` with its CHECKSUM added (the same state, the same bytes)."""
    buffer = io.BytesIO()
    torch.save({**state, CHECKSUM: content_sha256(state)}, buffer)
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


def load(path: Path, unread: Collection[str] = ()) -> dict[str, Any]:
    """A checkpoint dict, loaded with weights_only=True onto the CPU (WeightsError if the file is not one).

    Its CHECKSUM must name its entries and match each, but those in `unread`, which the caller does not
    use (CheckpointError: a damaged file); a file without one, written before the checksum existed, loads
    with a note on stderr.
    """
    if Path(path).suffix.lower() == ".onnx" and Path(path).is_file():
        raise CheckpointError(
            f"{path}: an ONNX model; this command takes a run folder, a training checkpoint or a .pt "
            "export (indoor-train export RUN model.pt)"
        )
    state = load_weights(path, "checkpoint")
    if not isinstance(state, dict) or state.get("format") not in (TRAINING_FORMAT, EXPORT_FORMAT):
        raise CheckpointError(f"{path}: not an indoordepth checkpoint")
    if state.get("version") != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {state.get('version')}, this code reads {VERSION}")
    recorded = state.get(CHECKSUM)
    if recorded is None:
        print(
            f"note: {path}: written before model files carried a checksum ({CHECKSUM}), so damage to it "
            "cannot be detected; export it again (indoor-train export) to add one",
            file=sys.stderr,
        )
    elif not _matches(recorded, state, unread):
        raise CheckpointError(
            f"{path}: damaged: its content does not match the checksum it was written with ({CHECKSUM}); "
            "copy it again, or export it again from its run"
        )
    return state


def _matches(recorded: Any, state: Mapping[str, Any], unread: Collection[str]) -> bool:
    """Whether a CHECKSUM entry names `state`'s other entries and matches each of them not in `unread`."""
    if not isinstance(recorded, dict) or set(recorded) != set(state) - {CHECKSUM}:
        return False
    return all(recorded[key] == entry_sha256(state[key]) for key in recorded if key not in unread)


def provenance() -> dict[str, str]:
    return {"package_version": __version__, "git_commit": git_commit()}


# The flock a training holds on its run folder, holding its pid (training/run_folder.py).
RUN_LOCK = ".lock"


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
    pid = lock_holder(path / RUN_LOCK)
    if pid is not None:
        raise CheckpointError(
            f"{path}: a training is running in this run folder (pid {pid or '?'}) and has written no "
            "checkpoint yet; give it again after its first checkpoint (--checkpoint-every steps) or once it stops"
        )
    if (path / "config.json").is_file():
        raise CheckpointError(
            f"{path}: a run folder whose training stopped before its first checkpoint (no checkpoints/last.pt): "
            "nothing to load; run its training again (indoor-train SHARD_DIR... --run with the same options)"
        )
    raise CheckpointError(
        f"{path}: a folder without a checkpoint (no checkpoints/last.pt or last.pt in it); give a "
        "run folder, a training checkpoint or an exported model (.pt)"
    )


def checkpoint_config(state: dict[str, Any], path: Path) -> TrainConfig:
    try:
        config = config_from_dict(state["config"])
    except (KeyError, TypeError, ConfigError) as err:
        raise CheckpointError(f"{path}: checkpoint config is unusable ({err})") from err
    problem = size_bound_problem(config.data.image_width, config.data.image_height)
    if problem is not None:
        raise CheckpointError(f"{path}: its config's network size (data.image_width, image_height) {problem}")
    return config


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
    (from `devices.resolve_device`)."""
    path = resolve_checkpoint(checkpoint)
    net, config, state = load_depth_net(path, device)
    return LoadedDepthNet(path, device, net, config, state)
