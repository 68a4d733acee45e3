"""Recurrent CNN: feed-forward convolutions with recurrent convolutional layers.

RCLs sit after the second and third convolution, where the maps are 12x12 and
6x6 at the default input size: recurrence there costs little on a CPU and still
spreads context over the whole map within T steps (``components.trunks.RecurrentConvTrunk``).
"""

from __future__ import annotations

from dagger_lightning.models.base import PolicyModule
from dagger_lightning.models.components.trunks import CHANNELS, RecurrentConvTrunk


class RecurrentPolicy(PolicyModule):
    """Recurrent CNN policy (Liang & Hu's RCL in a driving classifier).

    Args:
        channels: output channels of the four stride-2 convolutions.
        recurrent_steps: T, recurrent iterations of each RCL (the paper used 4).
        **kwargs: the shared ``PolicyModule`` arguments.
    """

    def __init__(self, channels: tuple[int, int, int, int] = CHANNELS, recurrent_steps: int = 4, **kwargs) -> None:
        super().__init__(**kwargs)
        self.trunk = RecurrentConvTrunk(channels, recurrent_steps)
        self._build_head()
