"""Key sets of the plane and line losses (docs/model.md, "Key sets"), drawn per training sample on the target frame.

A key set is a few pixels that should lie on one 3-D plane (4 points, |AB × AC · AD| = 0) or one
3-D line (3 points, ‖EF × EG‖ = 0). Indices are flat pixel indices v·W + u into the (H, W) target.

Sampling. The authors': "each segment gets an area-proportional share (drawn with replacement), then
exactly K sets are drawn from the pool". Drawing the segment of every set independently with
probability ∝ its area is that pool in the limit of a large pool (without the rounding of the
shares), and needs no per-segment loop: the segment of a set is the label of a uniformly drawn
plane pixel. For a line segment, its length is its "area".

Fixed size. Both functions always return exactly `num_sets` sets, so a batch stacks to
(B, 4, K) / (B, 3, K). An image without any plane (or segment) gets K *degenerate* sets, every
point the pixel 0, and `valid = False`: with A = B = C = D the vectors AB, AC, AD are exactly
zero, so |AB × AC · AD| = 0 and ‖EF × EG‖ = 0 exactly (finite, and the gradients through
torch's abs and vector_norm at 0 are 0). A loss that averages over all sets thus counts such an
image as 0 (the authors': "no segment → loss 0"); a loss given the `valid` flags leaves it out of the mean.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from indoordepth.config import NUM_LINE_SETS, NUM_PLANE_SETS

POINTS_PER_PLANE_SET = 4
POINTS_PER_LINE_SET = 3


class KeySets(NamedTuple):
    """`indices` (points_per_set, num_sets) int64 flat pixel indices; `valid` False when degenerate."""

    indices: np.ndarray
    valid: bool


def degenerate_keysets(points_per_set: int, num_sets: int) -> KeySets:
    """`num_sets` sets whose points are all pixel 0: the plane and line residuals are exactly 0."""
    return KeySets(np.zeros((points_per_set, num_sets), dtype=np.int64), False)


def _check_counts(num_sets: int, points_per_set: int) -> None:
    if num_sets < 0 or points_per_set < 1:
        raise ValueError(f"need num_sets >= 0 and points_per_set >= 1, got {num_sets}, {points_per_set}")


def plane_keysets(
    labels: np.ndarray,
    rng: np.random.Generator,
    num_sets: int = NUM_PLANE_SETS,
    points_per_set: int = POINTS_PER_PLANE_SET,
) -> KeySets:
    """Plane key sets from superpixel labels (H, W) uint16, 0 = no plane.

    The segment of each set is drawn with probability ∝ its area (with replacement); its points
    are drawn uniformly, with replacement, among that segment's pixels. Returns indices
    (points_per_set, num_sets) int64 with all points of a set in one segment of label ≥ 1.
    """
    _check_counts(num_sets, points_per_set)
    if labels.ndim != 2:
        raise ValueError(f"labels must be (H, W), got shape {labels.shape}")
    flat = labels.ravel()
    counts = np.bincount(flat)
    num_unlabelled = int(counts[0]) if counts.size else 0
    if num_unlabelled == flat.size:
        return degenerate_keysets(points_per_set, num_sets)
    # Pixels grouped by label (stable radix sort for 16-bit keys): label l holds
    # order[starts[l] : starts[l] + counts[l]].
    order = np.argsort(flat, kind="stable")
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    # A uniform plane pixel picks its segment with probability ∝ area.
    seed_pixels = order[rng.integers(num_unlabelled, flat.size, size=num_sets)]
    segment = flat[seed_pixels]
    offsets = rng.integers(0, counts[segment], size=(points_per_set, num_sets))
    return KeySets(order[starts[segment] + offsets].astype(np.int64), True)


def line_keysets(
    lines: np.ndarray,
    width: int,
    height: int,
    rng: np.random.Generator,
    num_sets: int = NUM_LINE_SETS,
    points_per_set: int = POINTS_PER_LINE_SET,
) -> KeySets:
    """Line key sets from segments (L, 4) float32 (x1, y1, x2, y2) in pixels of the W×H image.

    The segment of each set is drawn with probability ∝ its length (with replacement); each point
    is at an independent uniform parameter t ∈ [0, 1) along it (distinct with probability 1),
    rounded to the nearest pixel and clipped into the image, so it lies within √2/2 px of the
    segment. Zero-length segments are never drawn. Returns indices (points_per_set, num_sets) int64.
    """
    _check_counts(num_sets, points_per_set)
    if lines.ndim != 2 or lines.shape[1] != 4:
        raise ValueError(f"lines must be (L, 4), got shape {lines.shape}")
    segments = lines.astype(np.float64)
    start, direction = segments[:, :2], segments[:, 2:] - segments[:, :2]
    lengths = np.hypot(direction[:, 0], direction[:, 1])
    total = lengths.sum()
    if not total > 0:
        return degenerate_keysets(points_per_set, num_sets)
    # Inverse-CDF draw of the segments, ∝ length.
    chosen = np.searchsorted(np.cumsum(lengths), rng.random(num_sets) * total, side="right")
    # u·total can round up to total: fall back on the last segment of positive length.
    chosen = np.minimum(chosen, np.flatnonzero(lengths > 0)[-1])
    t = rng.random((points_per_set, num_sets, 1))
    points = start[chosen] + t * direction[chosen]  # (P, K, 2) x, y
    cols = np.clip(np.rint(points[..., 0]), 0, width - 1).astype(np.int64)
    rows = np.clip(np.rint(points[..., 1]), 0, height - 1).astype(np.int64)
    return KeySets(rows * width + cols, True)
