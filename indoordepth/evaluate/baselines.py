"""The floors every trained model is measured against, scored like a model by `evaluate`.

- constant: one depth everywhere; with the per-image median scaling of the protocols this is
  the best constant for each image.
- layout prior: no network, one depth map for every image: the per-pixel median of the training
  shards' ground-truth depth maps, each divided by its own median. It captures whatever the
  camera path makes typical (the floor at the bottom, the walk's usual view), so a model must see
  the image to beat it.

`constant_disparity` and `layout_prior_predictor` are the two as predictors, for `evaluate`'s
`baselines` (`indoor-eval --baselines`: the same images, protocol and pixels as the model's).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path

import h5py
import numpy as np
import torch
from torch import Tensor

from indoordepth.errors import IndoorDepthError
from indoordepth.evaluate.runner import EvalResult, evaluate
from indoordepth.evaluate.scoring import Predictor
from indoordepth.pipeline.manifest import load_manifest, shard_path
from indoordepth.pipeline.shards import check_shard_file

# The most training depth maps the layout prior takes its median over (evenly spaced over the dataset).
LAYOUT_PRIOR_MAPS = 1024


class BaselineError(IndoorDepthError):
    """A baseline that cannot be computed from the given data."""


def constant_disparity(images: Tensor, K: Tensor) -> Tensor:
    """Disparity 1 everywhere at the input size: median-scaled, each image's median ground-truth depth."""
    return torch.ones(images.shape[0], 1, *images.shape[2:], device=images.device)


def constant_baseline(testset: Path) -> EvalResult:
    """A constant depth on every test image, median-scaled per image."""
    return evaluate(constant_disparity, testset, progress=False)


def layout_prior_map(shard_folders: Sequence[Path]) -> np.ndarray:
    """(256, 320) float32: the per-pixel median of the training depth maps, each divided by its median.

    Shards must carry depth (`build-shards --with-depth`); pixels no map sees are 1. Of more than
    LAYOUT_PRIOR_MAPS frames, that many evenly spaced over the dataset are used, so that the memory is
    bounded (about 330 MB) whatever the dataset's size.
    """
    shards = []
    for folder in shard_folders:
        manifest = load_manifest(Path(folder))
        shards += [(Path(folder), shard_path(Path(folder), entry["file"])) for entry in manifest["shards"]]
    counts = []
    for folder, path in shards:
        with h5py.File(path, "r") as f:
            check_shard_file(f, path)
            if "depth" not in f:
                raise BaselineError(f"{folder}: the shards carry no depth (build them with --with-depth)")
            counts.append(f["depth"].shape[0])
    total = sum(counts)
    chosen = (
        set(np.linspace(0, total - 1, LAYOUT_PRIOR_MAPS).round().astype(int)) if total > LAYOUT_PRIOR_MAPS else None
    )
    normalised = []
    start = 0
    for (_, path), count in zip(shards, counts, strict=True):
        rows = [i - start for i in range(start, start + count) if chosen is None or i in chosen]
        start += count
        if not rows:
            continue
        with h5py.File(path, "r") as f:
            for depth in f["depth"][rows]:
                valid = depth > 0
                if valid.any():
                    normalised.append(np.where(valid, depth / np.median(depth[valid]), np.nan).astype(np.float32))
    if not normalised:
        raise BaselineError(f"{', '.join(map(str, shard_folders))}: no depth map with a valid pixel")
    with warnings.catch_warnings():  # all-NaN pixels (never seen) warn; they become 1
        warnings.simplefilter("ignore", RuntimeWarning)
        prior = np.nanmedian(np.stack(normalised), axis=0)
    return np.nan_to_num(prior, nan=1.0).astype(np.float32)


def layout_prior_predictor(shard_folders: Sequence[Path]) -> Predictor:
    """The layout prior of the training shards as a predictor: the same disparity 1/prior for every image."""
    disparity = torch.from_numpy(1.0 / layout_prior_map(shard_folders))[None, None]

    def predict(images: Tensor, K: Tensor) -> Tensor:
        return disparity.to(images.device).expand(images.shape[0], 1, *images.shape[2:])

    return predict


def layout_prior(shard_folders: Sequence[Path], testset: Path) -> EvalResult:
    """The layout prior of the training shards on every test image."""
    return evaluate(layout_prior_predictor(shard_folders), testset, progress=False)
