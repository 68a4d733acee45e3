"""The networks of the policies: plain ``nn.Module`` trunks, preprocessed frames -> flat features.

A trunk knows nothing of actions, losses or Lightning: ``PolicyModule`` (the
system) puts its heads on top, and any trunk here, or any module of your own
that maps ``[B, 3, S, S]`` to features, can be given to it as ``trunk``
(``--model PolicyModule --model.trunk ConvTrunk``, as lightning-hydra-template
injects its ``net``). Each trunk keeps its constructor arguments in
``init_args``, so a checkpoint can rebuild it.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_weights

from dagger_lightning.models.components.attention import AttentionGate
from dagger_lightning.models.components.blocks import ConvBlock
from dagger_lightning.models.components.rcl import RecurrentConvLayer

CHANNELS = (16, 32, 64, 128)


def _check_channels(channels) -> tuple[int, ...]:
    if len(channels) != 4 or min(channels) < 1:
        raise ValueError(f"channels must be four positive integers, got {channels}.")
    return tuple(int(c) for c in channels)


def _check_steps(recurrent_steps: int) -> None:
    if recurrent_steps < 1:
        raise ValueError(f"recurrent_steps must be at least 1, got {recurrent_steps}.")


class ConvTrunk(nn.Sequential):
    """The paper's feed-forward CNN: four 4x4 stride-2 convolutions with batch norm and ReLU.

    Args:
        channels: output channels of the four convolutions.
    """

    def __init__(self, channels: tuple[int, int, int, int] = CHANNELS) -> None:
        widths = (3, *_check_channels(channels))
        super().__init__(*(ConvBlock(a, b) for a, b in zip(widths, widths[1:])))
        self.init_args = {"channels": list(widths[1:])}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.flatten(super().forward(x), 1)


def _folded(block: ConvBlock) -> tuple[torch.Tensor, torch.Tensor]:
    """A ConvBlock's convolution with its eval-mode batch norm folded in: (weight, bias)."""
    conv, norm = block[0], block[1]
    return fuse_conv_bn_weights(
        conv.weight, conv.bias, norm.running_mean, norm.running_var, norm.eps, norm.weight, norm.bias
    )


@torch.no_grad()
def grouped_trunks(trunks: list[ConvTrunk]) -> nn.Sequential:
    """Several ConvTrunks of one shape, in eval mode, as one stack of convolutions.

    The first layer's weights are stacked on its output channels (the input is shared), the
    later layers are grouped per trunk (``groups=K``), and each batch norm is folded into its
    convolution. The stack's output, split in K along the channels, is each trunk's map to
    ~5e-7. At batch 1 on the CPU each small convolution costs mostly its call: three half-width
    trunks in turn take ~3x what the grouped stack does (``python bench/grouped_trunks.py``).
    The weights are copies, so the stack must be rebuilt when the trunks train.
    """
    if len({tuple(t.init_args["channels"]) for t in trunks}) != 1:
        raise ValueError("grouped_trunks needs trunks of one shape.")
    layers: list[nn.Module] = []
    for depth, blocks in enumerate(zip(*trunks, strict=True)):
        weights, biases = zip(*(_folded(block) for block in blocks), strict=True)
        conv = blocks[0][0]
        groups = 1 if depth == 0 else len(trunks)
        stacked = nn.Conv2d(
            conv.in_channels * groups,
            conv.out_channels * len(trunks),
            conv.kernel_size,
            conv.stride,
            conv.padding,
            groups=groups,
        ).to(conv.weight)
        stacked.weight.copy_(torch.cat(weights))
        stacked.bias.copy_(torch.cat(biases))
        layers += [stacked, nn.ReLU(inplace=True)]
    return nn.Sequential(*layers).eval()


