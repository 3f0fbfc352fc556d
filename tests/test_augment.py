"""Colour jitter (torchvision semantics, one draw for all frames) and the horizontal flip's geometry."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from indoordepth.camera import TRAIN_HEIGHT as H
from indoordepth.camera import TRAIN_K, flip_intrinsics
from indoordepth.camera import TRAIN_WIDTH as W
from indoordepth.pipeline.shards import ShardSample
from indoordepth.training.augment import (
    JITTER_OPERATIONS,
    Augmentation,
    AugmentConfig,
    ColorJitterParams,
    grayscale,
    hflip_sample,
    jitter,
)
from indoordepth.training.keysets import line_keysets


def random_frames(seed: int = 0, high: float = 1.0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.0, high, size=(3, 32, 40, 3)).astype(np.float32)


def test_brightness_scales_all_frames_by_the_same_factor():
    frames = random_frames() * np.array([0.5, 1.0, 0.8], dtype=np.float32)[:, None, None, None]
    out = jitter(frames, ColorJitterParams(brightness=0.9))
    ratios = out.mean(axis=(1, 2)) / frames.mean(axis=(1, 2))  # (3 frames, 3 channels)
    np.testing.assert_allclose(ratios, 0.9, rtol=1e-5)


def test_contrast_and_saturation_blend_with_grayscale_as_torchvision():
    frames = random_frames(1)
    gray = 0.2989 * frames[..., 0] + 0.587 * frames[..., 1] + 0.114 * frames[..., 2]
    mean = gray.mean(axis=(1, 2))[:, None, None, None]  # each frame's own mean
    np.testing.assert_allclose(
        jitter(frames, ColorJitterParams(contrast=1.2)), np.clip(1.2 * frames - 0.2 * mean, 0, 1), atol=1e-6
    )
    np.testing.assert_allclose(
        jitter(frames, ColorJitterParams(saturation=0.8)),
        np.clip(0.8 * frames + 0.2 * gray[..., None], 0, 1),
        atol=1e-6,
    )
    np.testing.assert_allclose(grayscale(frames), gray, atol=1e-6)


def test_hue_rotates_the_colour_wheel():
    colours = np.array([[1, 0, 0], [0, 1, 0], [0.2, 0.4, 0.9]], dtype=np.float32)
    frames = np.broadcast_to(colours[:, None, None, :], (3, 4, 5, 3)).copy()
    third = jitter(frames, ColorJitterParams(hue=1 / 3))
    np.testing.assert_allclose(third[0, 0, 0], [0, 1, 0], atol=1e-5)  # red → green
    np.testing.assert_allclose(third[1, 0, 0], [0, 0, 1], atol=1e-5)  # green → blue
    back = jitter(jitter(frames, ColorJitterParams(hue=-0.1)), ColorJitterParams(hue=0.1))
    np.testing.assert_allclose(back, frames, atol=1e-5)
    shifted = jitter(random_frames(2), ColorJitterParams(hue=0.07))
    # A hue shift keeps value (max) and saturation (max − min over max).
    np.testing.assert_allclose(shifted.max(-1), random_frames(2).max(-1), atol=1e-5)
    np.testing.assert_allclose(np.ptp(shifted, -1), np.ptp(random_frames(2), -1), atol=1e-5)


def test_operations_apply_in_the_drawn_order_and_leave_the_input_untouched():
    frames = random_frames(3)
    before = frames.copy()
    params = ColorJitterParams(1.15, 0.85, 1.2, -0.06, order=("hue", "saturation", "brightness", "contrast"))
    out = jitter(frames, params)
    np.testing.assert_array_equal(frames, before)
    step = frames
    for operation in params.order:
        step = jitter(step, ColorJitterParams(**{operation: getattr(params, operation)}))
    np.testing.assert_allclose(out, step, atol=1e-6)
    assert out.dtype == np.float32 and out.min() >= 0 and out.max() <= 1
    assert not np.allclose(out, jitter(frames, replace(params, order=JITTER_OPERATIONS)), atol=1e-3)


def test_draws_stay_in_their_ranges():
    config = AugmentConfig()
    rng = np.random.default_rng(0)
    draws = [ColorJitterParams.draw(rng, config) for _ in range(200)]
    for name in ("brightness", "contrast", "saturation"):
        values = np.array([getattr(d, name) for d in draws])
        assert values.min() >= 0.8 and values.max() <= 1.2 and values.std() > 0.1
    hues = np.array([d.hue for d in draws])
    assert hues.min() >= -0.1 and hues.max() <= 0.1
    assert len({d.order for d in draws}) > 12, "the order is drawn too"
    flags = [Augmentation.draw(rng, config) for _ in range(400)]
    assert 0.4 < np.mean([a.flip for a in flags]) < 0.6
    assert 0.4 < np.mean([a.jitter is not None for a in flags]) < 0.6
    with pytest.raises(ValueError, match="flip_cx"):
        AugmentConfig(flip_cx="half")
    with pytest.raises(ValueError, match="brightness"):
        AugmentConfig(brightness=(1.1, 1.2))


def project(K: np.ndarray, point: np.ndarray) -> np.ndarray:
    uvw = K @ point
    return uvw[:2] / uvw[2]


def marked_sample(u: int, v: int) -> ShardSample:
    """A sample whose target has one white pixel and one labelled pixel at (u, v), and a line from it."""
    frames = [np.zeros((H, W, 3), np.uint8) for _ in range(3)]
    for k, frame in enumerate(frames):
        frame[v, u] = 255 - k
    planes = np.zeros((H, W), np.uint16)
    planes[v, u] = 7
    depth = np.zeros((H, W), np.float32)
    depth[v, u] = 2.0
    lines = np.array([[u, v, u + 30.25, v + 10.5]], np.float32)
    return ShardSample(
        *frames, planes=planes, lines=lines, K=TRAIN_K.copy(), target_name="scene/r-0-0.ppm", depth=depth
    )


def test_flip_keeps_frames_labels_lines_and_K_consistent():
    # A 3-D point that projects exactly onto the pixel centre (u, v) = (40, 100).
    u, v, z = 40, 100, 2.0
    point = z * np.linalg.solve(TRAIN_K, [u, v, 1.0])
    sample = marked_sample(u, v)
    np.testing.assert_allclose(project(sample.K, point), [u, v], atol=1e-9)
    flipped = hflip_sample(sample)
    # The flipped image shows the mirrored scene, X → −X; it projects with the flipped K ...
    mirrored = point * [-1.0, 1.0, 1.0]
    u_f, v_f = project(flipped.K, mirrored)
    # ... exactly onto the pixel where the array flip moved the mark, label, depth and line end.
    for image in (flipped.target, flipped.source_before, flipped.source_after, flipped.planes, flipped.depth):
        rows, cols = np.nonzero(image if image.ndim == 2 else image.max(-1))
        assert list(zip(rows, cols, strict=True)) == [(v, W - 1 - u)]
    np.testing.assert_allclose([u_f, v_f], [W - 1 - u, v], atol=1e-9)
    np.testing.assert_allclose(flipped.lines[0, :2], [u_f, v_f], atol=1e-4)
    np.testing.assert_allclose(flipped.lines[0, 2:], [W - 1 - (u + 30.25), v + 10.5])
    # Every pixel's ray: K_f⁻¹ (W − 1 − u, v, 1) is the mirror of K⁻¹ (u, v, 1).
    us, vs = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
    rays = np.linalg.solve(TRAIN_K, np.stack([us.ravel(), vs.ravel(), np.ones(us.size)]))
    rays_f = np.linalg.solve(flipped.K, np.stack([W - 1 - us.ravel(), vs.ravel(), np.ones(us.size)]))
    np.testing.assert_allclose(rays_f, rays * [[-1.0], [1.0], [1.0]], atol=1e-12)
    # Line key sets drawn on the flipped segments are the mirrored pixels of those on the originals.
    a = line_keysets(sample.lines, W, H, np.random.default_rng(0)).indices
    b = line_keysets(flipped.lines, W, H, np.random.default_rng(0)).indices
    np.testing.assert_array_equal(np.divmod(b, W)[0], np.divmod(a, W)[0])
    np.testing.assert_array_equal(np.divmod(b, W)[1], W - 1 - np.divmod(a, W)[1])
    # Flipping twice restores everything.
    twice = hflip_sample(flipped)
    for name in ("target", "planes", "lines", "K", "depth"):
        np.testing.assert_array_equal(getattr(twice, name), getattr(sample, name))


def test_the_authors_cx_flip_is_one_pixel_off_the_array_flip():
    u, v = 40, 100
    point = 2.0 * np.linalg.solve(TRAIN_K, [u, v, 1.0]) * [-1.0, 1.0, 1.0]
    authors = flip_intrinsics(TRAIN_K, W, "authors")
    assert project(authors, point)[0] == pytest.approx(W - 1 - u + 1.0)
    assert hflip_sample(marked_sample(u, v), "authors").K[0, 2] == pytest.approx(W - TRAIN_K[0, 2])
