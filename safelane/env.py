"""Builds SafeLane's TorchRL environment from the Hydra ``env`` and ``reward`` config groups."""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping, Sequence
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # headless pygame, before highway-env imports it

import highway_env  # noqa: E402, F401  (registers highway-v0 and highway-fast-v0)
from highway_env.envs.common.action import DiscreteMetaAction  # noqa: E402
from torchrl.envs import (  # noqa: E402
    ActionMask,
    Compose,
    EnvBase,
    GymWrapper,
    TransformedEnv,
)

from safelane.registry import SHIELDS, Registry  # noqa: E402
from safelane.sim import make_highway  # noqa: E402
from safelane.torchrl_access import HighwaySerialEnv, refresh_action_mask  # noqa: E402
from safelane.transforms import (  # noqa: E402
    KINEMATICS_OBSERVATION,
    AdaptiveSafetyReward,
    EpisodeStatistics,
    HighwayInfoReader,
    NormalizeKinematics,
    PartialResetActionMask,
    SafetyFeatures,
)
from safelane.transforms.keys import OBSERVATION  # noqa: E402

ENV_IDS = ("highway-v0", "highway-fast-v0")
#: The env keys that make a stock env's traffic: what ``evaluate.py``'s named scenarios and
#: ``load_env(scenario=...)`` fix to the stock env's values, and the SB3 peer's env must match.
TRAFFIC_KEYS = (
    "lanes_count",
    "vehicles_count",
    "vehicles_density",
    "duration",
    "policy_frequency",
    "simulation_frequency",
)
#: The env keys in which the simulations of one batched env may differ (``make_env``'s
#: ``sub_env_cfgs``): they set only the traffic highway-env creates at a reset, not the specs, the
#: transforms (which read ``lanes_count``) or a step's timing.
SUB_ENV_KEYS = ("vehicles_count", "vehicles_density")
_ABSENT = object()
#: ``env.actions`` -> highway-env's action config. ``lateral``: the paper's 3 actions (0 = change to
#: the left lane, 1 = keep lane, 2 = change to the right lane; the speed as ``env.longitudinal``
#: says). ``meta``: highway-env's 5 meta-actions (the lateral ones, then faster, slower).
ACTION_SETS = {
    "lateral": {"type": "DiscreteMetaAction", "longitudinal": False, "lateral": True},
    "meta": {"type": "DiscreteMetaAction"},
}


def num_actions(actions: str) -> int:
    """How many discrete actions an ``env.actions`` set has (highway-env's own tables)."""
    table = (
        DiscreteMetaAction.ACTIONS_LAT if actions == "lateral" else DiscreteMetaAction.ACTIONS_ALL
    )
    return len(table)


#: ``env.longitudinal``: who drives the ego's speed. ``idm``: IDM (highway-env's traffic model)
#: towards ``env.idm_target_speed``, the agent deciding lanes only (lateral actions); ``fixed``: the
#: paper's constant target speed (``lateral``) or the agent's FASTER/SLOWER (``meta``); ``auto``:
#: ``idm`` with lateral actions, ``fixed`` with meta actions.
LONGITUDINAL = ("auto", "idm", "fixed")


def longitudinal(env_cfg: Mapping[str, Any]) -> str:
    """``idm`` or ``fixed``, with ``auto`` resolved by the action set."""
    mode = env_cfg.get("longitudinal", "fixed")
    if mode == "auto":
        return "idm" if env_cfg["actions"] == "lateral" else "fixed"
    return mode


#: ``env.features`` keys are SafetyFeatures' arguments, except these, which the env sets.
FEATURES_SET_BY_ENV = ("lanes_count", "in_key", "features")


def step_duration(env_cfg: Mapping[str, Any]) -> float:
    """Seconds between two decisions of the agent."""
    return 1.0 / float(env_cfg["policy_frequency"])


def highway_config(env_cfg: Mapping[str, Any]) -> dict:
    """The highway-env config dict for an ``env`` config group entry."""
    observation = dict(KINEMATICS_OBSERVATION, vehicles_count=int(env_cfg["observation_vehicles"]))
    return {
        "observation": observation,
        "action": dict(ACTION_SETS[env_cfg["actions"]]),
        "lanes_count": int(env_cfg["lanes_count"]),
        "vehicles_count": int(env_cfg["vehicles_count"]),
        "vehicles_density": float(env_cfg["vehicles_density"]),
        "duration": int(env_cfg["duration"]),
        "policy_frequency": int(env_cfg["policy_frequency"]),
        "simulation_frequency": int(env_cfg["simulation_frequency"]),
    }


