"""Validation during training: the depth net scored on shards that carry depth, by the shards protocol."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from indoordepth.errors import TrainingError
from indoordepth.evaluate.protocols import shards_protocol
from indoordepth.files import atomic_write_bytes
from indoordepth.inference.disparity import network_disparity
from indoordepth.pictures import colour_depth
from indoordepth.training.dataset import ShardDataset, loader_sampler, make_loader
from indoordepth.training.runtime import Placement

MAX_BATCH_SIZE = 8  # validation batches: at most the training batch size, this, and val_samples
MIN_VALID_PIXELS = 10  # an image with fewer valid ground-truth pixels is left out of the means
STRIP_ROWS = 4  # the PNG strip: image | median-scaled prediction | ground truth, for the first images


@torch.no_grad()
def validation_metrics(
    depth_net: nn.Module,
    dataset: ShardDataset,
    network_size: tuple[int, int],
    num_samples: int,
    batch_size: int,
    placement: Placement,
    png: Path | None,
) -> dict[str, float]:
    """Mean `shards_protocol` metrics (`val_abs_rel`, …) of the first `num_samples` samples, predicted
    at `network_size` (W, H) through the inference path, and a PNG strip of the first ones.

    TrainingError if the net predicts non-finite depth (a diverged run: no metric would mean anything).
    """
    depth_net.eval()
    try:
        loader = _in_order(dataset, min(batch_size, MAX_BATCH_SIZE, num_samples))
        rows, strip = _scored(depth_net, loader, network_size, num_samples, placement)
    finally:
        depth_net.train()
    if png is not None and strip:
        ok, encoded = cv2.imencode(".png", np.concatenate(strip, axis=0)[..., ::-1])
        if ok:
            atomic_write_bytes(png, encoded.tobytes())
    if not rows:
        return {}
    return {f"val_{k}": float(np.mean([r[k] for r in rows])) for k in rows[0]} | {"val_images": len(rows)}


def _in_order(dataset: ShardDataset, batch_size: int) -> DataLoader:
    """The samples of `dataset` in order, in batches of `batch_size`, in this process."""
    loader = make_loader(dataset, batch_size=batch_size, shuffle=False, num_workers=0, seed=0, drop_last=False)
    loader_sampler(loader).set_epoch(0)
    return loader


def _scored(
    depth_net: nn.Module,
    loader: DataLoader,
    network_size: tuple[int, int],
    num_samples: int,
    placement: Placement,
) -> tuple[list[dict[str, float]], list[np.ndarray]]:
    """The metrics of each scored image of `loader`, and the PNG strip's rows (`validation_metrics`)."""
    rows: list[dict[str, float]] = []
    strip: list[np.ndarray] = []
    for batch in loader:
        target, K = batch.target.to(placement.device), batch.K.to(placement.device)
        protocol = shards_protocol((target.shape[-1], target.shape[-2]))
        disparity = network_disparity(depth_net, target, K, placement.amp_dtype, network_size)
        depth = protocol.disparity_to_depth(disparity).cpu().numpy()
        if not np.isfinite(depth).all():
            raise TrainingError(
                "the depth net predicts non-finite depth (NaN or inf) on the validation images: "
                "the run has diverged (try a lower --lr)"
            )
        for i in range(len(batch)):
            gt = batch.depth[i, 0].numpy()
            score = protocol.score(gt, depth[i])
            if score.valid_pixels < MIN_VALID_PIXELS:
                continue
            assert score.metrics is not None  # it has valid pixels
            rows.append(score.metrics)
            if len(strip) < STRIP_ROWS:
                image = (batch.target[i].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
                strip.append(
                    np.concatenate(
                        [image, colour_depth(np.where(gt > 0, depth[i] * score.scale, 0)), colour_depth(gt)], axis=1
                    )
                )
        if len(rows) >= num_samples:
            break
    return rows, strip
