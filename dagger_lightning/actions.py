"""The discrete action set the classifiers predict, and its map to CarRacing actions.

CarRacing takes a continuous ``[steer, gas, brake]``. The paper's learners
classify instead (it bucketed steering into 20 ranges). Two modes:

- ``factorised`` (default): two heads, K steering buckets x pedal classes:
  coast, one class per gas level and one per brake level (one of each by
  default: coast, gas, brake);
- ``steering-only`` (the paper's protocol): one head over K steering buckets; a
  cruise controller (the expert's speed loop) holds the pedals, so ``decode``
  leaves gas and brake at 0 for the caller to fill in.

Magnitudes: docs/design.md ("The action set") measured that gas 1.0 drops the quantised
expert to 612-840 (wheel spin the classes cannot express), while gas 0.4-0.5 and
brake 0.3-0.5 keep it at the expert's own score.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

FACTORISED = "factorised"
STEERING_ONLY = "steering-only"
MODES = (FACTORISED, STEERING_ONLY)
# How a learner's steering head becomes a command: its most likely bucket, its
# probabilities times the buckets' steering (continuous, between the buckets), or the
# same over the most likely bucket and its two neighbours.
STEERING_DECODES = ("argmax", "expected", "local")
PEDAL_COAST = 0
# An expert gas below this counts as coasting (its traction control feathers gas);
# an action set whose gas class is weaker uses half its gas instead, so that a
# decoded gas class always encodes back to gas.
GAS_THRESHOLD = 0.1
# Steering commands this close to a midpoint between two buckets count as ties;
# a tie goes to the bucket nearer straight ahead, the same on both sides.
_TIE_TOLERANCE = 1e-9


@dataclass(frozen=True)
class ActionSet:
    """A discrete action set.

    Attributes:
        mode: ``factorised`` (steering x pedals) or ``steering-only``.
        steering_buckets: K, the number of steering classes (odd keeps a straight-ahead class).
        steer_limit: the outermost bucket's steering; buckets are evenly spaced in
            [-steer_limit, steer_limit]. The wheels stop at 0.4 rad, and larger
            commands only turn them there faster.
        gas: the gas pedal of the ``gas`` class, or a list of levels, one class each
            (the expert's gas goes to the nearest).
        brake: the brake pedal of the ``brake`` class, or a list of levels (0.9 and
            above locks the wheels).
    """

    mode: str = FACTORISED
    steering_buckets: int = 11
    steer_limit: float = 1.0
    gas: float | tuple[float, ...] = 0.5
    brake: float | tuple[float, ...] = 0.4

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"Unknown action mode {self.mode!r}; valid modes: {', '.join(MODES)}.")
        if self.steering_buckets < 2:
            raise ValueError(f"steering_buckets must be at least 2, got {self.steering_buckets}.")
        if not 0.0 < self.steer_limit <= 1.0:
            raise ValueError(f"steer_limit must be in (0, 1], got {self.steer_limit}.")
        for name in ("gas", "brake"):
            value = getattr(self, name)
            levels = _levels(value)
            if not levels or not all(0.0 < v <= 1.0 for v in levels) or len(set(levels)) != len(levels):
                raise ValueError(f"{name} must be a value in (0, 1] or a list of distinct ones, got {value}.")
            if not isinstance(value, (int, float)):
                object.__setattr__(self, name, levels)  # a list from a config, kept as a sorted tuple

    @cached_property
    def gas_levels(self) -> tuple[float, ...]:
        """The gas of each gas class, ascending (computed once: encode runs every rollout step)."""
        return _levels(self.gas)

    @cached_property
    def brake_levels(self) -> tuple[float, ...]:
        """The brake of each brake class, ascending."""
        return _levels(self.brake)

    @cached_property
    def steering_values(self) -> np.ndarray:
        """(K,) the steering command of each bucket (read-only, computed once: encode and decode
        read it every rollout step)."""
        values = np.linspace(-self.steer_limit, self.steer_limit, self.steering_buckets)
        values.flags.writeable = False
        return values

    @property
    def head_sizes(self) -> tuple[int, ...]:
        """Classes per classification head: (K, 3) or (K,)."""
        if self.mode == FACTORISED:
            return (self.steering_buckets, 1 + len(self.gas_levels) + len(self.brake_levels))
        return (self.steering_buckets,)

    @property
    def head_names(self) -> tuple[str, ...]:
        """Names of the heads, used in metric names (``val/acc_steer``)."""
        return ("steer", "pedal")[: len(self.head_sizes)]

    @property
    def predicts_pedals(self) -> bool:
        """False in steering-only mode, where a cruise controller holds the pedals."""
        return self.mode == FACTORISED

    @property
    def gas_threshold(self) -> float:
        """Expert gas above this encodes as the ``gas`` class."""
        return min(GAS_THRESHOLD, self.gas_levels[0] / 2)

    def encode(self, actions: np.ndarray) -> np.ndarray:
        """Continuous actions (N, 3) -> class labels (N, heads), int64.

        Steering goes to the nearest bucket; a command midway between two goes to
        the one nearer straight ahead (so -x and +x encode to mirrored buckets).
        """
        actions = np.asarray(actions, dtype=np.float64).reshape(-1, 3)
        values = self.steering_values[None, :]
        distance = np.abs(actions[:, :1] - values)
        nearest = distance <= distance.min(axis=1, keepdims=True) + _TIE_TOLERANCE
        steer = np.where(nearest, np.abs(values), np.inf).argmin(axis=1)
        if self.mode == STEERING_ONLY:
            return steer[:, None].astype(np.int64)
        gas, brake = np.array(self.gas_levels), np.array(self.brake_levels)
        pedal = np.full(len(actions), PEDAL_COAST, dtype=np.int64)
        gassing = actions[:, 1] > self.gas_threshold
        pedal[gassing] = 1 + np.abs(actions[gassing, 1:2] - gas[None]).argmin(axis=1)
        braking = actions[:, 2] > 0.0
        pedal[braking] = 1 + len(gas) + np.abs(actions[braking, 2:3] - brake[None]).argmin(axis=1)
        return np.stack([steer, pedal], axis=1).astype(np.int64)

    def decode(self, labels: np.ndarray) -> np.ndarray:
        """Class labels (N, heads) -> continuous actions (N, 3), float32.

        In steering-only mode gas and brake are 0: the caller's cruise control sets them.
        """
        labels = np.asarray(labels, dtype=np.int64).reshape(-1, len(self.head_sizes))
        actions = np.zeros((len(labels), 3), dtype=np.float32)
        actions[:, 0] = self.steering_values[labels[:, 0]]
        if self.mode == FACTORISED:
            gas = np.array((0.0, *self.gas_levels, *[0.0] * len(self.brake_levels)), dtype=np.float32)
            brake = np.array((0.0, *[0.0] * len(self.gas_levels), *self.brake_levels), dtype=np.float32)
            actions[:, 1] = gas[labels[:, 1]]
            actions[:, 2] = brake[labels[:, 1]]
        return actions

    def quantise(self, actions: np.ndarray) -> np.ndarray:
        """``decode(encode(actions))``: what the best possible classifier would do."""
        return self.decode(self.encode(actions))


def _levels(value: float | tuple[float, ...] | list[float]) -> tuple[float, ...]:
    """One pedal value or several, as a sorted tuple of floats."""
    return (float(value),) if isinstance(value, (int, float)) else tuple(sorted(float(v) for v in value))
