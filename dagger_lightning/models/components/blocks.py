"""Convolution + batch norm + ReLU, the unit every trunk is made of."""

from __future__ import annotations

from torch import nn

# The paper's OriginalDrivingPolicy: 4x4 kernels, stride 2, padding 1 halve the map.
KERNEL, STRIDE, PADDING = 4, 2, 1


class ConvBlock(nn.Sequential):
    """A 4x4 stride-2 convolution (halves height and width), batch norm, ReLU.

    Args:
        in_channels: input feature maps.
        out_channels: output feature maps.
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__(
            nn.Conv2d(in_channels, out_channels, KERNEL, STRIDE, PADDING, bias=False),
            nn.BatchNorm2d(out_channels),
            nn.ReLU(inplace=True),
        )
