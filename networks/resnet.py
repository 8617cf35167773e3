"""ResNet-18 feature extractor (He et al. 2016), written here because torchvision is not a
dependency.

TransPoser's backbone (supplement B "Details of Network Architecture"; docs/paper_map.md): the
ResNet-18 layout — a 7×7/2 stem convolution, BatchNorm, ReLU, 3×3/2 max pooling, then four stages of
two BasicBlocks with ``width·(1, 2, 4, 8)`` channels (strides 1, 2, 2, 2) — on images of
``in_channels`` channels (4: a 3-channel surface map plus its mask), global average pooling of the
last stage ("the 5th convolution block") to an ``8·width``-dimensional vector (512 for the paper's
width 64). No classifier. Trained from scratch: Kaiming initialisation as torchvision's ResNet has
(convolutions ``kaiming_normal_`` with ``fan_out``/ReLU, BatchNorm weight 1 and bias 0).

The layout and parameter names follow torchvision's ``resnet18`` (``conv1``, ``bn1``, ``layer1`` …
``layer4``, ``downsample``), so with ``in_channels=3, width=64`` the parameter count is
torchvision's 11,176,512 without ``fc``.
"""

from __future__ import annotations

import torch
from torch import nn


class BasicBlock(nn.Module):
    """Two 3×3 convolutions with BatchNorm and an identity (or 1×1-convolution) shortcut.

    Args:
        in_channels: C_in. out_channels: C_out. stride: of the first convolution and the shortcut.

    Shapes: (B, C_in, H, W) → (B, C_out, ⌈H/stride⌉, ⌈W/stride⌉).
    """

    expansion = 1

    def __init__(self, in_channels: int, out_channels: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, stride=1, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.relu = nn.ReLU(inplace=True)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_channels != out_channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False),
                nn.BatchNorm2d(out_channels),
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """ResNet-18 trunk with global average pooling: (B, C, H, W) images → (B, 8·width) features.

    Args:
        in_channels: C, the image channels (4 for a surface map + mask; 2 for TransPoser's "w/o
            NOCS" ablation, a depth image + mask).
        width: channels of the first stage (64 in ResNet-18; a tiny CPU variant uses e.g. 8 or 16).
            The stages have ``width · (1, 2, 4, 8)`` channels.
        layers: BasicBlocks per stage ((2, 2, 2, 2) is ResNet-18).

    Attributes:
        feature_dim: 8·width, the length of the output vector (512 by default).

    Any H, W ≥ 1 works (the pooling is global); TransPoser uses 128² (a 4×4 last stage).
    """

    def __init__(
        self, in_channels: int = 4, width: int = 64, layers: tuple[int, ...] = (2, 2, 2, 2)
    ):
        super().__init__()
        if in_channels < 1 or width < 1:
            raise ValueError(
                f"in_channels and width must be positive, got {in_channels} and {width}"
            )
        if len(layers) != 4 or min(layers) < 1:
            raise ValueError(f"layers must be four positive block counts, got {layers}")
        self.in_channels, self.width = in_channels, width
        self.conv1 = nn.Conv2d(in_channels, width, kernel_size=7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(width)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        channels = width
        stages = []
        for index, blocks in enumerate(layers):
            out_channels = width * 2**index
            stride = 1 if index == 0 else 2
            stage = [BasicBlock(channels, out_channels, stride)]
            stage += [BasicBlock(out_channels, out_channels) for _ in range(blocks - 1)]
            stages.append(nn.Sequential(*stage))
            channels = out_channels
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.feature_dim = channels
        for module in self.modules():
            if isinstance(module, nn.Conv2d):
                nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(module, nn.BatchNorm2d):
                nn.init.ones_(module.weight)
                nn.init.zeros_(module.bias)

    def feature_map(self, images: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) → the last stage's (B, 8·width, H/32, W/32) map (rounded up)."""
        if images.dim() != 4 or images.shape[1] != self.in_channels:
            raise ValueError(
                f"images must be (B, {self.in_channels}, H, W), got shape {tuple(images.shape)}"
            )
        x = self.maxpool(self.relu(self.bn1(self.conv1(images))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) images → (B, 8·width) globally average-pooled features."""
        return self.avgpool(self.feature_map(images)).flatten(1)
