"""ResNet encoders written in the project (no torchvision), in the style of timm's
``models/resnet.py``: the block class is injected, ``forward`` is a straight sequence of
named submodules, builders live at module level.

Shapes for a (B, C_in, H, W) input: stem -> (B, w0, H/4, W/4); stage k (k = 1..4) ->
(B, w_k, H / 2^(k+1), W / 2^(k+1)) with w = (64, 128, 256, 512) * width. TransFuser runs
the stages one by one so that it can fuse between them, hence :meth:`ResNet.stages`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from model.config import scaled_widths

STEM_KERNEL, STEM_STRIDE = 7, 2  # ResNet stem (He et al. 2016)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with a residual connection (ResNet-18/34 block)."""

    expansion = 1

    def __init__(self, in_ch: int, out_ch: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, out_ch, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_ch)
        self.act1 = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(out_ch, out_ch, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_ch)
        self.act2 = nn.ReLU(inplace=True)
        self.downsample: nn.Module = nn.Identity()
        if stride != 1 or in_ch != out_ch:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_ch, out_ch, 1, stride=stride, bias=False), nn.BatchNorm2d(out_ch)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = self.downsample(x)
        x = self.act1(self.bn1(self.conv1(x)))
        x = self.bn2(self.conv2(x))
        return self.act2(x + shortcut)


class ResNet(nn.Module):
    """A 4-stage ResNet without the classifier.

    block: the residual block class; layers: blocks per stage; widths: output channels per
    stage; in_chans: input channels (3 for RGB, 2 for the LiDAR BEV).
    """

    def __init__(
        self,
        block: type[BasicBlock],
        layers: Sequence[int],
        widths: Sequence[int],
        in_chans: int = 3,
    ) -> None:
        super().__init__()
        if len(layers) != 4 or len(widths) != 4:
            raise ValueError("a ResNet here has exactly 4 stages")
        stem_ch = widths[0]
        self.conv1 = nn.Conv2d(
            in_chans, stem_ch, STEM_KERNEL, stride=STEM_STRIDE, padding=STEM_KERNEL // 2, bias=False
        )
        self.bn1 = nn.BatchNorm2d(stem_ch)
        self.act1 = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        stages, in_ch = [], stem_ch
        for index, (count, out_ch) in enumerate(zip(layers, widths, strict=True)):
            stride = 1 if index == 0 else 2
            blocks = [block(in_ch, out_ch, stride)]
            blocks += [block(out_ch, out_ch) for _ in range(count - 1)]
            stages.append(nn.Sequential(*blocks))
            in_ch = out_ch
        self.layer1, self.layer2, self.layer3, self.layer4 = stages
        self.widths = tuple(widths)
        _init_weights(self)

    def stem(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_chans, H, W) -> (B, widths[0], H/4, W/4)."""
        return self.maxpool(self.act1(self.bn1(self.conv1(x))))

    def stages(self) -> tuple[nn.Module, nn.Module, nn.Module, nn.Module]:
        return self.layer1, self.layer2, self.layer3, self.layer4

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, in_chans, H, W) -> (B, widths[3], H/32, W/32)."""
        x = self.stem(x)
        x = self.layer1(x)
        x = self.layer2(x)
        x = self.layer3(x)
        return self.layer4(x)


def _init_weights(model: nn.Module) -> None:
    """Kaiming-normal convolutions, BatchNorm at identity (torchvision/timm defaults)."""
    for module in model.modules():
        if isinstance(module, nn.Conv2d):
            nn.init.kaiming_normal_(module.weight, mode="fan_out", nonlinearity="relu")
        elif isinstance(module, nn.BatchNorm2d):
            nn.init.ones_(module.weight)
            nn.init.zeros_(module.bias)


def resnet18(in_chans: int = 3, width: float = 1.0) -> ResNet:
    return ResNet(BasicBlock, (2, 2, 2, 2), scaled_widths(width), in_chans)


def resnet34(in_chans: int = 3, width: float = 1.0) -> ResNet:
    return ResNet(BasicBlock, (3, 4, 6, 3), scaled_widths(width), in_chans)
