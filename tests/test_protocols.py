"""The NYUv2, ScanNet and shards protocols: input preparation, K, upsampling, mask windows, scaling, scores."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from indoordepth.camera import RGB_K, TRAIN_K
from indoordepth.evaluate import PROTOCOLS, Protocol, compute_depth_metrics, get_protocol
from indoordepth.evaluate.protocols import Score, shards_protocol
from indoordepth.pipeline.frames import resize_rgb
from indoordepth.pipeline.testset_builders import SCANNET_K

NYU = PROTOCOLS["nyu"]
SCANNET = PROTOCOLS["scannet"]


def _bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(top, bottom, left, right), end-exclusive, of the True pixels."""
    rows, cols = np.nonzero(mask)
    return int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1


def test_nyu_mask_selects_the_documented_window() -> None:
    mask = NYU.valid_mask(np.full((480, 640), 3.0, dtype=np.float32))
    # Toolbox mask(45:471, 41:601) → 0-based rows 44..470, cols 40..600, cut at the prediction's
    # last row 463 (the 16-px input crop): rows 44..463, cols 40..600.
    assert _bbox(mask) == (44, 464, 40, 601)
    assert mask.sum() == (464 - 44) * (601 - 40)
    assert NYU.effective_window == (44, 464, 40, 601)
    assert NYU.eval_window == (44, 471, 40, 601)


def test_nyu_mask_equals_the_authors_crop_frame_computation() -> None:
    gt = np.random.default_rng(0).uniform(0.0, 12.0, (480, 640)).astype(np.float32)
    # The authors score the 608×448 crop with rows 28:455, cols 24:585; numpy clips 455 to 448.
    gt_crop = gt[16:-16, 16:-16]
    authors = np.zeros_like(gt_crop, dtype=bool)
    authors[28:455, 24:585] = True
    authors &= (gt_crop > 0.01) & (gt_crop < 10.0)
    ours = NYU.valid_mask(gt)
    assert not ours[:16].any() and not ours[-16:].any() and not ours[:, :16].any() and not ours[:, -16:].any()
    np.testing.assert_array_equal(ours[16:-16, 16:-16], authors)


def test_nyu_depth_range_is_open() -> None:
    gt = np.full((480, 640), 5.0, dtype=np.float32)
    gt[100, 100], gt[100, 101], gt[100, 102], gt[100, 103] = 0.01, 0.0101, 10.0, 9.99
    mask = NYU.valid_mask(gt)
    assert (mask[100, 100], mask[100, 101], mask[100, 102], mask[100, 103]) == (False, True, False, True)


def test_scannet_mask_is_gt_positive_everywhere() -> None:
    gt = np.full((480, 640), 20.0, dtype=np.float32)  # no upper bound on ScanNet's ground truth
    gt[0, 0] = 0.0
    mask = SCANNET.valid_mask(gt)
    assert mask.sum() == 480 * 640 - 1 and not mask[0, 0] and mask[479, 639]


def test_network_intrinsics() -> None:
    np.testing.assert_array_equal(NYU.network_intrinsics(RGB_K), TRAIN_K)
    K = SCANNET.network_intrinsics(SCANNET_K)
    # 1296×968 → 640×480 → 320×256 without crop: factors 320/1296 and 256/968.
    expected = [1161.75 * 320 / 1296, 1169.11 * 256 / 968, 658.042 * 320 / 1296, 486.467 * 256 / 968]
    np.testing.assert_allclose([K[0, 0], K[1, 1], K[0, 2], K[1, 2]], expected, rtol=1e-12)


def test_prepare_input() -> None:
    rgb = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    np.testing.assert_array_equal(NYU.prepare_input(rgb), resize_rgb(np.ascontiguousarray(rgb[16:464, 16:624])))
    np.testing.assert_array_equal(SCANNET.prepare_input(rgb), resize_rgb(rgb))
    assert NYU.prepare_input(rgb).shape == (256, 320, 3)
    with pytest.raises(ValueError, match="expected"):
        NYU.prepare_input(rgb[:240])


def test_nyu_bilinear_upsampling_of_disparity() -> None:
    # Disparity linear in x sampled at the low-res pixel centres is reproduced exactly by bilinear
    # upsampling (align_corners=False) away from the left/right borders.
    x_low = (np.arange(320) + 0.5) * 608 / 320 - 0.5  # low-res centres in 608-px coordinates
    disp = torch.tensor(0.2 + 0.001 * x_low, dtype=torch.float32).expand(2, 1, 256, 320)
    depth = NYU.disparity_to_depth(disp)
    assert depth.shape == (2, 448, 608)
    expected = 1.0 / (0.2 + 0.001 * np.arange(608))
    np.testing.assert_allclose(depth[1, 100, 2:-2].numpy(), expected[2:-2], rtol=1e-5)
    np.testing.assert_allclose(NYU.disparity_to_depth(torch.full((1, 1, 256, 320), 0.5)).numpy(), 2.0)


