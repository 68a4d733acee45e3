"""Recurrent convolutional layer (Liang & Hu 2015), with per-step batch norm.

x(0) = relu(norm_0(w_f * u)),  x(t) = relu(norm_t(w_f * u + w_r * x(t - 1))).
The feed-forward drive ``w_f * u`` is computed once; the recurrent weights
``w_r`` are shared over the T steps, so depth grows with T and parameters do not.
"""

from __future__ import annotations

import torch
from torch import nn


class RecurrentConvLayer(nn.Module):
    """One RCL; keeps the spatial size and the channel count.

    Args:
        channels: feature maps in and out.
        steps: T, recurrent iterations after the feed-forward pass (the paper used 4).
        kernel_size: kernel of both the feed-forward and the recurrent convolution.
    """

    def __init__(self, channels: int, steps: int = 4, kernel_size: int = 3) -> None:
        super().__init__()
        if steps < 1:
            raise ValueError(f"recurrent_steps must be at least 1, got {steps}.")
        padding = kernel_size // 2
        self.steps = steps
        self.feedforward = nn.Conv2d(channels, channels, kernel_size, padding=padding, bias=False)
        self.recurrent = nn.Conv2d(channels, channels, kernel_size, padding=padding, bias=False)
        # Statistics differ per step (the state grows), so each step has its own norm.
        self.norms = nn.ModuleList(nn.BatchNorm2d(channels) for _ in range(steps + 1))

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        drive = self.feedforward(u)
        x = torch.relu(self.norms[0](drive))
        for t in range(1, self.steps + 1):
            x = torch.relu(self.norms[t](drive + self.recurrent(x)))
        return x
