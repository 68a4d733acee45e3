"""Feed-forward CNN: the paper's OriginalDrivingPolicy.

Four 4x4 stride-2 convolutions with batch norm and ReLU (48 -> 24 -> 12 -> 6 -> 3
at the default input size; ``components.trunks.ConvTrunk``), then a fully
connected head.
"""

from __future__ import annotations

from dagger_lightning.models.base import PolicyModule
from dagger_lightning.models.components.trunks import CHANNELS, ConvTrunk


class FeedForwardPolicy(PolicyModule):
    """Feed-forward CNN policy: ``ConvTrunk`` under the classification heads.

    Args:
        channels: output channels of the four convolutions.
        **kwargs: the shared ``PolicyModule`` arguments (action set, optimiser, ...).
    """

    def __init__(self, channels: tuple[int, int, int, int] = CHANNELS, **kwargs) -> None:
        super().__init__(**kwargs)
        self.trunk = ConvTrunk(channels)
        self._build_head()
