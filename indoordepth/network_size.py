"""The image sizes the networks take, and 'WxH' text, without torch: training's config, the exporter and the ONNX
runtime check them."""

from __future__ import annotations

# Encoder output stride: input sizes must be multiples of it for the skip connections to align.
NETWORK_STRIDE = 32
# The decoder's reflection padding needs the deepest feature map (1/32 of the input) at least 2×2:
# 32 px a side crashes the forward pass, 64 (measured at every pose option) works.
MIN_NETWORK_SIDE = 2 * NETWORK_STRIDE


def network_size_problem(width: int, height: int) -> str | None:
    """Why the networks cannot take W×H images (one line naming the smallest size), or None if they can."""
    if all(side >= MIN_NETWORK_SIDE and side % NETWORK_STRIDE == 0 for side in (width, height)):
        return None
    return (
        f"{width}x{height}: each side must be a multiple of {NETWORK_STRIDE} and at least {MIN_NETWORK_SIDE} (the "
        f"deepest feature map, 1/{NETWORK_STRIDE} of the image, must be 2x2 or more); the smallest size is "
        f"{MIN_NETWORK_SIDE}x{MIN_NETWORK_SIDE}, e.g. 320x256, 160x128"
    )


def parse_size(text: str) -> tuple[int, int]:
    """'WxH' → (W, H); ValueError for anything else."""
    width, height = (int(side) for side in text.lower().split("x"))
    return width, height


def size_text(size: tuple[int, int]) -> str:
    """(W, H) → 'WxH'."""
    return f"{size[0]}x{size[1]}"
