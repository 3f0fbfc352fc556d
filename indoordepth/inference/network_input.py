"""The network's input, shared by training, validation, evaluation and predict: uint8 frames to
float images, and resizing with the intrinsics scaled along."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def to_unit_float(frames: Tensor) -> Tensor:
    """(N, H, W, 3) uint8 RGB → (N, 3, H, W) float32 in [0, 1], on the frames' device.

    The result is a channels-last view (NHWC memory, one pass without a transposing copy); its
    NHWC permutation `.permute(0, 2, 3, 1)` is contiguous.
    """
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != torch.uint8:
        raise ValueError(f"frames must be (N, H, W, 3) uint8, got {frames.dtype} {tuple(frames.shape)}")
    return frames.permute(0, 3, 1, 2).float().div_(255.0)


def resize_with_intrinsics(images: Tensor, K: Tensor, size: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """(B, C, H, W) images and their (B, 3, 3) K → the images area-resized to size (W′, H′), K at W′×H′.

    K scales by (W′/W, H′/H): fx·W′/W, cx·W′/W, the shards' convention (no half-pixel shift).
    """
    height, width = images.shape[-2:]
    new_width, new_height = size
    scale = torch.diag(torch.tensor([new_width / width, new_height / height, 1.0], dtype=K.dtype, device=K.device))
    return F.interpolate(images, size=(new_height, new_width), mode="area"), scale @ K
