"""A picture of what the shards hold: per sample, the three frames, the pseudo-planes, the lines and depth."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from indoordepth.pictures import colour_depth, draw_caption, write_png
from indoordepth.pipeline.manifest import ManifestError, load_manifest
from indoordepth.pipeline.shards import ShardReader, ShardSample


def colour_labels(labels: np.ndarray) -> np.ndarray:
    """(H, W) plane labels → (H, W, 3) uint8, one fixed colour per label, black for 0 (no plane)."""
    rng = np.random.default_rng(0)
    palette = rng.integers(60, 256, size=(int(labels.max()) + 1, 3), dtype=np.uint8)
    palette[0] = 0
    return palette[labels]


def draw_lines(image: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """The segments (L, 4) drawn over a copy of the (H, W, 3) image."""
    canvas = (image // 2).copy()
    for x1, y1, x2, y2 in lines:
        cv2.line(canvas, (round(x1), round(y1)), (round(x2), round(y2)), (255, 255, 0), 1, cv2.LINE_AA)
    return canvas


def _label(image: np.ndarray, text: str) -> np.ndarray:
    out = image.copy()
    draw_caption(out, text)
    return out


def sample_row(sample: ShardSample) -> np.ndarray:
    """One row: source −, target, source +, planes, lines (and depth)."""
    tiles = [
        _label(sample.source_before, "source -"),
        _label(sample.target, sample.target_name.split("/")[0]),
        _label(sample.source_after, "source +"),
        _label(colour_labels(sample.planes), f"{int(sample.planes.max())} planes"),
        _label(draw_lines(sample.target, sample.lines), f"{len(sample.lines)} lines"),
    ]
    if sample.depth is not None:
        tiles.append(_label(colour_depth(sample.depth), "depth"))
    return np.concatenate(tiles, axis=1)


def write_preview(out_dir: Path, png: Path, num_samples: int = 4) -> int:
    """Write a PNG grid of up to `num_samples` samples spread over the dataset; returns the rows drawn."""
    out_dir = Path(out_dir)
    manifest = load_manifest(out_dir)
    readers = [ShardReader(out_dir / s["file"]) for s in manifest["shards"]]
    index = [(r, i) for r in readers for i in range(len(r))]
    if not index:
        raise ManifestError(f"{out_dir}: the shards hold no sample")
    picks = np.unique(np.linspace(0, len(index) - 1, min(num_samples, len(index))).round().astype(int))
    rows = [sample_row(index[k][0].sample(index[k][1])) for k in picks]
    for reader in readers:
        reader.close()
    write_png(Path(png), np.concatenate(rows, axis=0))
    return len(rows)
