"""Plain ``nn.Module`` building blocks shared by the policy architectures."""

from dagger_lightning.models.components.attention import AttentionGate
from dagger_lightning.models.components.blocks import ConvBlock
from dagger_lightning.models.components.rcl import RecurrentConvLayer

__all__ = ["AttentionGate", "ConvBlock", "RecurrentConvLayer"]
