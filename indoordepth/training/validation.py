"""Validation during training: the depth net scored on shards that carry depth, by the shards protocol."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from indoordepth.evaluate.protocols import shards_protocol
from indoordepth.inference import colour_depth, network_disparity
from indoordepth.provenance import atomic_write_bytes
from indoordepth.training.config import TrainConfig
from indoordepth.training.dataset import ShardDataset, make_loader
from indoordepth.training.runtime import Runtime, prepare_batch

MAX_BATCH_SIZE = 8  # validation batches: at most the training batch size, this, and val_samples
MIN_VALID_PIXELS = 10  # an image with fewer valid ground-truth pixels is left out of the means
STRIP_ROWS = 4  # the PNG strip: image | median-scaled prediction | ground truth, for the first images


@torch.no_grad()
def validate(depth_net: nn.Module, dataset: ShardDataset, config: TrainConfig, runtime: Runtime,
             png: Path | None) -> dict[str, float]:
    """Mean `shards_protocol` metrics of the first `config.val_samples` samples (`val_abs_rel`, …) and a PNG strip."""
    protocol = shards_protocol((config.image_width, config.image_height))
    depth_net.eval()
    loader = make_loader(dataset, batch_size=min(config.batch_size, MAX_BATCH_SIZE, config.val_samples),
                         shuffle=False, num_workers=0, seed=config.seed, drop_last=False)
    loader.sampler.set_epoch(0)
    rows, strip = [], []
    for batch in loader:
        batch = prepare_batch(batch, config, runtime)
        disparity = network_disparity(depth_net, batch.target, batch.K, runtime.amp_dtype)
        depth = protocol.disparity_to_depth(disparity).cpu().numpy()
        for i in range(len(batch)):
            gt = batch.depth[i, 0].cpu().numpy()
            score = protocol.score(gt, depth[i])
            if score.valid_pixels < MIN_VALID_PIXELS:
                continue
            rows.append(score.metrics)
            if len(strip) < STRIP_ROWS:
                image = (batch.target[i].permute(1, 2, 0).cpu().numpy() * 255).astype(np.uint8)
                strip.append(np.concatenate([image, colour_depth(np.where(gt > 0, depth[i] * score.scale, 0)),
                                             colour_depth(gt)], axis=1))
        if len(rows) >= config.val_samples:
            break
    depth_net.train()
    if png is not None and strip:
        ok, encoded = cv2.imencode(".png", np.concatenate(strip, axis=0)[..., ::-1])
        if ok:
            atomic_write_bytes(png, encoded.tobytes())
    if not rows:
        return {}
    return {f"val_{k}": float(np.mean([r[k] for r in rows])) for k in rows[0]} | {"val_images": len(rows)}
