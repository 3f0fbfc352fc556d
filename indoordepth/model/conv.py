"""`Conv2d`: torch's convolution, computed as one matrix product on the CPU where the output map is tiny.

On the CPU, oneDNN's backward of a 3×3 convolution whose output has a handful of positions (a
ResNet's last stage at the demo's 96×64, or the pose encoder's at 48×32: 1×2 to 2×3 positions,
256–512 channels) takes 5–10× its forward. Unfolding the input and multiplying by the weight matrix
gives the same convolution (equal to float32 rounding) with plain matrix products forward and
backward, 4–5× faster there and slower on larger maps (docs/performance.md). The parameters and
their names are nn.Conv2d's, so state dicts (torchvision's, the authors') load unchanged.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# Output positions (H_out × W_out) up to which the CPU path multiplies matrices (measured crossover:
# ≤ 6 positions faster at every channel count, ≥ 24 slower).
SMALL_MAP_POSITIONS = 8


def output_size(size: int, kernel: int, stride: int, padding: int, dilation: int) -> int:
    """One output dimension of a convolution."""
    return (size + 2 * padding - dilation * (kernel - 1) - 1) // stride + 1


def conv2d_as_matmul(
    x: Tensor,
    weight: Tensor,
    bias: Tensor | None,
    stride: tuple[int, ...],
    padding: tuple[int, ...],
    dilation: tuple[int, ...],
) -> Tensor:
    """F.conv2d (groups 1, zero padding) as unfold → weight matrix @ columns (B, C_out, H_out, W_out)."""
    batch, _, height, width = x.shape
    out_channels, _, kh, kw = weight.shape
    rows = output_size(height, kh, stride[0], padding[0], dilation[0])
    cols = output_size(width, kw, stride[1], padding[1], dilation[1])
    columns = F.unfold(x, (kh, kw), dilation=dilation, padding=padding, stride=stride)
    out = weight.reshape(out_channels, -1) @ columns
    if bias is not None:
        out = out + bias[:, None]
    return out.reshape(batch, out_channels, rows, cols)


class Conv2d(nn.Conv2d):
    """nn.Conv2d that multiplies matrices on the CPU when the output map has ≤ SMALL_MAP_POSITIONS positions."""

    def _conv_forward(self, input: Tensor, weight: Tensor, bias: Tensor | None) -> Tensor:
        if (
            input.device.type == "cpu"
            and self.groups == 1
            and self.padding_mode == "zeros"
            and isinstance(self.padding, tuple)
            and not torch.jit.is_tracing()
            and not torch.onnx.is_in_onnx_export()
        ):
            rows = output_size(input.shape[-2], self.kernel_size[0], self.stride[0], self.padding[0], self.dilation[0])
            cols = output_size(input.shape[-1], self.kernel_size[1], self.stride[1], self.padding[1], self.dilation[1])
            if rows * cols <= SMALL_MAP_POSITIONS:
                return conv2d_as_matmul(input, weight, bias, self.stride, self.padding, self.dilation)
        return super()._conv_forward(input, weight, bias)
