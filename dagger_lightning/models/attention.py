"""CNN with additive attention gates, and its recurrent variant.

The deepest feature map is the gating signal g. Two gates weigh the finer maps
of the second and third convolution by alpha(x, g) in [0, 1] per pixel. The head
sees the global features (g, flattened) concatenated with each gate's attended
features pooled over space (sum of alpha * x over the sum of alpha, a soft
region-of-interest average).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from dagger_lightning.models.base import PolicyModule, evaluating
from dagger_lightning.models.components import (
    AttentionGate,
    ConvBlock,
    RecurrentConvLayer,
)


class AttentionPolicy(PolicyModule):
    """CNN policy with attention gates.

    Args:
        channels: output channels of the four stride-2 convolutions.
        attention_channels: width of each gate's hidden layer.
        **kwargs: the shared ``PolicyModule`` arguments.
    """

    recurrent = False

    def __init__(
        self,
        channels: tuple[int, int, int, int] = (16, 32, 64, 128),
        attention_channels: int = 32,
        recurrent_steps: int = 0,
        **kwargs,
    ) -> None:
        super().__init__(**kwargs)
        if len(channels) != 4 or min(channels) < 1:
            raise ValueError(f"channels must be four positive integers, got {channels}.")
        if attention_channels < 1:
            raise ValueError(f"attention_channels must be at least 1, got {attention_channels}.")
        if self.recurrent and recurrent_steps < 1:
            raise ValueError(f"recurrent_steps must be at least 1, got {recurrent_steps}.")
        c1, c2, c3, c4 = channels

        def stage(a: int, b: int) -> nn.Module:
            if not self.recurrent:
                return ConvBlock(a, b)
            return nn.Sequential(ConvBlock(a, b), RecurrentConvLayer(b, recurrent_steps))

        self.stem = ConvBlock(3, c1)
        self.stage2 = stage(c1, c2)
        self.stage3 = stage(c2, c3)
        self.stage4 = ConvBlock(c3, c4)
        self.gates = nn.ModuleList(
            [
                AttentionGate(c2, c4, attention_channels),
                AttentionGate(c3, c4, attention_channels),
            ]
        )
        self._build_head()

    def _forward_maps(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor], list[torch.Tensor]]:
        x2 = self.stage2(self.stem(x))
        x3 = self.stage3(x2)
        g = self.stage4(x3)
        attended, alphas = zip(*(gate(fine, g) for gate, fine in zip(self.gates, (x2, x3))))
        return g, list(attended), list(alphas)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        g, attended, alphas = self._forward_maps(x)
        pooled = [a.sum(dim=(2, 3)) / alpha.sum(dim=(2, 3)).clamp_min(1e-6) for a, alpha in zip(attended, alphas)]
        return torch.cat([torch.flatten(g, 1), *pooled], dim=1)

    @torch.no_grad()
    def attention_maps(self, frames: torch.Tensor) -> torch.Tensor:
        """Attention coefficients ``[B, gates, H, W]`` in [0, 1] on the frames' own grid."""
        size = frames.shape[1:3] if frames.dtype == torch.uint8 else frames.shape[-2:]
        with evaluating(self):
            _, _, alphas = self._forward_maps(self.preprocess(frames))
        return torch.cat(
            [F.interpolate(alpha, size=tuple(size), mode="bilinear", align_corners=False) for alpha in alphas],
            dim=1,
        ).clamp_(0.0, 1.0)


class RecurrentAttentionPolicy(AttentionPolicy):
    """Recurrent CNN with attention gates: RCLs in the trunk, gates on top.

    Args:
        channels: output channels of the four stride-2 convolutions.
        attention_channels: width of each gate's hidden layer.
        recurrent_steps: T, recurrent iterations of each RCL (the paper used 4).
        **kwargs: the shared ``PolicyModule`` arguments.
    """

    recurrent = True

    def __init__(
        self,
        channels: tuple[int, int, int, int] = (16, 32, 64, 128),
        attention_channels: int = 32,
        recurrent_steps: int = 4,
        **kwargs,
    ) -> None:
        super().__init__(channels, attention_channels, recurrent_steps, **kwargs)