def test_scannet_nearest_upsampling_and_nonpositive_disparity() -> None:
    disp = torch.arange(256 * 320, dtype=torch.float32).reshape(1, 1, 256, 320) + 1
    depth = SCANNET.disparity_to_depth(disp)
    assert depth.shape == (1, 480, 640)
    # Nearest (= cv2.INTER_NEAREST): output pixel (y, x) takes input (floor(y·256/480), floor(x·320/640)).
    rows, cols = (np.arange(480) * 256) // 480, np.arange(640) // 2
    np.testing.assert_allclose(1.0 / depth[0].numpy(), disp[0, 0].numpy()[np.ix_(rows, cols)], rtol=1e-6)
    zero = SCANNET.disparity_to_depth(torch.zeros(1, 1, 256, 320) - 1.0)
    assert torch.isfinite(zero).all() and (zero > 1e30).all()


def test_frame_depth_places_the_crop() -> None:
    frame = NYU.frame_depth(np.ones((448, 608), dtype=np.float32))
    assert frame.shape == (480, 640) and frame.sum() == 448 * 608
    assert _bbox(frame > 0) == (16, 464, 16, 624)
    assert SCANNET.frame_depth(np.ones((480, 640), dtype=np.float32)).all()


def test_scale_and_clamp() -> None:
    gt = np.array([1.0, 2.0, 3.0])
    scaled, s = NYU.scale_and_clamp(gt, gt * 0.25)
    assert s == pytest.approx(4.0)
    np.testing.assert_allclose(scaled, gt)
    scaled, s = SCANNET.scale_and_clamp(np.array([0.05, 1.0, 50.0]), np.array([0.05, 1.0, 50.0]))
    assert s == 1.0 and scaled.tolist() == [0.1, 1.0, 10.0]
    unscaled, s = replace(NYU, median_scaling=False).scale_and_clamp(gt, gt * 0.25)
    assert s == 1.0 and unscaled.tolist() == [0.25, 0.5, 0.75]


def test_choices_are_json_and_described() -> None:
    choices = json.loads(json.dumps(NYU.as_dict()))
    assert choices["name"] == "nyu" and choices["upsample_mode"] == "bilinear"
    assert choices["effective_window"] == [44, 464, 40, 601] and choices["clamp"] == [0.01, 10.0]
    assert "rows 44:464, cols 40:601" in NYU.describe()
    assert SCANNET.as_dict()["prediction_size"] == [640, 480]


def test_bad_protocols() -> None:
    with pytest.raises(ValueError, match="unknown protocol"):
        get_protocol("kitti")
    with pytest.raises(ValueError, match="upsample_mode"):
        replace(NYU, upsample_mode="linear")
    with pytest.raises(ValueError, match="clamp"):
        Protocol(
            name="nyu",
            input_crop=16,
            upsample_mode="bilinear",
            gt_min=0.01,
            gt_max=10.0,
            eval_window=None,
            clamp=(10.0, 1.0),
        )


def test_shards_protocol_scores_the_whole_frame_in_nyus_range() -> None:
    shards = shards_protocol((64, 48))
    assert shards.frame_shape == (48, 64) and shards.prediction_size == (64, 48)
    assert shards.effective_window == (0, 48, 0, 64)
    assert shards.clamp == NYU.clamp and (shards.gt_min, shards.gt_max) == (NYU.gt_min, NYU.gt_max)
    gt = np.full((48, 64), 2.0, dtype=np.float32)
    gt[0, 0], gt[0, 1], gt[47, 63] = 0.01, 10.0, 9.99
    mask = shards.valid_mask(gt)
    assert mask.sum() == 48 * 64 - 2 and not mask[0, 0] and not mask[0, 1] and mask[47, 63]
    disp = torch.rand(2, 1, 48, 64) + 0.1
    torch.testing.assert_close(shards.disparity_to_depth(disp), 1.0 / disp[:, 0])  # at the frame size: no resize
    assert "valid 0.01 < gt < 10.0 inside effective_window = rows 0:48, cols 0:64" in shards.describe()
    with pytest.raises(ValueError, match="unknown protocol"):
        get_protocol("shards")  # not a test-set protocol: indoor-eval does not offer it


def test_score_is_mask_scale_clamp_then_the_metrics() -> None:
    rng = np.random.default_rng(2)
    gt = rng.uniform(0.0, 12.0, (480, 640)).astype(np.float32)
    pred = rng.uniform(0.5, 4.0, (480, 640)).astype(np.float32)
    mask = NYU.valid_mask(gt)
    scaled, scale = NYU.scale_and_clamp(gt[mask], pred[mask])
    assert NYU.score(gt, pred) == Score(int(mask.sum()), scale, compute_depth_metrics(gt[mask], scaled))
    assert NYU.score(np.zeros((480, 640), dtype=np.float32), pred) == Score(0, None, None)
