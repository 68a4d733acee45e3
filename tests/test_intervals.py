"""Bootstrap intervals, IQM, probability of improvement and profiles against direct computations."""

import itertools

import numpy as np
import pytest

from dagger_lightning.evaluation.intervals import (
    bootstrap_draws,
    difference,
    interval,
    iqm,
    mean,
    performance_profile,
    probability_of_improvement,
)


def test_one_run_bootstrap_matches_the_exact_bootstrap_distribution():
    # Three episodes: all 27 equally likely resamples give the exact distribution of the mean.
    sample = [0.0, 10.0, 50.0]
    exact = np.array([np.mean(c) for c in itertools.product(sample, repeat=3)])
    draws = bootstrap_draws([sample], mean, draws=20000, seed=3)
    for value in np.unique(exact):  # the same distribution function at every point of its support
        assert (draws <= value + 1e-9).mean() == pytest.approx((exact <= value + 1e-9).mean(), abs=0.015)


def test_large_sample_interval_matches_the_normal_approximation():
    rng = np.random.default_rng(0)
    sample = rng.normal(900.0, 40.0, size=400)
    ci = interval([sample], mean, draws=4000)
    half = 1.96 * sample.std() / np.sqrt(len(sample))
    assert ci.value == pytest.approx(sample.mean())
    assert ci.low == pytest.approx(sample.mean() - half, abs=0.6)
    assert ci.high == pytest.approx(sample.mean() + half, abs=0.6)


def test_two_level_bootstrap_widens_with_the_spread_between_runs():
    rng = np.random.default_rng(1)
    alike = [rng.normal(900, 20, 20) for _ in range(3)]
    apart = [rng.normal(m, 20, 20) for m in (800, 900, 1000)]
    width = lambda runs: interval(runs).high - interval(runs).low  # noqa: E731
    assert width(apart) > 3 * width(alike)


def test_iqm_is_the_mean_of_the_middle_half():
    assert iqm(np.array([-1000.0, 1.0, 2.0, 3.0, 4.0, 5000.0, 6.0, 7.0])) == pytest.approx(np.mean([2, 3, 4, 6]))


def test_difference_is_significant_only_where_the_gap_exceeds_the_noise():
    rng = np.random.default_rng(2)
    base = [rng.normal(900, 10, 30)]
    assert difference([rng.normal(700, 10, 30)], base).high < 0
    same = difference([rng.normal(900, 10, 30)], base)
    assert same.low < 0 < same.high


def test_probability_of_improvement_and_profile_by_direct_count():
    x, y = [1.0, 2.0, 3.0], [2.0, 2.0]
    # pairs: (1,2)x2 lose, (2,2)x2 tie, (3,2)x2 win -> (2 + 0.5 * 2) / 6
    assert probability_of_improvement(x, y) == pytest.approx(0.5)
    np.testing.assert_allclose(performance_profile([100, 500, 900, 950], np.array([0, 600, 925])), [1.0, 0.5, 0.25])
