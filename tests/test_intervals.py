"""meps-dist report's interval estimates (meps_dist_cli/intervals.py) against hand computations."""

import numpy as np
import pytest

from meps_dist_cli import intervals

FINALS = np.array([1963.9, 3139.8, 3237.6, 3306.4, 3383.0])  # MEPS on Hopper, 5 seeds (results/entropy)


def hand_percentile_bootstrap_of_the_mean(x, reps=200_000, seed=1):
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), size=(reps, len(x)))].mean(axis=1)
    return np.percentile(means, [2.5, 97.5])


def test_the_mean_and_its_interval_agree_with_a_bootstrap_by_hand():
    out = intervals.mean_and_iqm(FINALS)
    assert out["mean"] == pytest.approx(FINALS.mean())
    low, high = hand_percentile_bootstrap_of_the_mean(FINALS)
    # two bootstraps of the same data with other random draws: their 95% bounds agree to 1% of the spread
    assert out["mean_lo"] == pytest.approx(low, abs=0.01 * np.ptp(FINALS))
    assert out["mean_hi"] == pytest.approx(high, abs=0.01 * np.ptp(FINALS))
    assert out["mean_lo"] < out["mean"] < out["mean_hi"]
    # the IQM of 5 seeds trims one from each end
    assert out["iqm"] == pytest.approx(np.mean(np.sort(FINALS)[1:-1]))
    assert out == intervals.mean_and_iqm(FINALS[::-1])  # a fixed random state: the same report every time


def test_probability_of_improvement_counts_pairs_and_ties_half():
    assert intervals.probability_of_improvement([3, 4], [1, 2]) == 1.0
    assert intervals.probability_of_improvement([1, 2], [3, 4]) == 0.0
    assert intervals.probability_of_improvement([1, 3], [2, 2]) == 0.5
    assert intervals.probability_of_improvement([2], [2]) == 0.5


def test_a_two_sample_interval_resamples_each_side_on_its_own():
    x, y = np.array([5.0, 6.0, 7.0]), np.array([1.0, 2.0, 3.0, 4.0])
    point, low, high = intervals.two_sample_interval(x, y, intervals.probability_of_improvement, reps=5000)
    assert point == low == high == 1.0  # every resample of x lies above every resample of y
    point, low, high = intervals.two_sample_interval(x, y, lambda a, b: a.mean(-1) - b.mean(-1), reps=20_000)
    rng = np.random.default_rng(3)
    diffs = x[rng.integers(0, 3, (20_000, 3))].mean(1) - y[rng.integers(0, 4, (20_000, 4))].mean(1)
    assert point == pytest.approx(3.5)
    assert (low, high) == pytest.approx(tuple(np.percentile(diffs, [2.5, 97.5])), abs=0.1)


@pytest.mark.parametrize(
    "statistic",
    [intervals.probability_of_improvement, intervals.std_ratio, lambda a, b: intervals.std_ratio(a, b, ddof=1)],
)
def test_a_batch_of_resamples_gives_what_one_call_per_resample_gives(statistic):
    x, y = np.array([3.0, 1.0, 4.0, 1.0, 5.0]), np.array([9.0, 2.0, 6.0, 5.0, 3.0])
    point, low, high = intervals.two_sample_interval(x, y, statistic, reps=2000)
    rng = np.random.default_rng(intervals.SEED)
    xs, ys = np.sort(x)[rng.integers(0, 5, (2000, 5))], np.sort(y)[rng.integers(0, 5, (2000, 5))]
    one_by_one = np.array([statistic(a, b) for a, b in zip(xs, ys)])
    assert (low, high) == pytest.approx(
        tuple(np.percentile(one_by_one[np.isfinite(one_by_one)], [2.5, 97.5])), rel=1e-12
    )
    assert point == pytest.approx(statistic(x, y), rel=1e-12) and isinstance(point, float)


def test_the_iqm_is_scipys_trimmed_mean_and_the_profile_counts_runs_above_tau():
    x = np.array([5.0, 1.0, 9.0, 3.0, 7.0, 2.0, 8.0, 4.0])
    assert intervals.iqm(x) == np.mean([3.0, 4.0, 5.0, 7.0])  # 8 values: 2 cut from each end
    assert intervals.iqm(FINALS) == np.mean(np.sort(FINALS)[1:-1])
    taus = np.array([0.0, 0.5, 1.0])
    profile, low, high = intervals.performance_profile(
        {"a": np.array([0.2, 0.6, 1.2]), "b": np.array([0.8])}, taus, reps=500
    )
    assert profile.tolist() == [1.0, 0.75, 0.25]
    assert np.all(low <= profile) and np.all(profile <= high)
