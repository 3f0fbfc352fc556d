"""Scoring a disparity predictor on a test set: batched inference on any device, every image scored by its
protocol (`indoordepth.evaluate.protocols`), baselines on the same images and pixels."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor
from tqdm import tqdm

from indoordepth.errors import IndoorDepthError
from indoordepth.evaluate.protocols import Protocol, Score
from indoordepth.inference.network_input import to_unit_float
from indoordepth.pipeline.testset_reader import TestSet


class EvalError(IndoorDepthError):
    """An evaluation that cannot run as asked: an output folder that is a file, no image the protocol can score."""


# predict_disparity(images (B, 3, H, W) float in [0, 1], K (B, 3, 3) at H×W) → (B, 1, H, W) disparity.
Predictor = Callable[[Tensor, Tensor], Tensor]
# on_scored(index, predicted frame depth, its score, the image) for every image with a valid pixel.
OnScored = Callable[[int, np.ndarray, Score, np.ndarray], None]


@dataclass
class ImageRow:
    """The score of one test image; metrics and scale are None when it has no valid GT pixel."""

    name: str
    index: int
    valid_pixels: int
    scale: float | None
    metrics: dict[str, float] | None


@dataclass
class Scores:
    """Every image's row, and each baseline's metrics on the images the model scored, in test-set order."""

    rows: list[ImageRow] = field(default_factory=list)
    baselines: dict[str, list[dict[str, float]]] = field(default_factory=dict)


def _network_input(protocol: Protocol, images: np.ndarray, device: torch.device) -> Tensor:
    """(B, 480, 640, 3) uint8 frames → (B, 3, H, W) float in [0, 1] at input_size on `device`."""
    prepared = torch.from_numpy(np.stack([protocol.prepare_input(im) for im in images]))
    return to_unit_float(prepared.to(device))


def _predict_depth(predict_disparity: Predictor, protocol: Protocol, batch: Tensor, K: Tensor) -> np.ndarray:
    """Network input (B, 3, H, W) and its K (B, 3, 3) → (B, H, W) float32 depth at prediction_size."""
    width, height = protocol.input_size
    with torch.inference_mode():
        disparity = predict_disparity(batch, K.clone())
        if tuple(disparity.shape) != (len(batch), 1, height, width):
            raise ValueError(
                f"predict_disparity returned shape {tuple(disparity.shape)}, expected {(len(batch), 1, height, width)}"
            )
        return protocol.disparity_to_depth(disparity).cpu().numpy()


@dataclass(frozen=True)
class Scorer:
    """A predictor and its baselines, scored on one open test set under one protocol on `device`."""

    predict_disparity: Predictor
    baselines: Mapping[str, Predictor]
    testset: TestSet
    testset_path: Path
    protocol: Protocol
    device: torch.device

    def score(self, batch_size: int, progress: bool, on_scored: OnScored) -> Scores:
        """Every image scored, `batch_size` at a time, with a progress bar unless not `progress`."""
        scores = Scores(baselines={key: [] for key in self.baselines})
        total = len(self.testset)
        bar = tqdm(total=total, unit="image", desc=f"eval {self.protocol.name}", disable=not progress)
        for first in range(0, total, batch_size):
            last = min(first + batch_size, total)
            self._score_batch(first, last, scores, on_scored)
            bar.update(last - first)
        bar.close()
        return scores

    def _score_batch(self, first: int, last: int, scores: Scores, on_scored: OnScored) -> None:
        """Images first … last − 1 predicted in one batch (each with its own K) and scored into `scores`."""
        testset, proto = self.testset, self.protocol
        images = testset.images[first:last]
        gts = testset.depths[first:last]
        batch = _network_input(proto, images, self.device)
        Ks = np.stack([proto.network_intrinsics(testset.image_intrinsics(i)) for i in range(first, last)])
        K_batch = torch.as_tensor(Ks, dtype=torch.float32, device=self.device)
        depths = _predict_depth(self.predict_disparity, proto, batch, K_batch)
        baseline_depths = {
            key: _predict_depth(predictor, proto, batch, K_batch) for key, predictor in self.baselines.items()
        }
        for b, i in enumerate(range(first, last)):
            if not np.isfinite(depths[b]).all():
                raise EvalError(
                    f"{testset.names[i]} (image {i} of {self.testset_path}): the model predicts "
                    "non-finite depth (NaN or inf); it cannot be scored (a diverged run?)"
                )
            pred = proto.frame_depth(depths[b])
            score = proto.score(gts[b], pred)
            scores.rows.append(ImageRow(testset.names[i], int(testset.indices[i]), *score))
            if score.metrics is None:
                continue
            for key, baseline in baseline_depths.items():
                scored_baseline = proto.score(gts[b], proto.frame_depth(baseline[b])).metrics
                assert scored_baseline is not None  # the same valid pixels as the model's score
                scores.baselines[key].append(scored_baseline)
            on_scored(i, pred, score, images[b])
