"""Depth metrics and median scaling against values computed by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from indoordepth.evaluate import METRIC_NAMES, compute_depth_metrics, median_scale


def test_hand_computed_values() -> None:
    gt = np.array([1.0, 2.0, 4.0])
    pred = np.array([2.0, 2.0, 2.0])
    m = compute_depth_metrics(gt, pred)
    ln2, lg2 = math.log(2.0), math.log10(2.0)
    assert m["abs_rel"] == pytest.approx((1 / 1 + 0 + 2 / 4) / 3)  # 0.5
    assert m["sq_rel"] == pytest.approx((1 / 1 + 0 + 4 / 4) / 3)  # 2/3
    assert m["rmse"] == pytest.approx(math.sqrt((1 + 0 + 4) / 3))
    assert m["rmse_log"] == pytest.approx(math.sqrt((ln2**2 + 0 + ln2**2) / 3))
    assert m["log10"] == pytest.approx((lg2 + 0 + lg2) / 3)
    # Ratios max(d/d*, d*/d) = 2, 1, 2: only the middle pixel is under 1.25, 1.5625 and 1.953125.
    assert (m["a1"], m["a2"], m["a3"]) == pytest.approx((1 / 3, 1 / 3, 1 / 3))


def test_delta_thresholds_and_symmetry() -> None:
    gt = np.full(4, 2.0)
    ratios = np.array([1.2, 1.5, 1.9, 2.5])  # < 1.25; < 1.5625; < 1.953125; none
    over = compute_depth_metrics(gt, gt * ratios)
    under = compute_depth_metrics(gt, gt / ratios)
    assert (over["a1"], over["a2"], over["a3"]) == (0.25, 0.5, 0.75)
    assert (under["a1"], under["a2"], under["a3"]) == (0.25, 0.5, 0.75)
    assert under["log10"] == pytest.approx(over["log10"])
    assert under["rmse_log"] == pytest.approx(over["rmse_log"])


def test_perfect_prediction_and_key_order() -> None:
    gt = np.random.default_rng(0).uniform(0.5, 9.0, size=(7, 5)).astype(np.float32)
    m = compute_depth_metrics(gt, gt.copy())
    assert tuple(m) == METRIC_NAMES
    assert all(m[k] == 0.0 for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "log10"))
    assert (m["a1"], m["a2"], m["a3"]) == (1.0, 1.0, 1.0)
    assert m["log_corr"] == pytest.approx(1.0)


def test_log_correlation_is_scale_free_one_for_a_power_minus_one_inverted_zero_for_a_constant() -> None:
    gt = np.random.default_rng(2).uniform(0.5, 9.0, 500)
    assert compute_depth_metrics(gt, 3.0 * gt**0.5)["log_corr"] == pytest.approx(1.0)
    assert compute_depth_metrics(gt, 1.0 / gt)["log_corr"] == pytest.approx(-1.0)
    assert compute_depth_metrics(gt, np.full_like(gt, 2.0))["log_corr"] == 0.0


def test_float32_input_is_computed_in_float64() -> None:
    rng = np.random.default_rng(1)
    gt = rng.uniform(0.5, 9.0, 1000)
    pred = gt * rng.uniform(0.8, 1.2, 1000)
    m64 = compute_depth_metrics(gt, pred)
    m32 = compute_depth_metrics(gt.astype(np.float32), pred.astype(np.float32))
    for key in METRIC_NAMES:
        assert m32[key] == pytest.approx(m64[key], rel=1e-5, abs=1e-6)


def test_median_scale_hand_values() -> None:
    assert median_scale(np.array([1.0, 2.0, 10.0]), np.array([2.0, 3.0, 100.0])) == pytest.approx(2 / 3)
    # Even count: numpy's median is the mean of the two middle values.
    assert median_scale(np.array([1.0, 2.0, 4.0, 8.0]), np.array([1.0, 1.0, 1.0, 1.0])) == pytest.approx(3.0)


def test_median_scaling_makes_a_scaled_ground_truth_exact() -> None:
    gt = np.random.default_rng(2).uniform(0.3, 9.5, 10_001)
    pred = 0.0371 * gt
    scaled = median_scale(gt, pred) * pred
    np.testing.assert_allclose(scaled, gt, rtol=1e-12)
    m = compute_depth_metrics(gt, scaled)
    assert m["abs_rel"] < 1e-12 and m["a1"] == 1.0


@pytest.mark.parametrize(
    ("gt", "pred", "message"),
    [
        (np.ones(3), np.ones(4), "same shape"),
        (np.zeros(0), np.zeros(0), "no valid pixels"),
        (np.array([1.0, 0.0]), np.array([1.0, 1.0]), "> 0"),
        (np.array([1.0, 2.0]), np.array([1.0, -1.0]), "> 0"),
    ],
)
def test_bad_input_raises(gt: np.ndarray, pred: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        compute_depth_metrics(gt, pred)


def test_median_scale_of_nothing_raises() -> None:
    with pytest.raises(ValueError, match="no valid pixels"):
        median_scale(np.zeros(0), np.zeros(0))
