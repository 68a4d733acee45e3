"""Additive attention gate (Oktay et al. 2018, "Attention U-Net").

q = psi^T relu(W_x x + W_g g + b_g) + b_psi,  alpha = sigmoid(q),  out = x * alpha.
W_x, W_g and psi are 1x1 convolutions. The gating signal g comes from a coarser,
more semantic layer; it is resampled to x's grid so alpha has x's resolution.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class AttentionGate(nn.Module):
    """Gates fine features ``x`` with a coarse signal ``g``.

    Args:
        x_channels: channels of the gated features.
        g_channels: channels of the gating signal.
        inter_channels: width of the additive attention's hidden layer.
    """

    def __init__(self, x_channels: int, g_channels: int, inter_channels: int) -> None:
        super().__init__()
        self.theta_x = nn.Conv2d(x_channels, inter_channels, 1, bias=False)
        self.phi_g = nn.Conv2d(g_channels, inter_channels, 1, bias=True)
        self.psi = nn.Conv2d(inter_channels, 1, 1, bias=True)

    def forward(self, x: torch.Tensor, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(x * alpha, alpha)``; alpha has shape (B, 1, H_x, W_x) in [0, 1]."""
        gate = F.interpolate(self.phi_g(g), size=x.shape[-2:], mode="bilinear", align_corners=False)
        alpha = torch.sigmoid(self.psi(torch.relu(self.theta_x(x) + gate)))
        return x * alpha, alpha
