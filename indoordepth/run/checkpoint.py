"""The run on disk's .pt file: one complete, atomically written dict, loaded without running code.

Two formats share it. A training checkpoint (`RUN/checkpoints/last.pt`; with --keep-checkpoints also
`step_NNNNNNN.pt`) holds both networks, optimiser, grad scaler, epoch, step, the position inside the
epoch, the RNG states, the resolved config and the data's checksums (`save_training`, `load_training`).
An exported model holds the depth net and config; `indoor-train export` writes nothing else
(`export_depth_model`), `indoor-train import-authors` (training/authors.py) adds the pose net when the
authors' folder has one ("pose_net", optional) and a "source" entry with the files' sha256s. Both load with
`torch.load(weights_only=True)`: plain tensors and containers, no pickled code. Every file `save` writes
carries "content_sha256", the sha256 of each other entry it holds (`content_sha256`: the weights, optimiser
and RNG tensors by dtype, shape and bytes, the config and counters by value), which `load` checks: a file
with flipped bits is refused in one line instead of predicting another depth. Evaluation and prediction
skip the entries they do not read (a training checkpoint's optimiser, pose net, RNG: `TRAINING_ONLY`), so a
run folder loads for them at the cost of hashing its depth net (0.06 s for ResNet-18). A file written before the
checksum existed loads with a note saying how to add it (export it again). A run folder stands for
its last checkpoint (`resolve_checkpoint`); either format carries its config (`checkpoint_config`), and a
new run starts from a file's networks (`init_networks`).
"""

from __future__ import annotations

import hashlib
import io
import os
import shutil
import sys
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from indoordepth import __version__
from indoordepth.config import ConfigError, ModelConfig, TrainConfig, config_from_dict, network_options
from indoordepth.files import atomic_path, atomic_write_bytes, check_replace, lock_holder
from indoordepth.inference.model_size import size_bound_problem
from indoordepth.model.weights import WeightsError, load_state_strict, load_weights
from indoordepth.provenance import git_commit, sha256_file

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


# The flock a training holds on its run folder, holding its pid (run/folder.py).
RUN_LOCK = ".lock"


def run_checkpoint_path(run_dir: Path) -> Path:
    return Path(run_dir) / "checkpoints" / "last.pt"


def running_training(run_dir: Path) -> str | None:
    """The pid (as RUN/.lock holds it, "?" if it holds none) of the training running in `run_dir`, None if none is."""
    holder = lock_holder(Path(run_dir) / RUN_LOCK)
    return None if holder is None else holder or "?"