def make_gym_env(env_cfg: Mapping[str, Any], render_mode: str | None = None):
    """The gymnasium highway-env of an ``env`` config: the fast or stock simulation
    (``env.fast_sim``), the ego's IDM speed control (``env.longitudinal``)."""
    idm = longitudinal(env_cfg) == "idm"
    idm_speed = float(env_cfg["idm_target_speed"]) if idm else None
    # absent from configs saved before they existed: highway-env's time gap and exponent
    time_gap = env_cfg.get("idm_time_gap") if idm else None
    exponent = env_cfg.get("idm_acceleration_exponent") if idm else None
    return make_highway(
        env_cfg["id"],
        config=highway_config(env_cfg),
        fast_sim=bool(env_cfg.get("fast_sim", False)),
        render_mode=render_mode,
        idm_target_speed=idm_speed,
        idm_time_gap=None if time_gap is None else float(time_gap),
        idm_acceleration_exponent=None if exponent is None else float(exponent),
    )


def make_base_env(env_cfg: Mapping[str, Any], device: str = "cpu", gym_env=None) -> EnvBase:
    """highway-env as a TorchRL env (physical-unit observation, info keys with specs).

    With ``env.fast_sim`` (the default), the simulation runs on SafeLane's accelerated backend,
    bit-identical to stock highway-env (:mod:`safelane.sim`); ``env.fast_sim=false`` is the stock one.
    ``gym_env``: the env of :func:`make_gym_env` already wrapped (e.g. to record videos).
    """
    env = GymWrapper(make_gym_env(env_cfg) if gym_env is None else gym_env, device=device)
    return env.set_info_dict_reader(HighwayInfoReader())


def safety_reward(**kwargs: Any) -> AdaptiveSafetyReward:
    if "speed_range" in kwargs:
        kwargs["speed_range"] = tuple(kwargs["speed_range"])
    return AdaptiveSafetyReward(**kwargs)


#: ``reward.kind``: the reward transforms (``conf/reward/``'s presets all use ``safety``).
REWARDS = Registry("reward", {"safety": safety_reward})
#: ``reward.name``: the preset's label (``adaptive``, ``static``...): in reports, not an argument.
REWARD_LABEL = "name"


#: ``reward`` arguments the env sets (the road's), not the reward config.
REWARD_SET_BY_ENV = ("lanes_count",)


def make_reward(
    reward_cfg: Mapping[str, Any], lanes_count: int | None = None
) -> AdaptiveSafetyReward:
    """The reward transform of a ``reward`` config group entry (``kind`` and its arguments) on a
    road of ``lanes_count`` lanes (``env.lanes_count``; needed by ``right_lane_weight > 0``)."""
    settings = {k: v for k, v in dict(reward_cfg).items() if k != REWARD_LABEL}
    return REWARDS.build(settings, lanes_count=lanes_count)


def make_transforms(
    env_cfg: Mapping[str, Any],
    reward_cfg: Mapping[str, Any],
    metrics_cfg: Mapping[str, Any],
    shield_cfg: Mapping[str, Any] | None = None,
) -> Compose:
    """Safety features, the reward, episode statistics (all in physical units), the action shield
    if one is configured (``conf/shield/``), then the network's observation, scaled by
    ``env.observation_scales`` (fixed numbers saved with the config, whatever ``lanes_count``)."""
    lanes = int(env_cfg["lanes_count"])
    features = SafetyFeatures(lanes_count=lanes, **dict(env_cfg["features"]))
    transforms = [
        features,
        make_reward(reward_cfg, lanes_count=lanes),
        EpisodeStatistics(
            ttc_thresholds=list(metrics_cfg["ttc_thresholds"]),
            headway_thresholds=list(metrics_cfg["headway_thresholds"]),
            step_duration=step_duration(env_cfg),
        ),
    ]
    if SHIELDS.enabled(shield_cfg):
        shield = SHIELDS.build(
            shield_cfg, lanes_count=lanes, num_actions=num_actions(env_cfg["actions"])
        )
        # the env's random actions (the collector's warm-up) respect the mask too, on batched envs
        transforms += [shield, PartialResetActionMask(mask_key=shield.action_mask_key)]
    scales = env_cfg.get("observation_scales")
    if scales is None:  # a config from before the scales were part of it (y scaled by lanes_count)
        raise ValueError(
            "env.observation_scales is missing: the network's observation scales must be in the "
            "env config (see conf/env/highway.yaml)"
        )
    transforms.append(NormalizeKinematics(**dict(scales)))
    return Compose(*transforms)


