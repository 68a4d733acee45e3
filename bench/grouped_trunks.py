"""What an ensemble's trunks cost a rollout frame as one grouped stack, at batch 1 on one thread.

``--model.ensemble 3 --model.ensemble_trunks true --model.channels "[8, 16, 32, 64]"`` (the robust
recipe's learner; the quickstart's three-network candidate) has three whole trunks. Forwarded
in turn, each small convolution's call overhead dominates at batch 1. In eval mode the policy
now forwards them as one stack (``components.trunks.grouped_trunks``: the first layer's three
weights stacked on its output channels, the later ones with ``groups=3``, each batch norm
folded into its convolution). This script checks that the stack gives the three trunks'
features, then times, alternated: a frame through the trunks (the one full-width trunk, the
three half-width ones in turn, the grouped stack), and a whole ``act`` (frame in, action out)
of the one-network policy, the three-network policy in turn, and the same grouped. Last, the
quickstart's policy: three full-width networks (its rounds 4-6, ``EnsemblePolicy``), their
trunks in turn against one grouped stack (since 2026-12-25).

    python bench/grouped_trunks.py [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics

import models  # bench/models.py (bench/ is the script's folder)
import numpy as np
import torch
from torch import nn

from dagger_lightning.models import FeedForwardPolicy
from dagger_lightning.models.components.trunks import CHANNELS, ConvTrunk, grouped_trunks
from dagger_lightning.models.ensemble import EnsemblePolicy

HALF = [c // 2 for c in CHANNELS]
MEMBERS = 3


def _trained_like(module: nn.Module) -> nn.Module:
    """Batch-norm statistics and affine terms away from the identity, as training leaves them."""
    for m in module.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 1.5)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.1, 0.1)
    return module.eval()


class _InTurn(FeedForwardPolicy):
    """The three-network policy as it ran before the grouped stack: its trunks in turn."""

    def _grouped_stack(self, trunks):
        return None


class _InTurnSnapshot(EnsemblePolicy):
    """The quickstart's snapshot as it ran before 2026-12-25: each member's own forward pass."""

    def _groupable(self) -> bool:
        return False


def _timed(setups: dict, repeats: int, calls: int = 300) -> dict[str, list[float]]:
    """Microseconds per call of each setup, ``repeats`` rounds of the setups in turn."""
    times: dict[str, list[float]] = {name: [] for name in setups}
    for _ in range(repeats):
        for name, forward in setups.items():
            times[name].append(models.timed(forward, calls) * 1e6)
    return times


def _print(title: str, times: dict[str, list[float]], repeats: int) -> None:
    print(f"{title}, us per frame at batch 1, one thread, median of {repeats} rounds (range):")
    for name, values in times.items():
        print(f"  {name:<44} {statistics.median(values):6.0f} ({min(values):.0f}-{max(values):.0f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=7, help="rounds of the setups, in turn")
    args = parser.parse_args()
    torch.set_num_threads(1)  # as every rollout forward pass runs (models.base.frame_by_frame)
    torch.manual_seed(0)
    full = _trained_like(ConvTrunk(CHANNELS))
    halves = [_trained_like(ConvTrunk(HALF)) for _ in range(MEMBERS)]
    stack = grouped_trunks(halves)
    x = torch.randn(1, 3, 48, 48)
    policies = {
        f"one network {list(CHANNELS)}": _trained_like(FeedForwardPolicy(normalize="frame")),
        f"{MEMBERS} networks {HALF}, in turn": _trained_like(
            _InTurn(normalize="frame", ensemble=MEMBERS, ensemble_trunks=True, channels=HALF)
        ),
    }
    grouped_policy = FeedForwardPolicy(normalize="frame", ensemble=MEMBERS, ensemble_trunks=True, channels=HALF)
    grouped_policy.load_state_dict(policies[f"{MEMBERS} networks {HALF}, in turn"].state_dict())
    policies[f"{MEMBERS} networks {HALF}, grouped"] = grouped_policy.eval()
    obs = np.random.default_rng(0).integers(0, 255, (1, 96, 96, 3), dtype=np.uint8)
    with torch.no_grad():
        features = torch.cat([torch.flatten(part, 1) for part in stack(x).chunk(MEMBERS, dim=1)], dim=1)
        gap = (features - torch.cat([trunk(x) for trunk in halves], dim=1)).abs().max().item()
        print(f"grouped against the trunks in turn: features differ by at most {gap:.1e}")
        trunk_times = _timed(
            {
                f"one trunk {list(CHANNELS)}": lambda: full(x),
                f"{MEMBERS} trunks {HALF}, in turn": lambda: [trunk(x) for trunk in halves],
                f"{MEMBERS} trunks {HALF}, grouped": lambda: stack(x),
            },
            args.repeats,
        )
    _print("trunks alone", trunk_times, args.repeats)
    act_times = _timed({name: (lambda p=p: p.act(obs)) for name, p in policies.items()}, args.repeats)
    _print("a policy's act (frame in, action out)", act_times, args.repeats)
    rounds = [_trained_like(FeedForwardPolicy(normalize="frame")) for _ in range(MEMBERS)]
    snapshots = {
        f"{MEMBERS} networks {list(CHANNELS)}, in turn": _InTurnSnapshot(rounds),
        f"{MEMBERS} networks {list(CHANNELS)}, grouped": EnsemblePolicy(rounds),
    }
    gap = np.abs(np.subtract(*(p.act(obs) for p in snapshots.values()))).max()
    print(f"the snapshot grouped against in turn: actions differ by at most {gap:.1e}")
    snapshot_times = _timed({name: (lambda p=p: p.act(obs)) for name, p in snapshots.items()}, args.repeats)
    _print("the quickstart's snapshot (evaluate --ckpt_path round4-6.ckpt), act", snapshot_times, args.repeats)


if __name__ == "__main__":
    main()
