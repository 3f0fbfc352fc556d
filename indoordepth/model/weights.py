"""Weights files: torch.load without running code, and state dicts that must fit a network exactly.

`load_weights` opens a file torch.save wrote (zip or the pre-1.6 format) with weights_only=True:
tensors and plain containers only, no pickled code. `load_state_strict` loads a state dict only
if it has every key of the network, no other, and the same shapes. Both raise WeightsError, one
line naming the file; neither ever advises an unsafe load.
"""

from __future__ import annotations

import pickle
import re
import struct
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from indoordepth.errors import IndoorDepthError

# How torch.save's pre-1.6 format begins: its magic number pickled with protocol 2 (the STOP opcode dropped).
_LEGACY_MAGIC = pickle.dumps(torch.serialization.MAGIC_NUMBER, protocol=2)[:-1]
_LISTED = 5


class WeightsError(IndoorDepthError):
    """A weights file that is missing, not torch.save's, holds code, or does not fit the network."""


def _is_torch_file(path: Path) -> bool:
    """Whether `path` starts as a file torch.save wrote: a zip archive or the legacy magic number."""
    with open(path, "rb") as f:
        start = f.read(len(_LEGACY_MAGIC))
    return start == _LEGACY_MAGIC or zipfile.is_zipfile(path)


def _load_failure(err: Exception) -> str:
    """Why torch.load(weights_only=True) refused a file, in a few words (torch's own text spans lines)."""
    text = " ".join(str(err).split())
    found = re.search(r"GLOBAL (\S+)", text) if isinstance(err, pickle.UnpicklingError) else None
    if found:
        return f"it holds Python objects besides tensors, e.g. {found.group(1)}; refused: loading it could run code"
    if isinstance(err, (EOFError, struct.error)) or "EOF" in text or "truncated" in text:
        return "it ends early: a partial file"
    if isinstance(err, pickle.UnpicklingError):
        return "its pickled data is damaged or holds more than tensors"
    return f"{type(err).__name__}: {text.split('. ')[0].rstrip('.') or 'no details'}"


def load_weights(path: Path, kind: str) -> Any:
    """What the torch.save file `path` holds, loaded onto the CPU with weights_only=True.

    kind names the file in the errors: 'checkpoint' gives "X: no such checkpoint",
    "X: not a checkpoint (not a file written by torch.save)", "X: not a checkpoint this code can load (…)".
    """
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"{path}: no such {kind}")
    try:
        torch_file = _is_torch_file(path)
    except OSError as err:
        raise WeightsError(f"{path}: cannot read ({err.strerror or err})") from None
    if not torch_file:
        raise WeightsError(f"{path}: not a {kind} (not a file written by torch.save)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises several types for damaged or foreign files
        raise WeightsError(f"{path}: not a {kind} this code can load ({_load_failure(err)})") from err


def load_state_dict_file(path: Path) -> dict[str, Any]:
    """A state dict file (torchvision's, the authors'), safely loaded; WeightsError if it is not a mapping of names."""
    state = load_weights(path, "PyTorch weights file")
    if not isinstance(state, Mapping) or not all(isinstance(k, str) for k in state):
        raise WeightsError(f"{path}: does not hold a state dict (a mapping of names to tensors)")
    return dict(state)


def _listing(items: list[str]) -> str:
    more = f" and {len(items) - _LISTED} more" if len(items) > _LISTED else ""
    return ", ".join(items[:_LISTED]) + more


def check_state(expected: Mapping[str, Tensor], state: Mapping[str, Any], subject: str) -> None:
    """Raise WeightsError unless `state` has exactly `expected`'s keys, each a tensor of the expected shape.

    The one line: "`subject` — missing: …; unexpected: …; not tensors: …; shape mismatch: …".
    """
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    common = sorted(set(expected) & set(state))
    not_tensors = [k for k in common if not isinstance(state[k], Tensor)]
    shapes = [
        f"{k} {tuple(state[k].shape)} in the file, {tuple(expected[k].shape)} in the model"
        for k in common
        if k not in not_tensors and state[k].shape != expected[k].shape
    ]
    parts = [
        f"{label}: {_listing(keys)}"
        for label, keys in (
            ("missing", missing),
            ("unexpected", unexpected),
            ("not tensors", not_tensors),
            ("shape mismatch", shapes),
        )
        if keys
    ]
    if parts:
        raise WeightsError(f"{subject} — {'; '.join(parts)}")


def load_state_strict(module: nn.Module, state: Mapping[str, Any], subject: str) -> None:
    """module.load_state_dict(state) after `check_state`: nothing missing, extra or mis-shaped is dropped silently."""
    check_state(module.state_dict(), state, subject)
    module.load_state_dict(state)