def action_mask_key(env: TransformedEnv) -> str | None:
    """The key of the action mask the env's shield writes, or None without a shield."""
    for transform in env.transform:
        key = getattr(transform, "action_mask_key", None)
        if key is not None:
            return key
    return None


def apply_action_mask(env: TransformedEnv, step) -> None:
    """Give the env's action spec the mask of ``step`` (a restored collector step), as its
    ``ActionMask`` does after every step, so its random actions respect it."""
    for transform in env.transform:
        if isinstance(transform, ActionMask):
            refresh_action_mask(transform, step)


def observation_shape(env: EnvBase) -> tuple[int, ...]:
    """The network's observation shape: ``(vehicles, features)``."""
    return tuple(env.observation_spec[OBSERVATION].shape[-2:])


def check_sub_env_cfgs(env_cfg: Mapping[str, Any], sub_env_cfgs: Sequence[Mapping[str, Any]]):
    """``make_env``'s ``sub_env_cfgs`` may differ from its ``env_cfg`` in :data:`SUB_ENV_KEYS` only."""
    if not sub_env_cfgs:
        raise ValueError("sub_env_cfgs is empty: a batched env needs at least one simulation")
    for i, cfg in enumerate(sub_env_cfgs):
        differing = sorted(
            k
            for k in set(env_cfg) | set(cfg)
            if k not in SUB_ENV_KEYS and cfg.get(k, _ABSENT) != env_cfg.get(k, _ABSENT)
        )
        if differing:
            raise ValueError(
                f"sub_env_cfgs[{i}] differs from env_cfg in {differing}: the simulations of one "
                f"batched env may differ only in {list(SUB_ENV_KEYS)}"
            )


def make_env(
    env_cfg: Mapping[str, Any],
    reward_cfg: Mapping[str, Any],
    metrics_cfg: Mapping[str, Any],
    seed: int | None = None,
    device: str = "cpu",
    shield_cfg: Mapping[str, Any] | None = None,
    num_envs: int = 1,
    sub_env_cfgs: Sequence[Mapping[str, Any]] | None = None,
) -> TransformedEnv:
    """SafeLane's env: ``TransformedEnv(GymEnv(highway-env), features + reward + statistics +
    [shield +] observation)``.

    ``num_envs > 1``: a :class:`HighwaySerialEnv` of that many simulations stepped in this process
    as one array program, batch ``[num_envs]``, the transforms running once per batched step
    (training's ``env.num_envs``).

    ``sub_env_cfgs``: one env config per simulation instead (``num_envs`` is their number), each
    differing from ``env_cfg`` in :data:`SUB_ENV_KEYS` at most (the evaluation runs grid cells of
    several densities as one batch); ``ValueError`` names any other key that differs.
    """
    transforms = make_transforms(env_cfg, reward_cfg, metrics_cfg, shield_cfg)
    if sub_env_cfgs is not None:
        check_sub_env_cfgs(env_cfg, sub_env_cfgs)
        num_envs = len(sub_env_cfgs)
    if num_envs == 1:
        base = make_base_env(env_cfg if sub_env_cfgs is None else sub_env_cfgs[0], device)
    elif sub_env_cfgs is None:
        base = HighwaySerialEnv(
            int(num_envs), functools.partial(make_base_env, dict(env_cfg), device)
        )
    else:  # one factory, per-simulation kwargs: TorchRL builds the specs once (identical)
        base = HighwaySerialEnv(
            num_envs,
            functools.partial(make_base_env, device=device),
            create_env_kwargs=[{"env_cfg": dict(cfg)} for cfg in sub_env_cfgs],
        )
    env = TransformedEnv(base, transforms)
    if seed is not None:
        env.set_seed(int(seed))
    return env
