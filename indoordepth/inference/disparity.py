"""The one inference path: the DepthNet's disparity and depth from it.

Used by `predict` (any image), `evaluate` (test sets, through their protocol) and training's
validation. Depth = 1/disparity after resizing the disparity to the output size. Points, PLY
files (`point_cloud`) and pictures (`pictures`) live apart, without torch.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from indoordepth.inference.network_input import resize_with_intrinsics

# torch.nn.functional.interpolate modes allowed for the disparity upsampling.
UPSAMPLE_MODES = ("bilinear", "bicubic", "nearest", "nearest-exact")
_ALIGNED_MODES = ("bilinear", "bicubic")  # the modes that take align_corners (False = cv2.resize's grid)


def network_disparity(
    net: nn.Module,
    images: Tensor,
    K: Tensor,
    amp_dtype: torch.dtype | None = None,
    network_size: tuple[int, int] | None = None,
) -> Tensor:
    """DepthNet disparity: images (B, 3, H, W) float in [0, 1], K (B, 3, 3) at H×W → (B, 1, H, W) float32.

    network_size (W, H): the resolution the model was trained at (its config's image size). When it
    differs from the images', they are area-resized to it with K scaled, and the disparity is
    resized back bilinearly. amp_dtype: autocast of the convolutions to bf16 or fp16 (None: float32;
    the disparity itself is computed in float32 by DepthNet). This is the `predict_disparity` that
    `evaluate` expects.
    """
    height, width = images.shape[-2:]
    if network_size is not None and tuple(network_size) != (width, height):
        disparity = network_disparity(net, *resize_with_intrinsics(images, K, network_size), amp_dtype)
        return F.interpolate(disparity, size=(height, width), mode="bilinear", align_corners=False)
    with torch.autocast(images.device.type, dtype=amp_dtype, enabled=amp_dtype is not None):
        return net(images, torch.linalg.inv(K)).disparity.float()


def disparity_to_depth(disparity: Tensor, size: tuple[int, int], mode: str = "bilinear") -> Tensor:
    """(B, 1, h, w) disparity → resize to size = (W, H) with `mode` → (B, H, W) float32 depth = 1/disparity.

    The bilinear and bicubic modes use align_corners=False, the pixel-centre grid of cv2.resize.
    Disparity ≤ 0 becomes the smallest positive float32, so depth stays finite (and far).
    """
    if disparity.ndim != 4 or disparity.shape[1] != 1:
        raise ValueError(f"disparity must be (B, 1, H, W), got {tuple(disparity.shape)}")
    if mode not in UPSAMPLE_MODES:
        raise ValueError(f"mode must be one of {UPSAMPLE_MODES}, got {mode!r}")
    width, height = size
    align = False if mode in _ALIGNED_MODES else None
    up = F.interpolate(disparity.float(), size=(height, width), mode=mode, align_corners=align)
    return 1.0 / up[:, 0].clamp_min(torch.finfo(torch.float32).tiny)
