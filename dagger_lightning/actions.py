"""The discrete action set the classifiers predict, and its map to CarRacing actions.

CarRacing takes a continuous ``[steer, gas, brake]``. The paper's learners
classify instead (it bucketed steering into 20 ranges). Two modes:

- ``factorised`` (default): two heads, K steering buckets x 3 pedal classes
  (coast, gas, brake) with fixed magnitudes;
- ``steering-only`` (the paper's protocol): one head over K steering buckets; a
  cruise controller (the expert's speed loop) holds the pedals, so ``decode``
  leaves gas and brake at 0 for the caller to fill in.

Magnitudes: DESIGN.md ("The learner") measured that gas 1.0 drops the quantised
expert to 612-840 (wheel spin the classes cannot express), while gas 0.4-0.5 and
brake 0.3-0.5 keep it at the expert's own score.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FACTORISED = "factorised"
STEERING_ONLY = "steering-only"
MODES = (FACTORISED, STEERING_ONLY)
PEDAL_COAST, PEDAL_GAS, PEDAL_BRAKE = 0, 1, 2
PEDAL_NAMES = ("coast", "gas", "brake")
# An expert gas below this counts as coasting (its traction control feathers gas).
GAS_THRESHOLD = 0.1


@dataclass(frozen=True)
class ActionSet:
    """A discrete action set.

    Attributes:
        mode: ``factorised`` (steering x pedals) or ``steering-only``.
        steering_buckets: K, the number of steering classes (odd keeps a straight-ahead class).
        steer_limit: the outermost bucket's steering; buckets are evenly spaced in
            [-steer_limit, steer_limit]. The wheels stop at 0.4 rad, and larger
            commands only turn them there faster.
        gas: the gas pedal of the ``gas`` class.
        brake: the brake pedal of the ``brake`` class (0.9 and above locks the wheels).
    """

    mode: str = FACTORISED
    steering_buckets: int = 11
    steer_limit: float = 1.0
    gas: float = 0.5
    brake: float = 0.4

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"Unknown action mode {self.mode!r}; valid modes: {', '.join(MODES)}.")
        if self.steering_buckets < 2:
            raise ValueError(f"steering_buckets must be at least 2, got {self.steering_buckets}.")
        if not 0.0 < self.steer_limit <= 1.0:
            raise ValueError(f"steer_limit must be in (0, 1], got {self.steer_limit}.")
        if not 0.0 < self.gas <= 1.0:
            raise ValueError(f"gas must be in (0, 1], got {self.gas}.")
        if not 0.0 < self.brake <= 1.0:
            raise ValueError(f"brake must be in (0, 1], got {self.brake}.")

    @property
    def steering_values(self) -> np.ndarray:
        """(K,) the steering command of each bucket."""
        return np.linspace(-self.steer_limit, self.steer_limit, self.steering_buckets)

    @property
    def head_sizes(self) -> tuple[int, ...]:
        """Classes per classification head: (K, 3) or (K,)."""
        if self.mode == FACTORISED:
            return (self.steering_buckets, len(PEDAL_NAMES))
        return (self.steering_buckets,)

    @property
    def head_names(self) -> tuple[str, ...]:
        """Names of the heads, used in metric names (``val/acc_steer``)."""
        return ("steer", "pedal")[: len(self.head_sizes)]

    @property
    def predicts_pedals(self) -> bool:
        """False in steering-only mode, where a cruise controller holds the pedals."""
        return self.mode == FACTORISED

    def encode(self, actions: np.ndarray) -> np.ndarray:
        """Continuous actions (N, 3) -> class labels (N, heads), int64."""
        actions = np.asarray(actions, dtype=np.float64).reshape(-1, 3)
        steer = np.abs(actions[:, :1] - self.steering_values[None, :]).argmin(axis=1)
        if self.mode == STEERING_ONLY:
            return steer[:, None].astype(np.int64)
        pedal = np.full(len(actions), PEDAL_COAST, dtype=np.int64)
        pedal[actions[:, 1] > GAS_THRESHOLD] = PEDAL_GAS
        pedal[actions[:, 2] > 0.0] = PEDAL_BRAKE
        return np.stack([steer, pedal], axis=1).astype(np.int64)

    def decode(self, labels: np.ndarray) -> np.ndarray:
        """Class labels (N, heads) -> continuous actions (N, 3), float32.

        In steering-only mode gas and brake are 0: the caller's cruise control sets them.
        """
        labels = np.asarray(labels, dtype=np.int64).reshape(-1, len(self.head_sizes))
        actions = np.zeros((len(labels), 3), dtype=np.float32)
        actions[:, 0] = self.steering_values[labels[:, 0]]
        if self.mode == FACTORISED:
            actions[:, 1] = np.where(labels[:, 1] == PEDAL_GAS, self.gas, 0.0)
            actions[:, 2] = np.where(labels[:, 1] == PEDAL_BRAKE, self.brake, 0.0)
        return actions

    def quantise(self, actions: np.ndarray) -> np.ndarray:
        """``decode(encode(actions))``: what the best possible classifier would do."""
        return self.decode(self.encode(actions))
