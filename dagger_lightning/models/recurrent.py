"""Recurrent CNN: feed-forward convolutions with recurrent convolutional layers.

RCLs sit after the second and third convolution, where the maps are 12x12 and
6x6 at the default input size: recurrence there costs little on a CPU and still
spreads context over the whole map within T steps.
"""

from __future__ import annotations

from torch import nn

from dagger_lightning.models.base import PolicyModule
from dagger_lightning.models.components import ConvBlock, RecurrentConvLayer


class RecurrentPolicy(PolicyModule):
    """Recurrent CNN policy (Liang & Hu's RCL in a driving classifier).

    Args:
        channels: output channels of the four stride-2 convolutions.
        recurrent_steps: T, recurrent iterations of each RCL (the paper used 4).
        **kwargs: the shared ``PolicyModule`` arguments.
    """

    def __init__(
        self,
        channels: tuple[int, int, int, int] = (16, 32, 64, 128),
        recurrent_steps: int = 4,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        if len(channels) != 4 or min(channels) < 1:
            raise ValueError(f"channels must be four positive integers, got {channels}.")
        if recurrent_steps < 1:
            raise ValueError(f"recurrent_steps must be at least 1, got {recurrent_steps}.")
        c1, c2, c3, c4 = channels
        self.trunk = nn.Sequential(
            ConvBlock(3, c1),
            ConvBlock(c1, c2),
            RecurrentConvLayer(c2, recurrent_steps),
            ConvBlock(c2, c3),
            RecurrentConvLayer(c3, recurrent_steps),
            ConvBlock(c3, c4),
        )
        self._build_head()
