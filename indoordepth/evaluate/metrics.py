"""Depth metrics (paper §IV-B, docs/evaluation.md): the one implementation for evaluation and validation.

All functions take the valid pixels only — after masking, median scaling and clamping — as
arrays of the same shape in metres, d = prediction, d* = ground truth, both > 0. Computation is
in float64 whatever the input dtype.
"""

from __future__ import annotations

import numpy as np

# Order of the keys of `compute_depth_metrics` (Monodepth2's order, then the log-depth correlation).
METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "a1", "a2", "a3", "log_corr")
# δ thresholds: a_t = fraction of pixels with max(d/d*, d*/d) < 1.25**t, t = 1, 2, 3.
DELTA_BASE = 1.25


def _as_pair(gt: np.ndarray, pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gt = np.asarray(gt, dtype=np.float64)
    pred = np.asarray(pred, dtype=np.float64)
    if gt.shape != pred.shape:
        raise ValueError(f"gt and pred must have the same shape, got {gt.shape} and {pred.shape}")
    if gt.size == 0:
        raise ValueError("no valid pixels: gt and pred are empty")
    return gt.ravel(), pred.ravel()


def median_scale(gt: np.ndarray, pred: np.ndarray) -> float:
    """Per-image median scaling ratio s = median(d*) / median(d); the scaled prediction is s·d."""
    gt, pred = _as_pair(gt, pred)
    return float(np.median(gt) / np.median(pred))


def compute_depth_metrics(gt: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """The eight depth metrics of one image, keys in `METRIC_NAMES` order.

    abs_rel  = mean |d − d*| / d*
    sq_rel   = mean (d − d*)² / d*
    rmse     = √ mean (d − d*)²                     (metres)
    rmse_log = √ mean (ln d − ln d*)²
    log10    = mean |log10 d − log10 d*|
    a1/a2/a3 = mean [max(d/d*, d*/d) < 1.25^t], t = 1, 2, 3
    log_corr = Pearson correlation of ln d and ln d* (not one of the paper's): 1 when the depth is
               ordered like the truth, 0 for a constant, < 0 inverted; scale-free, so median
               scaling leaves it unchanged
    gt, pred: same shape, metres, every value > 0 (masked, scaled and clamped beforehand).
    """
    gt, pred = _as_pair(gt, pred)
    if not (np.all(gt > 0) and np.all(pred > 0)):
        raise ValueError("gt and pred must be > 0 everywhere (mask and clamp before computing metrics)")
    diff = pred - gt
    log_ratio = np.log(pred) - np.log(gt)
    ratio = np.maximum(pred / gt, gt / pred)
    return {
        "abs_rel": float(np.mean(np.abs(diff) / gt)),
        "sq_rel": float(np.mean(diff**2 / gt)),
        "rmse": float(np.sqrt(np.mean(diff**2))),
        "rmse_log": float(np.sqrt(np.mean(log_ratio**2))),
        "log10": float(np.mean(np.abs(np.log10(pred) - np.log10(gt)))),
        "a1": float(np.mean(ratio < DELTA_BASE)),
        "a2": float(np.mean(ratio < DELTA_BASE**2)),
        "a3": float(np.mean(ratio < DELTA_BASE**3)),
        "log_corr": log_correlation(gt, pred),
    }


def log_correlation(gt: np.ndarray, pred: np.ndarray) -> float:
    """Pearson correlation of ln pred and ln gt over the pixels; 0 when either is constant."""
    gt, pred = _as_pair(gt, pred)
    log_gt, log_pred = np.log(gt), np.log(pred)
    if np.ptp(log_gt) == 0 or np.ptp(log_pred) == 0:  # a constant (the mean's rounding would give noise)
        return 0.0
    return float(np.corrcoef(log_gt, log_pred)[0, 1])
