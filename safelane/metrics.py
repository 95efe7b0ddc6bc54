"""The episode metrics: one table from :class:`~safelane.transforms.EpisodeStatistics` keys to the
names that training logs (``train/<name>``, ``greedy_eval/<name>``), the training ``episodes.csv``,
the evaluation's ``episodes.csv`` and its reports all use.

Every metric but the returns of the agent's own reward comes from the simulator (collision,
speed) or from the observation (TTC, headway, lane changes), never from the reward being tested.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase

from safelane.transforms import keys

COLLISION = "collision"
ENV_RETURN = "env_return"  # highway-env's own (native) return: the same reward for every agent
SHAPED_RETURN = "shaped_return"  # the agent's own training reward: not comparable across agents
LENGTH = "length"
DISTANCE = "distance"
MEAN_SPEED = "mean_speed"
LANE_CHANGES = "lane_changes"
MIN_TTC = "min_ttc"


def ttc_violations(seconds: float) -> str:
    return f"ttc_violations_{seconds:g}s"


def unsafe_headway(seconds: float) -> str:
    return f"unsafe_headway_{seconds:g}s"


def term_return(term_key: str) -> str:
    """``reward_safety`` -> ``return_safety``: an episode's sum of one reward term."""
    return "return_" + term_key.removeprefix("reward_")


@dataclass(frozen=True)
class EpisodeMetric:
    name: str
    #: the metric from the EpisodeStatistics of an episode's last step (all in one dtype) and the
    #: step duration (s)
    value: Callable[[TensorDictBase, float], torch.Tensor]
    #: its column title in report.md; None: logged, not reported (the reward terms)
    label: str | None


def _read(key: str) -> Callable[[TensorDictBase, float], torch.Tensor]:
    return lambda stats, step_duration: stats.get(key)


def _mean_speed(stats: TensorDictBase, step_duration: float) -> torch.Tensor:
    return stats.get(keys.EPISODE_DISTANCE) / (stats.get(keys.EPISODE_LENGTH) * step_duration)


def episode_metrics(metrics_cfg: Mapping) -> list[EpisodeMetric]:
    """The table, in report order, for the thresholds of the ``metrics`` config group."""
    table = [
        EpisodeMetric(
            COLLISION,
            lambda stats, _: (stats.get(keys.episode_sum(keys.CRASHED)) > 0).to(stats.dtype),
            "collision rate",
        ),
        EpisodeMetric(ENV_RETURN, _read(keys.episode_sum(keys.ENV_REWARD)), "native return"),
        EpisodeMetric(DISTANCE, _read(keys.EPISODE_DISTANCE), "distance [m]"),
        EpisodeMetric(MEAN_SPEED, _mean_speed, "mean speed [m/s]"),
        EpisodeMetric(LENGTH, _read(keys.EPISODE_LENGTH), "length [steps]"),
        EpisodeMetric(LANE_CHANGES, _read(keys.episode_sum(keys.LANE_CHANGE)), "lane changes"),
    ]
    table += [
        EpisodeMetric(ttc_violations(t), _read(keys.episode_ttc_below(t)), f"TTC < {t:g} s [steps]")
        for t in _seconds(metrics_cfg["ttc_thresholds"])
    ]
    table += [
        EpisodeMetric(
            unsafe_headway(t), _read(keys.episode_headway_below(t)), f"headway < {t:g} s [steps]"
        )
        for t in _seconds(metrics_cfg["headway_thresholds"])
    ]
    table += [
        EpisodeMetric(MIN_TTC, _read(keys.EPISODE_MIN_TTC), "min TTC [s]"),
        EpisodeMetric(
            SHAPED_RETURN,
            _read(keys.episode_sum(keys.REWARD)),
            "shaped return (own reward, not comparable)",
        ),
    ]
    table += [
        EpisodeMetric(term_return(term), _read(keys.episode_sum(term)), None)
        for term in keys.REWARD_TERM_KEYS
    ]
    return table


def _seconds(values: Sequence) -> list[float]:
    return [float(v) for v in values]


def compute(
    table: Sequence[EpisodeMetric],
    stats: TensorDictBase,
    step_duration: float,
    dtype: torch.dtype = torch.float32,
) -> dict[str, torch.Tensor]:
    """Every metric of the episodes whose last steps are ``stats`` (any batch shape; the
    ``(*batch, 1)`` entries are squeezed to ``batch``), computed in ``dtype``."""
    needed = {key for key in stats.keys() if isinstance(key, str) and key.startswith("episode_")}  # noqa: SIM118 (keys() of a TensorDict)
    stats = stats.select(*needed).apply(lambda x: x.to(dtype))
    return {m.name: m.value(stats, step_duration).squeeze(-1) for m in table}
