"""Robust statistics over few runs, after Agarwal et al., "Deep RL at the Edge of the
Statistical Precipice" (NeurIPS 2021).

Mean ± std over a handful of runs hides how uncertain a result is. These are the paper's
recommendations, on the runs' phase values:

- the interquartile mean (IQM): the mean of the middle 50 % of the runs
  (``scipy.stats.trim_mean(x, 0.25)``, which trims ``int(0.25 n)`` runs from each end, so for
  fewer than 4 runs it is the plain mean);
- a stratified percentile bootstrap 95 % interval: each resample draws, within every stratum
  (an RLIHF run's subject; one stratum for the baselines), as many runs with replacement as the
  stratum holds, and the interval is the 2.5 and 97.5 percentiles of the statistic over the
  resamples. scipy's ``bootstrap`` has no strata, so the resampling is done here; the random
  generator is seeded, so a report is reproducible;
- the probability of improvement P(X > Y): the chance that a random run of X beats a random
  run of Y, ties counting one half, i.e. the Mann-Whitney U statistic of X divided by n_x n_y,
  with the same stratified bootstrap applied to both sides independently.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rlihf_cli.report.stats import MIN_RUNS

RESAMPLES = 10_000
SEED = 0
LEVEL = 0.95
WIDE = 0.5
"""A probability-of-improvement interval wider than this (of the whole range 0-1) that holds 0.5
says nothing either way."""


@dataclass(frozen=True)
class Estimate:
    """A statistic with its bootstrap interval, over ``n`` runs in ``strata`` strata."""

    value: float
    low: float
    high: float
    n: int
    strata: int

    def to_dict(self) -> dict:
        return {"value": self.value, "low": self.low, "high": self.high, "n": self.n, "strata": self.strata}


@dataclass(frozen=True)
class Improvement:
    """P(X > Y) with its interval and both sides' sizes."""

    value: float
    low: float
    high: float
    n_x: int
    n_y: int

    @property
    def too_few(self) -> bool:
        return min(self.n_x, self.n_y) < MIN_RUNS

    @property
    def undecided(self) -> bool:
        """The interval holds 0.5 and is too wide to say anything."""
        return self.low < 0.5 < self.high and self.high - self.low > WIDE

    def text(self) -> str:
        return f"{self.value:.2f} [{self.low:.2f}, {self.high:.2f}], n = {self.n_x} vs {self.n_y}"

    def to_dict(self) -> dict:
        return {"value": self.value, "low": self.low, "high": self.high, "n_x": self.n_x, "n_y": self.n_y}


def iqm(values) -> float:
    """The interquartile mean of ``values`` (along the last axis)."""
    from scipy import stats

    return stats.trim_mean(np.asarray(values, dtype=float), 0.25, axis=-1)


def stratified_resamples(values, strata, resamples: int, rng: np.random.Generator) -> np.ndarray:
    """(resamples, n) array: in each row every stratum's runs drawn with replacement from that stratum."""
    values, strata = np.asarray(values, dtype=float), np.asarray(strata, dtype=object)
    parts = []
    for stratum in sorted(set(strata.tolist()), key=str):
        members = values[strata == stratum]
        parts.append(members[rng.integers(0, len(members), (resamples, len(members)))])
    return np.concatenate(parts, axis=1)


def _percentiles(distribution: np.ndarray, level: float) -> tuple[float, float]:
    tail = (1 - level) / 2 * 100
    low, high = np.percentile(distribution, [tail, 100 - tail])
    return float(low), float(high)


def _strata(values, strata) -> list:
    return [None] * len(values) if strata is None else list(strata)


def iqm_interval(values, strata=None, resamples: int = RESAMPLES, seed: int = SEED, level: float = LEVEL) -> Estimate:
    """IQM of ``values`` with a stratified percentile bootstrap interval (``strata``: one label per value)."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return Estimate(math.nan, math.nan, math.nan, 0, 0)
    labels = _strata(values, strata)
    distribution = iqm(stratified_resamples(values, labels, resamples, np.random.default_rng(seed)))
    return Estimate(float(iqm(values)), *_percentiles(distribution, level), len(values), len(set(map(str, labels))))


def probability_of_improvement(x, y) -> float | np.ndarray:
    """P(X > Y) + P(X = Y) / 2 over all pairs: U_x / (n_x n_y); along the last axis for arrays of resamples."""
    from scipy import stats

    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    u = stats.mannwhitneyu(x, y, axis=-1, method="asymptotic").statistic
    return u / (x.shape[-1] * y.shape[-1])


def improvement_interval(x, y, x_strata=None, y_strata=None, resamples: int = RESAMPLES, seed: int = SEED,
                         level: float = LEVEL) -> Improvement | None:
    """P(X > Y) with a bootstrap interval (each side resampled within its strata); None if a side is empty."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.size == 0 or y.size == 0:
        return None
    rng = np.random.default_rng(seed)
    xs = stratified_resamples(x, _strata(x, x_strata), resamples, rng)
    ys = stratified_resamples(y, _strata(y, y_strata), resamples, rng)
    distribution = probability_of_improvement(xs, ys)
    return Improvement(float(probability_of_improvement(x, y)), *_percentiles(distribution, level), len(x), len(y))
