"""Confidence intervals for returns pooled over training seeds and test episodes.

A cell of the report holds several runs (one per training seed), each with its
test episodes. Its interval comes from a two-level bootstrap: draw the runs with
replacement, then each drawn run's episodes with replacement, and recompute
the statistic; the 2.5th and 97.5th percentiles of the draws bound the 95%
interval. With one run it reduces to the plain bootstrap over episodes.

Why by hand: rliable's stratified bootstrap resamples runs (one score per run
and task), and scipy.stats.bootstrap resamples independent samples; neither
draws the episodes inside the runs it draws. The code below is those two
``integers`` draws and nothing else, and tests/test_intervals.py checks it
against a direct computation. The statistics follow Agarwal et al. (NeurIPS
2021, rliable): the mean, the interquartile mean (the mean of the middle 50%),
and the probability of improvement P(X > Y) + P(X = Y) / 2.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

BOOTSTRAP_DRAWS = 2000
CONFIDENCE = 0.95


def iqm(values: np.ndarray) -> float:
    """Interquartile mean: the mean of the values between the 25th and 75th percentile (by rank)."""
    ordered = np.sort(np.asarray(values, dtype=np.float64))
    cut = int(np.floor(0.25 * len(ordered)))
    return float(ordered[cut : len(ordered) - cut].mean())


def mean(values: np.ndarray) -> float:
    return float(np.mean(values))


@dataclass(frozen=True)
class Interval:
    """A statistic and its bootstrap interval."""

    value: float
    low: float
    high: float

    def __str__(self) -> str:
        return f"{self.value:.1f} [{self.low:.1f}, {self.high:.1f}]"

    @property
    def excludes_zero(self) -> bool:
        """A difference whose interval excludes 0 is significant."""
        return self.low > 0 or self.high < 0


def bootstrap_draws(
    runs: Sequence[Sequence[float]],
    statistic: Callable[[np.ndarray], float],
    draws: int = BOOTSTRAP_DRAWS,
    seed: int = 0,
) -> np.ndarray:
    """``draws`` values of ``statistic`` over runs drawn with replacement, then their episodes."""
    rng = np.random.default_rng(seed)
    samples = [np.asarray(r, dtype=np.float64) for r in runs if len(r)]
    if not samples:
        raise ValueError("A bootstrap needs at least one run with at least one episode.")
    out = np.empty(draws)
    for i in range(draws):
        picked = rng.integers(len(samples), size=len(samples))
        pooled = [samples[k][rng.integers(len(samples[k]), size=len(samples[k]))] for k in picked]
        out[i] = statistic(np.concatenate(pooled))
    return out


def interval(
    runs: Sequence[Sequence[float]],
    statistic: Callable[[np.ndarray], float] = mean,
    draws: int = BOOTSTRAP_DRAWS,
    seed: int = 0,
) -> Interval:
    """The statistic over all episodes of all runs, with its two-level bootstrap interval."""
    low, high = _bounds(bootstrap_draws(runs, statistic, draws, seed))
    return Interval(statistic(_pooled(runs)), low, high)


def difference(
    runs_x: Sequence[Sequence[float]],
    runs_y: Sequence[Sequence[float]],
    statistic: Callable[[np.ndarray], float] = mean,
    draws: int = BOOTSTRAP_DRAWS,
    seed: int = 0,
) -> Interval:
    """statistic(X) - statistic(Y) with its interval; an interval that excludes 0 is significant."""
    dx = bootstrap_draws(runs_x, statistic, draws, seed)
    dy = bootstrap_draws(runs_y, statistic, draws, seed + 1)
    low, high = _bounds(dx - dy)
    return Interval(statistic(_pooled(runs_x)) - statistic(_pooled(runs_y)), low, high)


def _pooled(runs: Sequence[Sequence[float]]) -> np.ndarray:
    return np.concatenate([np.asarray(r, dtype=np.float64) for r in runs])


def _bounds(draws: np.ndarray) -> tuple[float, float]:
    """The central ``CONFIDENCE`` share of the bootstrap draws."""
    tail = (1 - CONFIDENCE) / 2 * 100
    low, high = np.percentile(draws, [tail, 100 - tail])
    return float(low), float(high)


def probability_of_improvement(x: Sequence[float], y: Sequence[float]) -> float:
    """P(X > Y) + P(X = Y) / 2 for one episode of X against one of Y (all pairs)."""
    x = np.asarray(x, dtype=np.float64)[:, None]
    y = np.asarray(y, dtype=np.float64)[None, :]
    return float((x > y).mean() + 0.5 * (x == y).mean())


def performance_profile(values: Sequence[float], thresholds: np.ndarray) -> np.ndarray:
    """The share of episodes whose return exceeds each threshold (rliable's score distribution)."""
    values = np.asarray(values, dtype=np.float64)
    return (values[None, :] > np.asarray(thresholds)[:, None]).mean(axis=1)
