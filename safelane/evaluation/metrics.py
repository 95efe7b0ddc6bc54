"""Aggregates of per-episode metrics (:mod:`safelane.metrics`) with 95% intervals."""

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


def bootstrap_interval(
    values: Sequence[float], confidence: float = 0.95, n_resamples: int = 2000, seed: int = 0
) -> tuple[float, float]:
    """Percentile-bootstrap interval of the mean of ``values`` (``scipy.stats.bootstrap``).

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
