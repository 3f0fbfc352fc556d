"""The PyTorch depth of `indoor-predict`: a DepthNet (a .pt export, a training checkpoint or a run) on uint8 images.

The steps are `predict`'s (its module docstring); `predict_onnx` does the same for an ONNX model without torch.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from indoordepth.inference.disparity import disparity_to_depth, network_disparity
from indoordepth.inference.network_input import to_unit_float
from indoordepth.inference.predict import prepare_input


def predict_depth(
    net: nn.Module,
    images: Sequence[np.ndarray],
    K_list: Sequence[np.ndarray],
    device: torch.device | str = "cpu",
    batch_size: int = 8,
    amp_dtype: torch.dtype | None = None,
    network_size: tuple[int, int] | None = None,
) -> list[np.ndarray]:
    """Depth of each (H_i, W_i, 3) uint8 RGB image with its 3×3 K at W_i×H_i → (H_i, W_i) float32.

    Depth in the network's own scale (see `predict`'s module docstring), at each input's size.
    Images of any sizes may be mixed: each is resized to 320×256 for the network. amp_dtype,
    network_size: see `disparity.network_disparity`.
    """
    if len(images) != len(K_list):
        raise ValueError(f"{len(images)} images but {len(K_list)} intrinsics")
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    device = torch.device(device)
    depths: list[np.ndarray] = []
    for first in range(0, len(images), batch_size):
        prepared = [
            prepare_input(rgb, K)
            for rgb, K in zip(images[first : first + batch_size], K_list[first : first + batch_size], strict=True)
        ]
        batch = to_unit_float(torch.from_numpy(np.stack([small for small, _ in prepared])).to(device))
        K_net = torch.as_tensor(np.stack([k for _, k in prepared]), dtype=torch.float32, device=device)
        with torch.inference_mode():
            disparity = network_disparity(net, batch, K_net, amp_dtype, network_size)
            for b, rgb in enumerate(images[first : first + batch_size]):
                size = (rgb.shape[1], rgb.shape[0])
                depths.append(disparity_to_depth(disparity[b : b + 1], size)[0].cpu().numpy())
    return depths
