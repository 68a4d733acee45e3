"""Beta schedules: the probability that the expert acts in DAgger round i.

Round 0 is the first collection (an untrained learner); ``first-round-only`` is
the schedule Ross et al. found best in practice (beta_0 = 1, then 0), and
``constant`` with beta = 1 is behaviour cloning. And the learning rate's schedule within
each round (``--dagger.lr_schedule``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SCHEDULES = ("constant", "linear", "exponential", "first-round-only")


@dataclass(frozen=True)
class BetaSchedule:
    """beta(i) for rounds i = 0 .. rounds - 1.

    Attributes:
        name: ``constant`` (beta = value), ``linear`` (1 -> 0 over the rounds),
            ``exponential`` (decay ** i) or ``first-round-only`` (1, then 0).
        rounds: number of rounds (``linear`` reaches 0 in the last one).
        value: beta of the ``constant`` schedule, in [0, 1].
        decay: p of the ``exponential`` schedule, in [0, 1].
    """

    name: str = "first-round-only"
    rounds: int = 4
    value: float = 1.0
    decay: float = 0.5

    def __post_init__(self) -> None:
        if self.name not in SCHEDULES:
            raise ValueError(f"Unknown beta schedule {self.name!r}; valid: {', '.join(SCHEDULES)}.")
        if self.rounds < 1:
            raise ValueError(f"dagger.rounds must be at least 1, got {self.rounds}.")
        if not 0.0 <= self.value <= 1.0:
            raise ValueError(f"dagger.beta_value must be in [0, 1], got {self.value}.")
        if not 0.0 <= self.decay <= 1.0:
            raise ValueError(f"dagger.beta_decay must be in [0, 1], got {self.decay}.")

    def __call__(self, round_index: int) -> float:
        if self.name == "constant":
            return self.value
        if self.name == "linear":
            return 1.0 - round_index / max(self.rounds - 1, 1)
        if self.name == "exponential":
            return self.decay**round_index
        return 1.0 if round_index == 0 else 0.0


LR_SCHEDULES = ("constant", "cosine")


def check_lr_schedule(name: str) -> str:
    if name not in LR_SCHEDULES:
        raise ValueError(f"Unknown --dagger.lr_schedule {name!r}; valid: {', '.join(LR_SCHEDULES)}.")
    return name


def round_lr_factor(name: str, step: int, steps: int) -> float:
    """The share of ``--model.lr`` at optimiser step ``step`` of a round's ``steps``.

    ``constant``: 1 throughout. ``cosine``: a half cosine from 1 at the round's first step
    down towards 0 at its end, restarted every round (SGDR, Loshchilov & Hutter, ICLR 2017),
    so each round ends on annealed weights instead of one noisy point of a constant step.
    """
    if name == "constant":
        return 1.0
    return 0.5 * (1.0 + math.cos(math.pi * step / steps))
