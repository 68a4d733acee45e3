"""Feed-forward CNN: the paper's OriginalDrivingPolicy.

Four 4x4 stride-2 convolutions with batch norm and ReLU (48 -> 24 -> 12 -> 6 -> 3
at the default input size), then a fully connected head.
"""

from __future__ import annotations

from torch import nn

from dagger_lightning.models.base import PolicyModule
from dagger_lightning.models.components import ConvBlock


class FeedForwardPolicy(PolicyModule):
    """Feed-forward CNN policy.

    Args:
        channels: output channels of the four convolutions.
        **kwargs: the shared ``PolicyModule`` arguments (action set, optimiser, ...).
    """

    def __init__(self, channels: tuple[int, int, int, int] = (16, 32, 64, 128), **kwargs) -> None:
        super().__init__(**kwargs)
        if len(channels) != 4 or min(channels) < 1:
            raise ValueError(f"channels must be four positive integers, got {channels}.")
        widths = (3, *channels)
        self.trunk = nn.Sequential(*(ConvBlock(a, b) for a, b in zip(widths, widths[1:])))
        self._build_head()
