"""Weights files (indoordepth/model/weights.py) through every public loader: a checkpoint, --encoder-weights,
the authors' files. Foreign or code-holding files are refused in one line that never advises an unsafe load."""

from __future__ import annotations

import os
import pickle
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch

from indoordepth.model.resnet import ResnetEncoder, load_imagenet_weights
from indoordepth.model.weights import WeightsError, check_state
from indoordepth.run import checkpoint as ckpt
from indoordepth.training.authors import import_authors

# (name the errors give the file, where a test writes the file, the public loader that reads it)
LOADERS: dict[str, tuple[str, str, Callable[[Path], object]]] = {
    "checkpoint": ("checkpoint", "model.pt", ckpt.load),
    "encoder-weights": (
        "PyTorch weights file",
        "resnet18.pth",
        lambda path: load_imagenet_weights(ResnetEncoder(18), path),
    ),
    "authors": (
        "PyTorch weights file",
        "weights_29/encoder.pth",
        lambda path: import_authors(path.parent, path.parent.parent / "out.pt"),
    ),
}


class NotAWeight:
    """Pickled by torch.save as a class reference, which weights_only=True refuses."""


class RunsCode:
    """Unpickling it runs a shell command (touching the file `marker`)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Callable[[str], int], tuple[str]]:
        return os.system, (f"touch {self.marker}",)


def refusal(name: str, tmp_path: Path, write: Callable[[Path], None]) -> tuple[Path, str]:
    """(the file, the one line its loader raised) after `write` made the file."""
    kind, relative, read = LOADERS[name]
    path = tmp_path / relative
    path.parent.mkdir(parents=True, exist_ok=True)
    write(path)
    with pytest.raises(WeightsError) as caught:
        read(path)
    message = str(caught.value)
    assert "\n" not in message and "weights_only" not in message and len(message) < 300 + len(str(path)), message
    return path, message


@pytest.mark.parametrize("name", LOADERS)
def test_random_bytes_are_not_a_weights_file(name: str, tmp_path: Path) -> None:
    noise = np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes()
    path, message = refusal(name, tmp_path, lambda p: p.write_bytes(noise))
    assert message == f"{path}: not a {LOADERS[name][0]} (not a file written by torch.save)"


@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
@pytest.mark.parametrize("name", LOADERS)
def test_a_file_holding_python_objects_is_refused_as_possibly_running_code(
    name: str, legacy: bool, tmp_path: Path
) -> None:
    path, message = refusal(
        name,
        tmp_path,
        lambda p: torch.save(
            {"conv1.weight": torch.zeros(1), "extra": NotAWeight()}, p, _use_new_zipfile_serialization=not legacy
        ),
    )
    assert message == (
        f"{path}: not a {LOADERS[name][0]} this code can load (it holds Python objects besides "
        f"tensors, e.g. {__name__}.NotAWeight; refused: loading it could run code)"
    )


@pytest.mark.parametrize("name", LOADERS)
def test_a_pickle_that_would_run_code_runs_nothing(name: str, tmp_path: Path) -> None:
    marker = tmp_path / "ran"
    raw_path, raw = refusal(name, tmp_path / "raw", lambda p: p.write_bytes(pickle.dumps(RunsCode(marker))))
    assert raw == f"{raw_path}: not a {LOADERS[name][0]} (not a file written by torch.save)"
    saved_path, saved = refusal(name, tmp_path / "saved", lambda p: torch.save({"x": RunsCode(marker)}, p))
    assert saved.startswith(f"{saved_path}: not a {LOADERS[name][0]} this code can load (it holds Python objects")
    assert f"e.g. {os.system.__module__}.system; refused" in saved
    assert not marker.exists()


@pytest.mark.parametrize("keep", [0.001, 0.5], ids=["in-the-pickle", "in-the-tensors"])
@pytest.mark.parametrize("name", LOADERS)
def test_a_truncated_legacy_file_is_told_to_be_partial(name: str, keep: float, tmp_path: Path) -> None:
    def truncated(path: Path) -> None:
        torch.save({"conv1.weight": torch.zeros(64, 3, 7, 7)}, path, _use_new_zipfile_serialization=False)
        data = path.read_bytes()
        path.write_bytes(data[: int(len(data) * keep)])

    path, message = refusal(name, tmp_path, truncated)
    assert message == f"{path}: not a {LOADERS[name][0]} this code can load (it ends early: a partial file)"


def test_a_state_that_does_not_fit_names_every_kind_of_mismatch_in_one_line() -> None:
    expected = {f"k{i}": torch.zeros(3) for i in range(8)}
    state = {"k0": torch.zeros(2), "k1": 7, "extra": torch.zeros(1)}
    with pytest.raises(WeightsError) as caught:
        check_state(expected, state, "model.pt: depth_net does not match the code")
    assert str(caught.value) == (
        "model.pt: depth_net does not match the code — missing: k2, k3, k4, k5, k6 and 1 "
        "more; unexpected: extra; not tensors: k1; shape mismatch: k0 (2,) in the file, (3,) "
        "in the model"
    )
    check_state(expected, dict(expected), "fits")