def resolve_checkpoint(path: Path) -> Path:
    """A run folder means its last checkpoint, RUN/checkpoints/last.pt, and so does RUN/checkpoints; a file is
    itself. CheckpointError for a folder that is neither."""
    path = Path(path)
    if not path.is_dir():
        return path
    for candidate in (run_checkpoint_path(path), path / "last.pt"):
        if candidate.is_file():
            return candidate
    pid = running_training(path)
    if pid is not None:
        raise CheckpointError(
            f"{path}: a training is running in this run folder (pid {pid}) and has written no "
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


@dataclass
class TrainState:
    """What a run resumes from: both networks, optimiser, grad scaler, the counters (the learning rate
    is a function of them, `training/schedule.py`).

    The RNG streams are not held here: `save_training` takes the process's, `load_training` sets
    them. batches_done: batches of `epoch` already trained (the resume point inside the epoch).
    """

    depth_net: nn.Module
    pose_net: nn.Module
    optimizer: torch.optim.Optimizer
    scaler: torch.amp.GradScaler
    epoch: int = 0
    batches_done: int = 0
    step: int = 0
    nonfinite_skipped: int = 0


def save_training(path: Path, state: TrainState, config: TrainConfig, extras: dict[str, Any]) -> None:
    """Write a training checkpoint of `state`, the RNG streams, `config` and `extras` (provenance)."""
    save(
        path,
        {
            "format": TRAINING_FORMAT,
            "version": VERSION,
            "config": config.to_dict(),
            "depth_net": state.depth_net.state_dict(),
            "pose_net": state.pose_net.state_dict(),
            "optimizer": state.optimizer.state_dict(),
            "scaler": state.scaler.state_dict(),
            "epoch": state.epoch,
            "batches_done": state.batches_done,
            "step": state.step,
            "nonfinite_skipped": state.nonfinite_skipped,
            "rng": rng_state(),
            **extras,
            **provenance(),
        },
    )


def load_training(checkpoint: dict[str, Any], state: TrainState, path: Path) -> None:
    """Restore `state` and the RNG streams from a loaded training checkpoint (from `path`)."""
    if checkpoint["format"] != TRAINING_FORMAT:
        raise CheckpointError(f"{path}: an exported model, not a training checkpoint to resume")
    load_state_strict(state.depth_net, checkpoint["depth_net"], f"{path}: depth_net does not match the code")
    load_state_strict(state.pose_net, checkpoint["pose_net"], f"{path}: pose_net does not match the code")
    state.optimizer.load_state_dict(checkpoint["optimizer"])
    if checkpoint["scaler"]:  # empty when saved by a version whose scaler was off without fp16
        state.scaler.load_state_dict(checkpoint["scaler"])
    state.epoch, state.batches_done, state.step = checkpoint["epoch"], checkpoint["batches_done"], checkpoint["step"]
    state.nonfinite_skipped = checkpoint["nonfinite_skipped"]
    set_rng_state(checkpoint["rng"])


def rng_state() -> dict[str, Any]:
    state: dict[str, Any] = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available() and len(state["cuda"]) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all(state["cuda"])


def export_depth_model(
    checkpoint: Path, out: Path, force: bool = False, log: Callable[[str], None] = print
) -> dict[str, Any]:
    """Write the depth net's weights and the config of a training checkpoint (loads anywhere, no CUDA).

    An `out` of other content is refused unless force (`save_model_file`).
    """
    if Path(out).is_dir():
        raise CheckpointError(f"{out}: is a folder; give the file to write, e.g. {Path(out) / 'model.pt'}")
    state = load(checkpoint)
    if state["format"] != TRAINING_FORMAT:
        raise CheckpointError(f"{checkpoint}: already an exported model")
    config = checkpoint_config(state, checkpoint)
    export = {
        "format": EXPORT_FORMAT,
        "version": VERSION,
        "config": config.to_dict(),
        "depth_net": state["depth_net"],
        "step": state["step"],
        "epoch": state["epoch"],
        "dataset_sha256": state.get("dataset_sha256", []),
        **provenance(),
    }
    save_model_file(out, export, force, log)
    return export


def init_networks(path: Path, depth_net: nn.Module, pose_net: nn.Module, model: ModelConfig) -> dict[str, Any]:
    """Load every network a training checkpoint or an export holds (strict shapes) for a new run.

    The options that define the file's networks (`network_options`) must equal `model`'s. Returns
    what run.json records: path, sha256, format, networks and, for an import of the authors'
    weights, its "source". A run folder means its last checkpoint.
    """
    path = resolve_checkpoint(path)
    state = load(path)
    file_config = checkpoint_config(state, path)
    if "depth_net" not in state:
        raise CheckpointError(f"{path}: no depth_net weights in the checkpoint")
    networks = ["depth_net"] + (["pose_net"] if "pose_net" in state else [])
    defining = network_options("depth_net") + (network_options("pose_net") if "pose_net" in state else ())
    for name in dict.fromkeys(defining):
        theirs, ours = getattr(file_config.model, name), getattr(model, name)
        if theirs != ours:
            raise CheckpointError(
                f"{path}: its networks have {name} {theirs!r}, this run {ours!r} "
                f"(set --{name.replace('_', '-')} {theirs})"
            )
    load_state_strict(depth_net, state["depth_net"], f"{path}: depth_net does not match the code")
    if "pose_net" in state:
        load_state_strict(pose_net, state["pose_net"], f"{path}: pose_net does not match the code")
    record = {
        "path": str(Path(path).resolve()),
        "sha256": sha256_file(path),
        "format": state["format"],
        "networks": networks,
    }
    if "source" in state:
        record["source"] = state["source"]
    return record


def kept_checkpoint_path(run_dir: Path, step: int) -> Path:
    return Path(run_dir) / "checkpoints" / f"step_{step:07d}.pt"


def keep_copy(last: Path, step: int) -> Path:
    """Keep the checkpoint just written to `last` (RUN/checkpoints/last.pt) as step_NNNNNNN.pt beside it:
    a hard link where the file system allows one (last.pt is replaced by a rename, never rewritten), else a copy."""
    kept = kept_checkpoint_path(last.parent.parent, step)
    kept.unlink(missing_ok=True)
    try:
        os.link(last, kept)
    except OSError:
        with atomic_path(kept) as tmp:
            shutil.copyfile(last, tmp)
    return kept
