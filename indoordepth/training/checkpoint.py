"""Training checkpoints: what a run saves and resumes from, and the networks a new run starts from.

A training checkpoint (`RUN/checkpoints/last.pt`; with --keep-checkpoints also `step_NNNNNNN.pt`) and an
exported model are the two formats of one .pt file, which `inference/model_file.py` reads and writes. This
module saves and resumes a run's state (`save_training`, `load_training`), exports its depth net
(`export_depth_model`), starts a new run from a file's networks (`init_networks`), and reads the config
either format carries through `inference/model_file.py` (`checkpoint_config`).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from indoordepth.config import TrainConfig, network_options
from indoordepth.files import atomic_path
from indoordepth.inference.model_file import (
    EXPORT_FORMAT,
    TRAINING_FORMAT,
    VERSION,
    CheckpointError,
    checkpoint_config,
    load,
    provenance,
    resolve_checkpoint,
    save,
    save_model_file,
)
from indoordepth.model.weights import load_state_strict
from indoordepth.provenance import sha256_file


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


def init_networks(path: Path, depth_net: nn.Module, pose_net: nn.Module, config: TrainConfig) -> dict[str, Any]:
    """Load every network a training checkpoint or an export holds (strict shapes) for a new run.

    The options that define the file's networks (`network_options`) must equal `config`'s. Returns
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
        theirs, ours = getattr(file_config.model, name), getattr(config.model, name)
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
