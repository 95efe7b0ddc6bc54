"""Builds SafeLane's TorchRL environment from the Hydra ``env`` and ``reward`` config groups."""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # headless pygame, before highway-env imports it

import highway_env  # noqa: E402, F401  (registers highway-v0 and highway-fast-v0)
from torchrl.envs import Compose, EnvBase, GymEnv, GymWrapper, TransformedEnv  # noqa: E402

from safelane.sim import make_highway  # noqa: E402
from safelane.transforms import (  # noqa: E402
    KINEMATICS_OBSERVATION,
    AdaptiveSafetyReward,
    EpisodeStatistics,
    HighwayInfoReader,
    NormalizeKinematics,
    SafetyFeatures,
)
from safelane.validation import ACTION_SETS, ENV_IDS  # noqa: E402


def highway_config(env_cfg: Mapping[str, Any]) -> dict:
    """The highway-env config dict for an ``env`` config group entry."""
    if env_cfg["id"] not in ENV_IDS:
        raise ValueError(f"env.id must be one of {list(ENV_IDS)}, got {env_cfg['id']!r}")
    if env_cfg["actions"] not in ACTION_SETS:
        raise ValueError(
            f"env.actions must be one of {list(ACTION_SETS)}, got {env_cfg['actions']!r}"
        )
    observation = dict(KINEMATICS_OBSERVATION, vehicles_count=int(env_cfg["observation_vehicles"]))
    action = {"type": "DiscreteMetaAction"}
    if env_cfg["actions"] == "lateral":
        action.update(longitudinal=False, lateral=True)
    return {
        "observation": observation,
        "action": action,
        "lanes_count": int(env_cfg["lanes_count"]),
        "vehicles_count": int(env_cfg["vehicles_count"]),
        "vehicles_density": float(env_cfg["vehicles_density"]),
        "duration": int(env_cfg["duration"]),
        "policy_frequency": int(env_cfg["policy_frequency"]),
        "simulation_frequency": int(env_cfg["simulation_frequency"]),
    }


def make_base_env(env_cfg: Mapping[str, Any], device: str = "cpu") -> EnvBase:
    """highway-env as a TorchRL env (physical-unit observation, info keys with specs).

    With ``env.fast_sim`` (the default), the simulation runs on SafeLane's accelerated backend,
    bit-identical to stock highway-env (:mod:`safelane.sim`); ``env.fast_sim=false`` is the stock one.
    """
    config = highway_config(env_cfg)
    if env_cfg.get("fast_sim", False):
        env = GymWrapper(make_highway(env_cfg["id"], config=config, fast_sim=True), device=device)
    else:
        env = GymEnv(env_cfg["id"], config=config, device=device)
    return env.set_info_dict_reader(HighwayInfoReader())


def make_reward(reward_cfg: Mapping[str, Any]) -> AdaptiveSafetyReward:
    """The reward transform of a ``reward`` config group entry (every key but ``name`` is a kwarg)."""
    kwargs = {key: value for key, value in dict(reward_cfg).items() if key != "name"}
    if "speed_range" in kwargs:
        kwargs["speed_range"] = tuple(kwargs["speed_range"])
    return AdaptiveSafetyReward(**kwargs)


DEFAULT_METRICS = {"ttc_thresholds": (1.5, 3.0), "headway_thresholds": (1.0,)}


def make_transforms(
    env_cfg: Mapping[str, Any],
    reward_cfg: Mapping[str, Any],
    metrics_cfg: Mapping[str, Any] | None = None,
) -> Compose:
    """Safety features, the reward, episode statistics (all in physical units), then the
    network's observation."""
    lanes = int(env_cfg["lanes_count"])
    metrics = dict(DEFAULT_METRICS, **(metrics_cfg or {}))
    return Compose(
        SafetyFeatures(lanes_count=lanes, **dict(env_cfg["features"])),
        make_reward(reward_cfg),
        EpisodeStatistics(
            ttc_thresholds=metrics["ttc_thresholds"],
            headway_thresholds=metrics["headway_thresholds"],
            step_duration=1.0 / float(env_cfg["policy_frequency"]),
        ),
        NormalizeKinematics(lanes_count=lanes),
    )


def make_env(
    env_cfg: Mapping[str, Any],
    reward_cfg: Mapping[str, Any],
    seed: int | None = None,
    device: str = "cpu",
    metrics_cfg: Mapping[str, Any] | None = None,
) -> TransformedEnv:
    """SafeLane's env: ``TransformedEnv(GymEnv(highway-env), features + reward + statistics +
    normalisation)``."""
    transforms = make_transforms(env_cfg, reward_cfg, metrics_cfg)
    env = TransformedEnv(make_base_env(env_cfg, device), transforms)
    if seed is not None:
        env.set_seed(int(seed))
    return env
