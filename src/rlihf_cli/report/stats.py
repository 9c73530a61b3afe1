"""The thesis's phase table and the statistics it only claims.

A *run* is one policy (condition, subject, seed). Its value for a phase is the mean of its
evaluation points inside the phase (each point itself the mean over that checkpoint's
rollouts); the table reports mean ± std over runs. Comparisons between two conditions use
the runs' phase values: Welch's t-test, the Mann-Whitney U test, Hedges' g, and a
percentile bootstrap 95 % interval of the difference of means.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

def phases_for(budget: int) -> tuple[tuple[str, int, int], ...]:
    """Early, Mid and Late as thirds of a training budget: (name, lo, hi), holding the points lo < step <= hi."""
    third = budget / 3
    return (("Early", 0, round(third)), ("Mid", round(third), round(2 * third)), ("Late", round(2 * third), budget))


PHASES = phases_for(150_000)
"""The thesis's phases: Early 0-50k, Mid 50k-100k, Late 100k-150k steps."""

MIN_RUNS = 3
"""Fewer runs than this on either side: the comparison is reported as resting on too few runs."""


def phase_of(step: int, phases=PHASES) -> str | None:
    for name, lo, hi in phases:
        if lo < step <= hi:
            return name
    return None


def run_phase_values(points: list[dict], metric: str, phases=PHASES) -> dict[str, float]:
    """One run's value per phase: the mean of ``metric`` over its evaluation points in the phase.

    ``points`` are that run's rows ``{"step": ..., metric: ...}`` (one per checkpoint, or one
    per rollout: rollouts of a checkpoint are averaged first).
    """
    by_step: dict[int, list[float]] = {}
    for p in points:
        by_step.setdefault(int(p["step"]), []).append(float(p[metric]))
    values: dict[str, list[float]] = {}
    for step, xs in by_step.items():
        phase = phase_of(step, phases)
        if phase is not None:
            values.setdefault(phase, []).append(float(np.mean(xs)))
    return {phase: float(np.mean(xs)) for phase, xs in values.items()}


def mean_std(values: list[float]) -> tuple[float, float, int]:
    """Mean, sample standard deviation (ddof 1; 0 for one value) and count."""
    x = np.asarray(values, dtype=float)
    if len(x) == 0:
        return math.nan, math.nan, 0
    return float(x.mean()), float(x.std(ddof=1)) if len(x) > 1 else 0.0, len(x)


def hedges_g(a, b) -> float:
    """Standardised mean difference (a - b) / pooled sd, with the small-sample correction."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    na, nb = len(a), len(b)
    if na < 2 or nb < 2:
        return math.nan
    pooled = math.sqrt(((na - 1) * a.var(ddof=1) + (nb - 1) * b.var(ddof=1)) / (na + nb - 2))
    if pooled == 0:
        return math.nan
    correction = 1 - 3 / (4 * (na + nb) - 9)
    return float((a.mean() - b.mean()) / pooled * correction)


def bootstrap_ci(a, b, seed: int = 0, resamples: int = 10_000, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of mean(a) - mean(b), resampling each group independently."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    rng = np.random.default_rng(seed)
    diffs = rng.choice(a, (resamples, len(a))).mean(axis=1) - rng.choice(b, (resamples, len(b))).mean(axis=1)
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(diffs, [tail, 100 - tail])
    return float(low), float(high)


@dataclass(frozen=True)
class Comparison:
    n_a: int
    n_b: int
    mean_difference: float
    welch_t: float | None
    welch_p: float | None
    mann_whitney_u: float | None
    mann_whitney_p: float | None
    hedges_g: float | None
    ci_low: float | None
    ci_high: float | None
    note: str
    """Empty, or why the statistics are missing or weak."""


def compare(a, b, seed: int = 0) -> Comparison:
    """Condition a against condition b on the runs' values (two-sided tests)."""
    from scipy import stats

    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    difference = float(a.mean() - b.mean()) if len(a) and len(b) else math.nan
    if len(a) < 2 or len(b) < 2:
        return Comparison(len(a), len(b), difference, None, None, None, None, None, None, None,
                          f"too few runs for any test (n = {len(a)} vs {len(b)})")
    welch = stats.ttest_ind(a, b, equal_var=False)
    mwu = stats.mannwhitneyu(a, b, alternative="two-sided")
    low, high = bootstrap_ci(a, b, seed)
    note = f"few runs (n = {len(a)} vs {len(b)}): treat the tests as indicative" if min(len(a), len(b)) < MIN_RUNS else ""

    def finite(x):
        return None if x is None or not np.isfinite(x) else float(x)

    if finite(welch.statistic) is None:
        note = (note + "; " if note else "") + "no spread in either group: the t-test is undefined"
    g = hedges_g(a, b)
    return Comparison(len(a), len(b), difference, finite(welch.statistic), finite(welch.pvalue), float(mwu.statistic),
                      float(mwu.pvalue), finite(g), low, high, note)
