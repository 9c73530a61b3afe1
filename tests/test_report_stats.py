"""Phase aggregation and statistics against hand computations and scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from rlihf_cli.report.stats import bootstrap_ci, compare, hedges_g, mean_std, phase_of, run_phase_values


def test_phase_boundaries_follow_the_thesis():
    assert [phase_of(s) for s in (10_000, 50_000, 60_000, 100_000, 110_000, 150_000, 0, 160_000)] == [
        "Early", "Early", "Mid", "Mid", "Late", "Late", None, None]


def test_phase_values_average_rollouts_then_evaluation_points():
    # one run: two rollouts per checkpoint
    points = [{"step": s, "rollout": r, "success": v} for s, r, v in [
        (10_000, 0, 0), (10_000, 1, 1), (50_000, 0, 1), (50_000, 1, 1),   # Early: mean of 0.5 and 1.0
        (60_000, 0, 0), (60_000, 1, 0),                                  # Mid: 0
        (150_000, 0, 1), (150_000, 1, 0)]]                               # Late: 0.5
    assert run_phase_values(points, "success") == {"Early": 0.75, "Mid": 0.0, "Late": 0.5}


def test_table_cells_are_mean_and_sample_std_over_runs():
    runs = [{"Late": 0.2}, {"Late": 0.4}, {"Late": 0.9}]
    mean, std, n = mean_std([r["Late"] for r in runs])
    assert (mean, n) == (pytest.approx(0.5), 3)
    assert std == pytest.approx(math.sqrt(((0.3) ** 2 + (0.1) ** 2 + (0.4) ** 2) / 2))
    assert mean_std([0.7]) == (0.7, 0.0, 1) and math.isnan(mean_std([])[0])


def test_comparison_agrees_with_scipy_and_by_hand():
    a = [0.61, 0.55, 0.72, 0.48, 0.66, 0.59]
    b = [0.10, 0.22, 0.05, 0.31, 0.12]
    result = compare(a, b)
    welch = stats.ttest_ind(a, b, equal_var=False)
    mwu = stats.mannwhitneyu(a, b, alternative="two-sided")
    assert result.welch_t == pytest.approx(welch.statistic) and result.welch_p == pytest.approx(welch.pvalue)
    assert result.mann_whitney_u == pytest.approx(mwu.statistic) and result.mann_whitney_p == pytest.approx(mwu.pvalue)
    pooled = math.sqrt((5 * np.var(a, ddof=1) + 4 * np.var(b, ddof=1)) / 9)
    assert result.hedges_g == pytest.approx((np.mean(a) - np.mean(b)) / pooled * (1 - 3 / (4 * 11 - 9)))
    assert result.ci_low < np.mean(a) - np.mean(b) < result.ci_high
    assert result.note == "" and (result.n_a, result.n_b) == (6, 5)


def test_bootstrap_interval_is_seeded_and_narrows_with_more_runs():
    rng = np.random.default_rng(0)
    small = bootstrap_ci(rng.normal(1, 1, 5), rng.normal(0, 1, 5), seed=1)
    a, b = rng.normal(1, 1, 400), rng.normal(0, 1, 400)
    low, high = bootstrap_ci(a, b, seed=1)
    assert low < 1.0 < high and high - low < 0.4 < small[1] - small[0]
    assert bootstrap_ci(a, b, seed=1) == (low, high) != bootstrap_ci(a, b, seed=2)


def test_comparisons_say_when_runs_are_too_few():
    assert "too few runs" in compare([0.5], [0.1, 0.2]).note and compare([0.5], [0.1]).welch_p is None
    assert "few runs" in compare([0.5, 0.6], [0.1, 0.2]).note
    flat = compare([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert flat.welch_t is None and "undefined" in flat.note and math.isnan(hedges_g([0, 0, 0], [0, 0, 0]))
