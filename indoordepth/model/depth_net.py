"""DepthNet: ResNet encoder + Monodepth2 decoder → per-pixel plane coefficients → disparity, depth.

PLNet's parameterisation (paper eq. 1): the network predicts a plane coefficient vector co per
pixel and 1/D = coᵀ K⁻¹p. Positivity follows PLNet ("the same processing", paper §III-A; the
formula is the authors' code, docs/model.md "Architecture"):
co = f + p̂ |f|/|p̂| with p̂ = K⁻¹p, hence disp = f·p̂ + |f||p̂| ≥ 0 by Cauchy–Schwarz.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from indoordepth.model.conv import Conv2d
from indoordepth.model.geometry import norm_pix_coords
from indoordepth.model.resnet import ResnetEncoder
from indoordepth.model.shapes import check_shape
from indoordepth.network_size import network_size_problem

# depth = 1 / (disp + DISPARITY_EPS), the authors' constant; min/max depth is not applied.
DISPARITY_EPS = 1e-7
DECODER_CHANNELS = (16, 32, 64, 128, 256)


@dataclass(frozen=True)
class DepthOutput:
    """DepthNet output at the input resolution, float32.

    coeff: (B, 3, H, W) plane coefficients co (after the positivity modulation);
    disparity: (B, 1, H, W) = coᵀK⁻¹p ≥ 0, in 1/metres up to the unknown scale;
    depth: (B, 1, H, W) = 1/(disparity + 1e-7).
    """

    coeff: Tensor
    disparity: Tensor
    depth: Tensor


class Conv3x3(nn.Module):
    """3×3 convolution after 1-px reflection padding (Monodepth2)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = Conv2d(in_channels, out_channels, 3)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    """Conv3x3 followed by ELU (Monodepth2)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = Conv3x3(in_channels, out_channels)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x: Tensor) -> Tensor:
        return self.nonlin(self.conv(x))


class CoefficientDecoder(nn.Module):
    """Monodepth2's depth decoder with one output scale: 3 raw plane features at full resolution.

    Five stages from 1/32 to 1/1: ConvBlock, nearest ×2 upsampling, concatenation with the encoder
    skip (not at the last stage), ConvBlock; channels 256, 128, 64, 32, 16; head Conv3x3 → 3.
    """

    def __init__(self, num_ch_enc: tuple[int, ...]) -> None:
        super().__init__()
        self.upconvs_0 = nn.ModuleList()
        self.upconvs_1 = nn.ModuleList()
        for i in range(4, -1, -1):
            in_channels = num_ch_enc[-1] if i == 4 else DECODER_CHANNELS[i + 1]
            self.upconvs_0.append(ConvBlock(in_channels, DECODER_CHANNELS[i]))
            skip = num_ch_enc[i - 1] if i > 0 else 0
            self.upconvs_1.append(ConvBlock(DECODER_CHANNELS[i] + skip, DECODER_CHANNELS[i]))
        self.head = Conv3x3(DECODER_CHANNELS[0], 3)

    def forward(self, features: list[Tensor]) -> Tensor:
        x = features[-1]
        for stage, (conv_0, conv_1) in enumerate(zip(self.upconvs_0, self.upconvs_1, strict=True)):
            i = 4 - stage
            x = F.interpolate(conv_0(x), scale_factor=2, mode="nearest")
            if i > 0:
                x = torch.cat([x, features[i - 1]], dim=1)
            x = conv_1(x)
        return self.head(x)


def coefficients_to_disparity(features: Tensor, norm_pix_coords: Tensor) -> tuple[Tensor, Tensor]:
    """Plane coefficients and disparity from raw features (paper eq. 1 with PLNet's positivity).

    features: (B, 3, H, W) raw network output f; norm_pix_coords: (B, 3, H, W) p̂ = K⁻¹p.
    Returns coeff (B, 3, H, W) = f + p̂·|f|/|p̂| (norms over the 3 channels) and
    disparity (B, 1, H, W) = Σ_c coeff·p̂ ≥ 0.
    """
    check_shape(
        norm_pix_coords, "B 3 H W", name="norm_pix_coords", dims=check_shape(features, "B 3 H W", name="features")
    )
    # Not torch.linalg.vector_norm: over 3 channels on the CPU it is 10–100× slower than this. Unlike
    # it, sqrt has no gradient at f = 0 exactly (all three raw features 0), which training never meets.
    feature_norm = (features * features).sum(dim=1, keepdim=True).sqrt()
    ray_norm = (norm_pix_coords * norm_pix_coords).sum(dim=1, keepdim=True).sqrt()
    coeff = features + norm_pix_coords * (feature_norm / ray_norm)
    # Exactly 0 when f is anti-parallel to p̂; rounding could make that a tiny negative number.
    disparity = (coeff * norm_pix_coords).sum(dim=1, keepdim=True).clamp(min=0.0)
    return coeff, disparity


class DepthNet(nn.Module):
    """Monocular depth from one image and its intrinsics.

    forward(image (B, 3, H, W) in [0, 1], K_inv (B, 3, 3) at H×W) → DepthOutput. H and W must be
    multiples of 32. The conversion to disparity runs in float32 even under autocast.
    """

    def __init__(self, num_layers: int = 18) -> None:
        super().__init__()
        self.encoder = ResnetEncoder(num_layers, num_input_images=1)
        self.decoder = CoefficientDecoder(self.encoder.num_ch_enc)

    def forward(self, image: Tensor, K_inv: Tensor) -> DepthOutput:
        dims = check_shape(image, "B 3 H W", name="image")
        height, width = dims["H"], dims["W"]
        problem = network_size_problem(width, height)
        if problem is not None:
            raise ValueError(f"image size {problem}")
        check_shape(K_inv, "B 3 3", name="K_inv", dims=dims)
        features = self.decoder(self.encoder(image))
        with torch.autocast(device_type=image.device.type, enabled=False):
            rays = norm_pix_coords(K_inv, height, width)
            coeff, disparity = coefficients_to_disparity(features.to(rays.dtype), rays)
            depth = 1.0 / (disparity + DISPARITY_EPS)
        return DepthOutput(coeff=coeff, disparity=disparity, depth=depth)

    def start_flat(self, depth: float) -> None:
        """Make the output conv give raw features (0, 0, b) everywhere, b = 1/(2·depth): disparity
        b·(1 + |p̂|) (eq. 1), so `depth` metres at the image centre and a little less towards the
        corners, whatever the seed. The weights start at 0 but get gradients from the first step."""
        conv = self.decoder.head.conv
        assert conv.bias is not None
        with torch.no_grad():
            conv.weight.zero_()
            conv.bias.copy_(torch.tensor([0.0, 0.0, 0.5 / depth], dtype=conv.bias.dtype))