class RecurrentConvTrunk(nn.Sequential):
    """The recurrent CNN: RCLs after the second and third convolution (12x12 and 6x6 maps at
    48x48 input), where recurrence costs little and still spreads context over the map.

    Args:
        channels: output channels of the four stride-2 convolutions.
        recurrent_steps: T, recurrent iterations of each RCL (the paper used 4).
    """

    def __init__(self, channels: tuple[int, int, int, int] = CHANNELS, recurrent_steps: int = 4) -> None:
        c1, c2, c3, c4 = _check_channels(channels)
        _check_steps(recurrent_steps)
        super().__init__(
            ConvBlock(3, c1),
            ConvBlock(c1, c2),
            RecurrentConvLayer(c2, recurrent_steps),
            ConvBlock(c2, c3),
            RecurrentConvLayer(c3, recurrent_steps),
            ConvBlock(c3, c4),
        )
        self.init_args = {"channels": [c1, c2, c3, c4], "recurrent_steps": recurrent_steps}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.flatten(super().forward(x), 1)


class AttentionTrunk(nn.Module):
    """CNN with two additive attention gates (optionally with RCLs in its stages).

    The deepest map is the gating signal g; the gates weigh the maps of the second
    and third convolution by alpha(x, g) in [0, 1] per pixel. The features are g
    flattened, then each gate's attended features pooled over space (sum of
    alpha * x over the sum of alpha: a soft region-of-interest average).

    Args:
        channels: output channels of the four stride-2 convolutions.
        attention_channels: width of each gate's hidden layer.
        recurrent_steps: 0 for plain stages, else T of an RCL after stages 2 and 3.
    """

    def __init__(
        self, channels: tuple[int, int, int, int] = CHANNELS, attention_channels: int = 32, recurrent_steps: int = 0
    ) -> None:
        super().__init__()
        c1, c2, c3, c4 = _check_channels(channels)
        if attention_channels < 1:
            raise ValueError(f"attention_channels must be at least 1, got {attention_channels}.")
        if recurrent_steps < 0:
            raise ValueError(f"recurrent_steps must be >= 0 (0: no recurrence), got {recurrent_steps}.")

        def stage(a: int, b: int) -> nn.Module:
            if not recurrent_steps:
                return ConvBlock(a, b)
            return nn.Sequential(ConvBlock(a, b), RecurrentConvLayer(b, recurrent_steps))

        self.stem = ConvBlock(3, c1)
        self.stage2 = stage(c1, c2)
        self.stage3 = stage(c2, c3)
        self.stage4 = ConvBlock(c3, c4)
        self.gates = nn.ModuleList(
            [AttentionGate(c2, c4, attention_channels), AttentionGate(c3, c4, attention_channels)]
        )
        self.init_args = {
            "channels": [c1, c2, c3, c4],
            "attention_channels": attention_channels,
            "recurrent_steps": recurrent_steps,
        }

    def maps(self, x: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor], list[torch.Tensor]]:
        """g, each gate's attended map and each gate's coefficients alpha ``[B, 1, h, w]``."""
        x2 = self.stage2(self.stem(x))
        x3 = self.stage3(x2)
        g = self.stage4(x3)
        attended, alphas = zip(*(gate(fine, g) for gate, fine in zip(self.gates, (x2, x3))))
        return g, list(attended), list(alphas)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        g, attended, alphas = self.maps(x)
        pooled = [a.sum(dim=(2, 3)) / alpha.sum(dim=(2, 3)).clamp_min(1e-6) for a, alpha in zip(attended, alphas)]
        return torch.cat([torch.flatten(g, 1), *pooled], dim=1)


class PilotNetTrunk(nn.Sequential):
    """NVIDIA DAVE-2's convolutions: 24/36/48 5x5 stride 2, then 64/64 3x3, batch norm and ReLU
    (96 -> 46 -> 21 -> 9 -> 7 -> 5 at 96x96 input)."""

    LAYERS = ((24, 5, 2), (36, 5, 2), (48, 5, 2), (64, 3, 1), (64, 3, 1))

    def __init__(self) -> None:
        layers, width = [], 3
        for out, kernel, stride in self.LAYERS:
            layers += [nn.Conv2d(width, out, kernel, stride), nn.BatchNorm2d(out), nn.ReLU(inplace=True)]
            width = out
        super().__init__(*layers)
        self.init_args = {}

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.flatten(super().forward(x), 1)
