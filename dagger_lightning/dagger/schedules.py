"""Beta schedules: the probability that the expert acts in DAgger round i.

Round 0 is the first collection (an untrained learner); ``first-round-only`` is
the schedule Ross et al. found best in practice (beta_0 = 1, then 0), and
``constant`` with beta = 1 is behaviour cloning.
"""

from __future__ import annotations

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
