"""Interval estimates over seeds for the results table, after rliable (Agarwal et al., NeurIPS 2021).

rliable itself is not a dependency: it pins ``arch`` and pulls seaborn and pandas for what is a
few lines of numpy here. The conventions are rliable's: the interquartile mean is
``scipy.stats.trim_mean(x, 0.25)`` (with 5 seeds: the mean of the middle 3), intervals are
percentile intervals of a stratified bootstrap, and the probability of improvement is the
Mann-Whitney statistic P(X > Y) + P(X = Y) / 2 over the seeds of two runs.

The bootstrap resamples seeds, the unit of replication, with replacement within each stratum (a
stratum is one cell; the table's average row stratifies by pair, as rliable stratifies by task),
and inside each drawn seed it resamples that seed's evaluation episodes (a binomial draw at the
seed's success rate, the same as resampling its 0/1 outcomes). The inner level keeps a cell whose
few seeds happen to agree from getting a zero-width interval while its rates rest on a finite
number of episodes. Coverage, simulated (1000 cells of 50 episodes per seed, true rates 0.5 +
N(0, sd) per seed, 2000 resamples): with no spread between seeds (sd 0) it errs wide, 98.5%
(up to about sqrt(2) too wide); with a spread from training, as usual, it under-covers like any
bootstrap over few seeds: 5 seeds 93% (sd 0.1) and 87% (sd 0.2), 10 seeds 92%, 2 seeds 74% (sd 0.2).
Resampling is seeded, so the same inputs give the same interval on every run (a DVC output).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy import stats

RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
CONFIDENCE = 0.95
SIGNIFICANCE = 0.05  # for the Spearman verdict
FEW_SEEDS = 5  # below this a bootstrap over seeds under-covers badly (the report says so)

Statistic = Callable[[np.ndarray], np.ndarray]  # (..., seeds) -> (...)


@dataclass(frozen=True)
class SeedRates:
    """One stratum: per-seed success rates in [0, 1] and the episodes behind each rate (None: take
    the rates as exact, resample seeds only)."""

    rates: tuple[float, ...]
    episodes: int | None = None

    def __post_init__(self):
        if not self.rates:
            raise ValueError("SeedRates: no seeds")
        if not np.isfinite(self.rates).all():
            raise ValueError(f"SeedRates: every seed's score must be finite, got {list(self.rates)}")
        if self.episodes is not None:  # rates redrawn from their episodes
            if self.episodes < 1:
                raise ValueError(f"SeedRates: episodes must be >= 1 (None: exact scores), got {self.episodes}")
            if not all(0.0 <= r <= 1.0 for r in self.rates):
                raise ValueError(f"SeedRates: success rates over episodes must lie in [0, 1], got {list(self.rates)}")


def mean(scores: np.ndarray) -> np.ndarray:
    return np.mean(scores, axis=-1)


def iqm(scores: np.ndarray) -> np.ndarray:
    """Interquartile mean over the last axis: the mean of the middle half (rliable's definition)."""
    return stats.trim_mean(scores, 0.25, axis=-1)


def bootstrap_scores(strata: Sequence[SeedRates], resamples: int = RESAMPLES, seed: int = BOOTSTRAP_SEED) -> np.ndarray:
    """(resamples, total seeds): each stratum's seeds drawn with replacement, then each drawn seed's
    rate redrawn from its episodes; the strata side by side."""
    rng = np.random.default_rng(seed)
    parts = []
    for stratum in strata:
        rates = np.asarray(stratum.rates, dtype=np.float64)
        drawn = rates[rng.integers(0, len(rates), size=(resamples, len(rates)))]
        if stratum.episodes:
            drawn = rng.binomial(stratum.episodes, drawn) / stratum.episodes
        parts.append(drawn)
    return np.concatenate(parts, axis=1)


def interval(strata: Sequence[SeedRates], statistic: Statistic = mean, confidence: float = CONFIDENCE,
             resamples: int = RESAMPLES, seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile interval of ``statistic`` over the pooled seeds of every stratum (as rliable pools
    runs across tasks: a stratum weighs by its seed count, equal where every cell has the same seeds)."""
    values = statistic(bootstrap_scores(strata, resamples, seed))
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(values, [tail, 100 - tail])
    return float(low), float(high)


def point(strata: Sequence[SeedRates], statistic: Statistic = mean) -> float:
    return float(statistic(np.concatenate([np.asarray(s.rates, dtype=np.float64) for s in strata])))


def probability_of_improvement(x: Sequence[float], y: Sequence[float]) -> float:
    """P(X > Y) + P(X = Y) / 2 for a seed of X against a seed of Y: 1 when every seed of X beats
    every seed of Y, 0.5 for identical sets."""
    x, y = np.asarray(x, dtype=np.float64)[:, None], np.asarray(y, dtype=np.float64)[None, :]
    return float(np.mean((x > y) + 0.5 * (x == y)))


def disjoint(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return a[0] > b[1] or a[1] < b[0]


@dataclass(frozen=True)
class RankCorrelation:
    n: int
    rho: float | None  # None: fewer than 3 points, or one side constant
    p_value: float | None  # two-sided; exact (all pairings) up to 7 points
    smallest_p_value: float | None  # the least p any ordering of n untied points can reach

    def verdict(self, x_name: str, y_name: str) -> str:
        if self.rho is None:
            return f"{y_name} cannot be ranked against {x_name} ({self.n} points, or one side constant)"
        if self.smallest_p_value is not None and self.smallest_p_value > SIGNIFICANCE:
            return (f"{self.n} points cannot separate methods: even a perfect ordering gives p = "
                    f"{self.smallest_p_value:.2f} > {SIGNIFICANCE}")
        if self.p_value < SIGNIFICANCE:
            direction = "follows" if self.rho > 0 else "runs against"
            return f"{y_name} {direction} {x_name} (p = {self.p_value:.3f} < {SIGNIFICANCE})"
        return f"no evidence that {y_name} follows {x_name} (p = {self.p_value:.2f} >= {SIGNIFICANCE})"


def spearman(x: Sequence[float], y: Sequence[float], resamples: int = 9_999, seed: int = BOOTSTRAP_SEED) -> RankCorrelation:
    """Spearman's rho with a permutation p-value (exact when n! <= resamples, i.e. n <= 7)."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    n = len(x)
    if n < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return RankCorrelation(n, None, None, None)
    rank_y = stats.rankdata(y)  # Spearman's rho is Pearson's r of the (tie-averaged) ranks

    def rho(rank_x: np.ndarray, axis: int = -1) -> np.ndarray:  # permutation_test permutes the first sample
        return stats.pearsonr(rank_x, np.broadcast_to(rank_y, rank_x.shape), axis=axis).statistic

    test = stats.permutation_test((stats.rankdata(x),), rho, permutation_type="pairings", n_resamples=resamples,
                                  vectorized=True, alternative="two-sided", random_state=seed)
    return RankCorrelation(n, float(test.statistic), float(test.pvalue), min(1.0, 2 / math.factorial(n)))
