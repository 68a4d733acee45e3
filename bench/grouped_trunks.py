"""What three half-width trunks would cost as one grouped convolution, at batch 1 on one thread.

The quickstart's three-network candidate (``--model.ensemble 3 --model.ensemble_trunks true
--model.channels "[8, 16, 32, 64]"``) forwards each rollout frame alone through three trunks in
turn, and each small convolution's call overhead dominates at batch 1 (docs/results/robust.md,
"Session of 2026-12-22 16:03 UTC": its fits took 1.46x the one network's). Here the same three
trunks, in eval mode, are rebuilt as one stack of convolutions: the first layer's three weights
stacked on its output channels (the frame is shared), the later ones with ``groups=3``, each
batch norm folded into its convolution. The script checks that the grouped stack gives the
three trunks' features, then times a frame through the full-width trunk, the three half-width
trunks in turn, and the grouped stack, alternated. Not part of ``make bench``: the grouped form
is not in the package yet; this is the figure that says whether to build it.

    python bench/grouped_trunks.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch import nn

from dagger_lightning.models.components.trunks import CHANNELS, ConvTrunk

HALF = tuple(c // 2 for c in CHANNELS)
MEMBERS = 3


def _folded(block: nn.Sequential) -> tuple[torch.Tensor, torch.Tensor]:
    """A ConvBlock's convolution with its eval-mode batch norm folded in: (weight, bias)."""
    conv, norm = block[0], block[1]
    scale = norm.weight / torch.sqrt(norm.running_var + norm.eps)
    return conv.weight * scale[:, None, None, None], norm.bias - norm.running_mean * scale


def grouped(trunks: list[ConvTrunk]) -> nn.Sequential:
    """The trunks as one stack: the first convolution shared by input, the rest grouped per trunk."""
    layers: list[nn.Module] = []
    for depth, blocks in enumerate(zip(*trunks, strict=True)):
        weights, biases = zip(*(_folded(block) for block in blocks), strict=True)
        first = blocks[0][0]
        groups = 1 if depth == 0 else len(trunks)
        conv = nn.Conv2d(
            first.in_channels * groups,
            first.out_channels * len(trunks),
            first.kernel_size,
            first.stride,
            first.padding,
            groups=groups,
        )
        conv.weight.data, conv.bias.data = torch.cat(weights), torch.cat(biases)
        layers += [conv, nn.ReLU()]
    return nn.Sequential(*layers).eval()


def _features(stack: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """The grouped stack's output as the trunks' flat features, side by side."""
    return torch.cat([torch.flatten(part, 1) for part in stack(x).chunk(MEMBERS, dim=1)], dim=1)


def _trained_like(trunk: ConvTrunk) -> ConvTrunk:
    """Batch-norm statistics and affine terms away from the identity, as training leaves them."""
    for module in trunk.modules():
        if isinstance(module, nn.BatchNorm2d):
            module.running_mean.uniform_(-0.1, 0.1)
            module.running_var.uniform_(0.5, 1.5)
            module.weight.data.uniform_(0.5, 1.5)
            module.bias.data.uniform_(-0.1, 0.1)
    return trunk.eval()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7, help="rounds of the three setups, in turn")
    args = parser.parse_args()
    torch.set_num_threads(1)  # as every rollout forward pass runs (models.base.frame_by_frame)
    torch.manual_seed(0)
    full = _trained_like(ConvTrunk(CHANNELS))
    halves = [_trained_like(ConvTrunk(HALF)) for _ in range(MEMBERS)]
    stack = grouped(halves)
    x = torch.randn(1, 3, 48, 48)
    setups = {
        f"one trunk {list(CHANNELS)}": lambda: full(x),
        f"{MEMBERS} trunks {list(HALF)}, in turn": lambda: [trunk(x) for trunk in halves],
        f"{MEMBERS} trunks {list(HALF)}, grouped": lambda: stack(x),
    }
    times: dict[str, list[float]] = {name: [] for name in setups}
    with torch.no_grad():
        gap = (_features(stack, x) - torch.cat([trunk(x) for trunk in halves], dim=1)).abs().max().item()
        print(f"grouped against the trunks in turn: features differ by at most {gap:.1e}")
        for _ in range(args.repeats):
            for name, forward in setups.items():
                for _ in range(50):
                    forward()
                start = time.perf_counter()
                for _ in range(500):
                    forward()
                times[name].append((time.perf_counter() - start) / 500 * 1e6)
    print(f"us per frame at batch 1, one thread, median of {args.repeats} rounds (range):")
    for name, values in times.items():
        print(f"  {name:<34} {statistics.median(values):6.0f} ({min(values):.0f}-{max(values):.0f})")


if __name__ == "__main__":
    main()
