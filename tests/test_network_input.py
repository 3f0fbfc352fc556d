"""The network's input: uint8 frames → float images, and resizing with K scaled along."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from indoordepth.camera import TRAIN_K
from indoordepth.inference.network_input import resize_with_intrinsics, to_unit_float


def test_unit_float_is_every_byte_over_255_exactly_in_nchw_order() -> None:
    frames = torch.from_numpy(np.random.default_rng(0).integers(0, 256, (2, 8, 9, 3), dtype=np.uint8))
    frames.view(-1)[:256] = torch.arange(256, dtype=torch.uint8)
    images = to_unit_float(frames)
    assert images.shape == (2, 3, 8, 9) and images.dtype == torch.float32
    expected = frames.numpy().transpose(0, 3, 1, 2).astype(np.float32) / np.float32(255.0)
    np.testing.assert_array_equal(images.numpy(), expected)
    assert images.permute(0, 2, 3, 1).is_contiguous(), "channels-last memory: no transposing copy"


@pytest.mark.parametrize("bad", [torch.zeros(1, 4, 4, 3), torch.zeros(1, 3, 4, 4, dtype=torch.uint8)])
def test_unit_float_refuses_anything_but_nhwc_bytes(bad: torch.Tensor) -> None:
    with pytest.raises(ValueError, match=r"\(N, H, W, 3\) uint8"):
        to_unit_float(bad)


def test_resize_with_intrinsics_area_resizes_and_scales_K_by_the_size_ratio() -> None:
    images = torch.rand(2, 3, 256, 320)
    K = torch.tensor(TRAIN_K, dtype=torch.float32).expand(2, 3, 3)
    small, K_small = resize_with_intrinsics(images, K, (160, 64))
    torch.testing.assert_close(small, F.interpolate(images, size=(64, 160), mode="area"), rtol=0, atol=0)
    # A point that projects to (u, v) at 320×256 projects to (u/2, v/4) at 160×64.
    point = torch.tensor([0.3, -0.2, 2.0])
    full = K[0] @ point
    scaled = K_small[0] @ point
    torch.testing.assert_close(scaled[:2] / scaled[2], full[:2] / full[2] * torch.tensor([0.5, 0.25]))
    assert K_small.shape == (2, 3, 3) and torch.equal(K_small[0], K_small[1])
