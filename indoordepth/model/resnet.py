"""ResNet 18/34/50 encoder with torchvision-compatible parameter names.

The layers carry exactly torchvision's names (`conv1`, `bn1`, `layer1.0.conv1`, …,
`layer2.0.downsample.0`), so an ImageNet state dict saved by torchvision loads with
`load_imagenet_weights`, and so does the authors' `encoder.pth` (fcntes/IndoorDepth, Monodepth2:
the same names under `encoder.`, plus three ints). The classifier (`fc`) is not part of the
encoder: its keys in such a file are the only ones skipped. Nothing is downloaded.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor, nn

from indoordepth.model.conv import Conv2d
from indoordepth.model.weights import load_state_dict_file, load_state_strict

# Monodepth2's input normalisation (a single mean and std for all channels).
INPUT_MEAN = 0.45
INPUT_STD = 0.225

# torchvision's classifier; present in ImageNet files, unused by a dense-prediction encoder.
CLASSIFIER_KEYS = ("fc.weight", "fc.bias")
# The authors' save_model stores the training image size and a flag beside encoder.pth's weights.
AUTHORS_ENCODER_EXTRAS = ("height", "width", "use_stereo")
# ... and their ResnetEncoder holds torchvision's ResNet as `self.encoder`.
AUTHORS_PREFIX = "encoder."


class BasicBlock(nn.Module):
    """Two 3×3 convolutions with an identity (or 1×1 projection) shortcut; ResNet-18/34."""

    expansion = 1

    def __init__(self, in_channels: int, channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = Conv2d(in_channels, channels, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = Conv2d(channels, channels, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _projection(in_channels, channels * self.expansion, stride)

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    """1×1 reduce, 3×3 (strided, torchvision's "v1.5"), 1×1 expand; ResNet-50."""

    expansion = 4

    def __init__(self, in_channels: int, channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = Conv2d(in_channels, channels, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = Conv2d(channels, channels, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)
        self.conv3 = Conv2d(channels, channels * self.expansion, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(channels * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = _projection(in_channels, channels * self.expansion, stride)

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


def _projection(in_channels: int, out_channels: int, stride: int) -> nn.Sequential | None:
    if stride == 1 and in_channels == out_channels:
        return None
    return nn.Sequential(Conv2d(in_channels, out_channels, 1, stride, bias=False), nn.BatchNorm2d(out_channels))


_ARCHITECTURES: dict[int, tuple[type[BasicBlock] | type[Bottleneck], tuple[int, int, int, int]]] = {
    18: (BasicBlock, (2, 2, 2, 2)),
    34: (BasicBlock, (3, 4, 6, 3)),
    50: (Bottleneck, (3, 4, 6, 3)),
}
RESNET_DEPTHS: tuple[int, ...] = tuple(_ARCHITECTURES)


class ResnetEncoder(nn.Module):
    """ResNet trunk returning five feature maps, as Monodepth2's `ResnetEncoder`.

    Input: (B, 3·num_input_images, H, W) images in [0, 1]; normalised inside by (x − 0.45)/0.225.
    Output: [relu(bn1(conv1)) at H/2, layer1 at H/4, layer2 at H/8, layer3 at H/16,
    layer4 at H/32], with `num_ch_enc` channels (64, 64, 128, 256, 512 for ResNet-18/34;
    64, 256, 512, 1024, 2048 for ResNet-50).
    """

    def __init__(self, num_layers: int = 18, num_input_images: int = 1) -> None:
        super().__init__()
        if num_layers not in _ARCHITECTURES:
            raise ValueError(f"num_layers must be one of {sorted(_ARCHITECTURES)}, got {num_layers}")
        if num_input_images < 1:
            raise ValueError(f"num_input_images must be ≥ 1, got {num_input_images}")
        block, depths = _ARCHITECTURES[num_layers]
        self.num_layers = num_layers
        self.num_input_images = num_input_images
        self.conv1 = Conv2d(3 * num_input_images, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        in_channels = 64
        layers = []
        for index, (channels, depth) in enumerate(zip((64, 128, 256, 512), depths, strict=True)):
            stride = 1 if index == 0 else 2
            blocks = []
            for block_index in range(depth):
                blocks.append(block(in_channels, channels, stride if block_index == 0 else 1))
                in_channels = channels * block.expansion
            layers.append(nn.Sequential(*blocks))
        self.layer1, self.layer2, self.layer3, self.layer4 = layers
        self.num_ch_enc = (64,) + tuple(c * block.expansion for c in (64, 128, 256, 512))
        self._init_weights()

    def _init_weights(self) -> None:
        # torchvision's ResNet initialisation (also used by Monodepth2's multi-image encoder).
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(module, nn.BatchNorm2d):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def forward(self, images: Tensor) -> list[Tensor]:
        x = (images - INPUT_MEAN) / INPUT_STD
        features = [self.relu(self.bn1(self.conv1(x)))]
        features.append(self.layer1(self.maxpool(features[-1])))
        features.append(self.layer2(features[-1]))
        features.append(self.layer3(features[-1]))
        features.append(self.layer4(features[-1]))
        return features


def load_imagenet_weights(model: ResnetEncoder, path: str | Path) -> None:
    """Load a torchvision ImageNet state dict (`.pth`, e.g. `resnet18-f37072fd.pth`) into `model`.

    The authors' `encoder.pth` works too: its `height`, `width`, `use_stereo` entries are dropped
    and the `encoder.` prefix of its keys removed. The file must hold every encoder parameter and
    BatchNorm statistic with matching shapes
    (`num_batches_tracked` may be absent, as in pre-0.4.1 files); `fc.*` is skipped, any other
    extra key is an error. For a multi-image encoder the first conv's RGB filters are
    repeated along input channels and divided by the number of images (Monodepth2).

    Raises WeightsError naming the file if it is missing, not a safe state dict, or does not fit `model`.
    """
    path = Path(path)
    loaded = {name: value for name, value in load_state_dict_file(path).items() if name not in AUTHORS_ENCODER_EXTRAS}
    if loaded and all(name.startswith(AUTHORS_PREFIX) for name in loaded):
        loaded = {name.removeprefix(AUTHORS_PREFIX): value for name, value in loaded.items()}
    state = {name: value for name, value in loaded.items() if name not in CLASSIFIER_KEYS}
    if isinstance(state.get("conv1.weight"), Tensor) and model.num_input_images > 1:
        n = model.num_input_images
        state["conv1.weight"] = torch.cat([state["conv1.weight"]] * n, dim=1) / n
    # Files saved before PyTorch 0.4.1 (torchvision's original resnet18-5c106cde.pth) have no
    # BatchNorm step counters; they only matter for momentum=None, which ResNet does not use.
    for name, tensor in model.state_dict().items():
        if name.endswith(".num_batches_tracked") and name not in state:
            state[name] = torch.zeros_like(tensor)
    load_state_strict(model, state, f"{path}: does not match a ResNet-{model.num_layers} encoder")
