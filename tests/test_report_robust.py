"""The robust statistics (IQM, stratified bootstrap, probability of improvement) against independent computations."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import stats

from rlihf_cli.report.robust import Improvement, improvement_interval, iqm, iqm_interval, probability_of_improvement, stratified_resamples


def test_iqm_is_the_mean_of_the_middle_half():
    x = np.array([7.0, 1.0, 100.0, 3.0, -50.0, 4.0, 6.0, 5.0])  # sorted: -50 1 3 4 5 6 7 100; middle half 3 4 5 6
    assert iqm(x) == pytest.approx(4.5)
    assert iqm([0.2, 0.4, 0.9]) == pytest.approx(0.5)  # int(0.75) = 0 trimmed: the plain mean below 4 runs
    twelve = np.arange(12.0) ** 2  # 3 trimmed from each end
    assert iqm(twelve) == pytest.approx(np.mean(np.sort(twelve)[3:9]))


def test_bootstrap_of_a_constant_is_that_constant():
    e = iqm_interval([0.3] * 6, strata=list("aabbcc"))
    assert (e.value, e.low, e.high, e.n, e.strata) == (pytest.approx(0.3), pytest.approx(0.3), pytest.approx(0.3), 6, 3)
    assert improvement_interval([0.0] * 4, [0.0] * 3).to_dict() == {"value": 0.5, "low": 0.5, "high": 0.5, "n_x": 4, "n_y": 3}


def test_stratified_resamples_draw_each_stratum_from_itself_at_its_size():
    values = [1, 2, 3, 101, 102, 201]
    strata = ["a", "a", "a", "b", "b", "c"]
    draws = stratified_resamples(values, strata, 500, np.random.default_rng(0))
    assert draws.shape == (500, 6)
    assert np.all(np.isin(draws[:, :3], [1, 2, 3])) and np.all(np.isin(draws[:, 3:5], [101, 102])) and np.all(draws[:, 5] == 201)
    assert len(np.unique(draws[:, :3])) == 3  # with replacement, every member drawn somewhere


def test_one_stratum_agrees_with_scipys_percentile_bootstrap():
    x = np.random.default_rng(4).normal(0.4, 0.2, 15)
    ours = iqm_interval(x, resamples=20_000, seed=1)
    theirs = stats.bootstrap((x,), lambda a, axis: stats.trim_mean(a, 0.25, axis=axis), n_resamples=20_000, method="percentile",
                             random_state=2).confidence_interval
    assert ours.value == pytest.approx(stats.trim_mean(x, 0.25))
    assert ours.low == pytest.approx(theirs.low, abs=0.01) and ours.high == pytest.approx(theirs.high, abs=0.01)
    assert iqm_interval(x, seed=1) == iqm_interval(x, seed=1) != iqm_interval(x, seed=2)


def test_iqm_interval_covers_the_true_centre_about_95_percent_of_the_time():
    rng = np.random.default_rng(7)
    hits = sum(e.low <= 0.0 <= e.high for e in (iqm_interval(rng.normal(0, 1, 20), resamples=1000, seed=i) for i in range(300)))
    assert 0.88 <= hits / 300 <= 0.99  # the percentile bootstrap runs a little below nominal at n = 20


def _by_counting(x, y) -> float:
    pairs = list(itertools.product(x, y))
    return sum(1.0 if a > b else 0.5 if a == b else 0.0 for a, b in pairs) / len(pairs)


def test_probability_of_improvement_counts_pairs_ties_as_half():
    x, y = [0.2, 0.5, 0.5, 0.9], [0.5, 0.1, 0.0]
    assert probability_of_improvement(x, y) == pytest.approx(_by_counting(x, y)) == pytest.approx(10 / 12)  # 0.2: 2 pairs won; 0.5: 2 + a tie, twice; 0.9: 3
    assert probability_of_improvement(x, y) + probability_of_improvement(y, x) == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    xs, ys = rng.integers(0, 4, (50, 6)).astype(float), rng.integers(0, 4, (50, 5)).astype(float)  # many ties
    assert np.allclose(probability_of_improvement(xs, ys), [_by_counting(a, b) for a, b in zip(xs, ys)])


def test_improvement_interval_holds_its_estimate_and_knows_the_separated_case():
    p = improvement_interval([0.6, 0.7, 0.8], [0.0, 0.1, 0.2])
    assert (p.value, p.low, p.high) == (1.0, 1.0, 1.0)  # every resample keeps the sides apart
    x = np.random.default_rng(1).normal(0.3, 1, 12)
    y = np.random.default_rng(2).normal(0.0, 1, 9)
    p = improvement_interval(x, y, x_strata=["s1", "s2", "s3"] * 4)
    assert p.low <= p.value <= p.high and p.value == pytest.approx(_by_counting(x, y)) and (p.n_x, p.n_y) == (12, 9)
    assert improvement_interval([], [1.0]) is None


def test_too_few_runs_and_wide_intervals_are_flagged():
    assert Improvement(0.5, 0.5, 0.5, 2, 5).too_few and not Improvement(0.5, 0.5, 0.5, 3, 3).too_few
    assert Improvement(0.5, 0.1, 0.9, 5, 5).undecided and not Improvement(0.5, 0.3, 0.7, 5, 5).undecided
    assert not Improvement(0.9, 0.6, 1.0, 5, 5).undecided  # wide, but above 0.5
    mixed = improvement_interval([0, 1, 0, 1], [0, 1, 0, 1])
    assert mixed.value == 0.5 and mixed.undecided
