"""Aggregates of per-episode metrics (:mod:`safelane.metrics`) with 95% intervals, and the
two-sample comparison of training seeds' means.

Which interval for which unit: where the unit is the training seed (a handful of seed means),
the Student t-interval (:func:`t_interval`; Welch's for a difference, :func:`welch_interval`): a
percentile bootstrap over 5 seed means covers the true mean only ~85% of the time (~50% with 2),
as it ignores that the spread itself is estimated from so few values. Where the unit is the
episode (hundreds of them), the percentile bootstrap (:func:`bootstrap_interval`) and, for a
collision rate, the Wilson interval (:func:`wilson_interval`).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence

import numpy as np
from scipy import stats


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (``scipy.stats.binomtest``)."""
    if trials <= 0:
        return (math.nan, math.nan)
    interval = stats.binomtest(int(successes), int(trials)).proportion_ci(
        confidence_level=confidence, method="wilson"
    )
    return (float(interval.low), float(interval.high))


def finite(values: Sequence[float]) -> np.ndarray:
    """``values`` as a float array without its NaNs (a seed or bin with no episode)."""
    data = np.asarray(values, dtype=float)
    return data[~np.isnan(data)]


def t_interval(values: Sequence[float], confidence: float = 0.95) -> tuple[float, float]:
    """Student t-interval of the mean of ``values``: mean +- t_{n-1} * s / sqrt(n)
    (``scipy.stats.t``), for the few training seeds' means, where a bootstrap undercovers.

    NaN with fewer than two values (a single seed has no seed-to-seed spread, so no seed-level
    interval); the value itself where all values are equal (s = 0: read it with the values).
    """
    data = finite(values)
    if data.size < 2:
        return (math.nan, math.nan)
    mean = float(data.mean())
    if np.ptp(data) == 0:
        return (mean, mean)
    low, high = stats.t.interval(confidence, data.size - 1, loc=mean, scale=stats.sem(data))
    return (float(low), float(high))


def welch_interval(
    a: Sequence[float], b: Sequence[float], confidence: float = 0.95
) -> tuple[float, float]:
    """Welch's t-interval of mean(a) - mean(b) (``scipy.stats.ttest_ind``, unequal variances):
    two agents' seed means, each agent with its own seed-to-seed spread.

    NaN where either side has fewer than two values; the difference itself where neither side
    varies (Welch's degrees of freedom are then undefined)."""
    a, b = finite(a), finite(b)
    if a.size < 2 or b.size < 2:
        return (math.nan, math.nan)
    if np.ptp(a) == 0 and np.ptp(b) == 0:
        diff = float(a.mean() - b.mean())
        return (diff, diff)
    interval = stats.ttest_ind(a, b, equal_var=False).confidence_interval(confidence)
    return (float(interval.low), float(interval.high))


def _mean_difference(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis) - np.mean(y, axis=axis)


def permutation_count(a: Sequence[float], b: Sequence[float]) -> tuple[int, int]:
    """The exact two-sided permutation test of mean(a) - mean(b) over every relabelling of the
    pooled values (``scipy.stats.permutation_test``): ``(k, n)``, p = k / n, n = C(|a|+|b|, |a|).

    Both samples are centred on their pooled mean first: the difference of means does not change,
    but scipy's tie tolerance is relative to the observed statistic, while the rounding in the
    means grows with the values' magnitude; uncentred, relabellings that tie the observed
    difference can fall outside the tolerance and be miscounted (6/252 instead of 8/252 for
    values near 21 in the tests). Ties are still judged on the float values: values far from zero
    that are only decimal ties (21.04 + 21.06 = 21.03 + 21.07) may be told apart.
    """
    a, b = finite(a), finite(b)
    reference = float(np.concatenate([a, b]).mean())
    result = stats.permutation_test(
        (a - reference, b - reference),
        _mean_difference,
        permutation_type="independent",
        vectorized=True,
        n_resamples=np.inf,
    )
    n = len(result.null_distribution)
    return round(float(result.pvalue) * n), n


def bootstrap_interval(
    values: Sequence[float], confidence: float = 0.95, n_resamples: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean of ``values`` (``scipy.stats.bootstrap``), for
    episodes as the unit (many of them); over a few seed means use :func:`t_interval`.

    NaN where there are fewer than two values; the value itself where all values are equal
    (the bootstrap distribution is a point).
    """
    data = np.asarray([v for v in values if not math.isnan(v)], dtype=float)
    if data.size < 2:
        return (math.nan, math.nan)
    if np.ptp(data) == 0:
        return (float(data[0]), float(data[0]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # DegenerateDataWarning for tiny samples
        result = stats.bootstrap(
            (data,),
            np.mean,
            confidence_level=confidence,
            n_resamples=int(n_resamples),
            method="percentile",
            rng=np.random.default_rng(seed),
        )
    return (float(result.confidence_interval.low), float(result.confidence_interval.high))


def nanmean(values: Sequence[float]) -> float:
    data = np.asarray(values, dtype=float)
    if data.size == 0 or np.isnan(data).all():
        return math.nan
    return float(np.nanmean(data))
