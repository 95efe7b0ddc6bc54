"""Per-episode evaluation metrics and their aggregates with 95% intervals.

Every metric comes from the simulator (collision, speed) or from the observation (TTC, headway,
lane changes) through :class:`~safelane.transforms.EpisodeStatistics`, never from the reward an
agent was trained on; the agent's shaped return is kept, but as a separate, non-comparable column.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from safelane.transforms.episode import threshold_key


@dataclass(frozen=True)
class Metric:
    column: str  # column of episodes.csv
    label: str  # column title of report.md
    comparable: bool = True  # False: depends on the agent's own reward


def metric_table(
    ttc_thresholds: Sequence[float], headway_thresholds: Sequence[float]
) -> list[Metric]:
    """The metrics of one evaluation episode, in report order."""
    metrics = [
        Metric("collision", "collision rate"),
        Metric("env_return", "native return"),
        Metric("distance", "distance [m]"),
        Metric("mean_speed", "mean speed [m/s]"),
        Metric("length", "length [steps]"),
        Metric("lane_changes", "lane changes"),
    ]
    metrics += [Metric(f"ttc_violations_{t:g}s", f"TTC < {t:g} s [steps]") for t in ttc_thresholds]
    metrics += [
        Metric(f"unsafe_headway_{t:g}s", f"headway < {t:g} s [steps]") for t in headway_thresholds
    ]
    metrics += [
        Metric("min_ttc", "min TTC [s]"),
        Metric("shaped_return", "shaped return (own reward, not comparable)", comparable=False),
    ]
    return metrics


def episode_metrics(
    last_step: Mapping[str, float],
    step_duration: float,
    ttc_thresholds: Sequence[float],
    headway_thresholds: Sequence[float],
) -> dict[str, float]:
    """An episode's metrics from the ``EpisodeStatistics`` keys at its last step
    (``rollout["next"][-1]``, values as floats)."""
    length = float(last_step["episode_length"])
    distance = float(last_step["episode_distance"])
    out = {
        "collision": float(float(last_step["episode_crashed"]) > 0),
        "env_return": float(last_step["episode_env_reward"]),
        "distance": distance,
        "mean_speed": distance / (length * step_duration) if length > 0 else math.nan,
        "length": length,
        "lane_changes": float(last_step["episode_lane_change"]),
    }
    for t in ttc_thresholds:
        out[f"ttc_violations_{t:g}s"] = float(last_step[threshold_key("ttc", t)])
    for t in headway_thresholds:
        out[f"unsafe_headway_{t:g}s"] = float(last_step[threshold_key("headway", t)])
    out["min_ttc"] = float(last_step["episode_min_ttc"])
    out["shaped_return"] = float(last_step["episode_reward"])
    return out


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
