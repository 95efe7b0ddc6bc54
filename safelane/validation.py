"""Checks a composed training config before any work starts: one line naming the key, the value
and what is allowed.

The lists of allowed values come from the components that own them (``env.py``'s env ids and
action sets, ``replay.py``'s buffers, ``agent.py``'s target updaters, ``logs.py``'s loggers), and
the reward's, the safety features' and the Q-network's keys and ranges from their constructors,
which check their own arguments: nothing here re-lists them. ``train.py`` runs these checks on
every job of a command line before Hydra starts.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping
from typing import Any


class ConfigError(ValueError):
    """A config value is out of range or of the wrong kind."""


def _get(cfg: Mapping[str, Any], dotted: str) -> Any:
    value: Any = cfg
    for part in dotted.split("."):
        if not isinstance(value, Mapping) or part not in value:
            raise ConfigError(f"{dotted} is missing from the config")
        value = value[part]
    return value


def _number(cfg, key: str, ok: Callable[[float], bool], allowed: str, integer: bool = False):
    value = _get(cfg, key)
    kind = int if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kind) or not math.isfinite(value):
        raise ConfigError(
            f"{key}={value!r} is not {'an integer' if integer else 'a number'}: must be {allowed}"
        )
    if not ok(value):
        raise ConfigError(f"{key}={value!r} is out of range: must be {allowed}")
    return value


def _choice(cfg, key: str, choices) -> Any:
    value = _get(cfg, key)
    if value not in choices:
        raise ConfigError(f"{key}={value!r} is unknown: must be one of {list(choices)}")
    return value


def arguments(callable_, exclude=()) -> list[str]:
    """The keyword arguments a constructor takes: the keys its config group may hold."""
    return [
        name
        for name, p in inspect.signature(callable_).parameters.items()
        if name not in exclude and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    ]


def _build(prefix: str, allowed: list[str], settings: Mapping[str, Any], build: Callable) -> Any:
    """``build()``, after checking ``settings``' keys against ``allowed``; the builder's own
    ``ValueError`` becomes a ConfigError naming the key under ``prefix``."""
    for key in settings:
        if key not in allowed:
            raise ConfigError(f"{prefix}{key} is not a known setting: must be one of {allowed}")
    try:
        return build()
    except ValueError as error:
        raise ConfigError(f"{prefix}{error}") from None


def reward_settings() -> list[str]:
    from safelane.transforms import AdaptiveSafetyReward

    return ["name", *arguments(AdaptiveSafetyReward)]


def feature_settings() -> list[str]:
    from safelane.env import FEATURES_SET_BY_ENV
    from safelane.transforms import SafetyFeatures

    return arguments(SafetyFeatures, exclude=FEATURES_SET_BY_ENV)


#: Config groups whose keys are a constructor's arguments: ``+group.key=value`` may add any of them.
OPEN_GROUPS = {"reward": reward_settings, "env.features": feature_settings}


def validate_env(cfg: Mapping[str, Any]) -> None:
    from safelane.env import ACTION_SETS, ENV_IDS, LONGITUDINAL
    from safelane.transforms import SafetyFeatures

    _choice(cfg, "env.id", ENV_IDS)
    actions = _choice(cfg, "env.actions", ACTION_SETS)
    if _choice(cfg, "env.longitudinal", LONGITUDINAL) == "idm":
        if actions != "lateral":
            raise ConfigError(
                f"env.longitudinal=idm needs env.actions=lateral (with {actions} actions the agent "
                "drives its own speed): use env.longitudinal=fixed or auto"
            )
        _number(cfg, "env.idm_target_speed", lambda v: v > 0, "> 0 (m/s)")
    _choice(cfg, "env.fast_sim", (True, False))
    lanes = _number(cfg, "env.lanes_count", lambda v: v >= 1, ">= 1", integer=True)
    if _get(cfg, "env.longitudinal") == "auto" and actions == "lateral":
        _number(cfg, "env.idm_target_speed", lambda v: v > 0, "> 0 (m/s)")
    _number(cfg, "env.vehicles_count", lambda v: v >= 0, ">= 0", integer=True)
    _number(cfg, "env.vehicles_density", lambda v: v > 0, "> 0")
    _number(cfg, "env.duration", lambda v: v >= 1, ">= 1 (seconds)", integer=True)
    policy = _number(cfg, "env.policy_frequency", lambda v: v >= 1, ">= 1 (Hz)", integer=True)
    _number(
        cfg,
        "env.simulation_frequency",
        lambda v: v >= policy,
        f">= env.policy_frequency ({policy})",
        integer=True,
    )
    _number(
        cfg,
        "env.observation_vehicles",
        lambda v: v >= 2,
        ">= 2 (the ego and one other)",
        integer=True,
    )
    from safelane.transforms import NormalizeKinematics

    scales = _get(cfg, "env.observation_scales")
    _build(
        "env.observation_scales.",
        arguments(NormalizeKinematics, exclude=("features", "in_key", "out_key", "flatten")),
        scales,
        lambda: NormalizeKinematics(**scales),
    )
    features = _get(cfg, "env.features")
    _build(
        "env.features.",
        feature_settings(),
        features,
        lambda: SafetyFeatures(lanes_count=lanes, **features),
    )


def validate_reward(cfg: Mapping[str, Any]) -> None:
    from safelane.env import make_reward

    reward = _get(cfg, "reward")
    _build("reward.", reward_settings(), reward, lambda: make_reward(reward))


def validate_metrics(cfg: Mapping[str, Any]) -> None:
    from safelane.transforms import EpisodeStatistics

    metrics = _get(cfg, "metrics")
    allowed = ["ttc_thresholds", "headway_thresholds"]
    _build(
        "metrics.",
        allowed,
        metrics,
        lambda: EpisodeStatistics(
            **{k: list(_get(cfg, f"metrics.{k}")) for k in allowed}, step_duration=1.0
        ),
    )


def validate_agent(cfg: Mapping[str, Any]) -> None:
    from safelane.agent import (
        LOSS_FUNCTIONS,
        TARGET_UPDATER_SETTINGS,
        TARGET_UPDATERS,
        make_q_network,
    )
    from safelane.env import num_actions
    from safelane.transforms import KINEMATICS_FEATURES

    _number(cfg, "agent.gamma", lambda v: 0 < v <= 1, "in (0, 1]")
    _number(cfg, "agent.lr", lambda v: v > 0, "> 0")
    _number(cfg, "agent.batch_size", lambda v: v >= 1, ">= 1", integer=True)
    _number(cfg, "agent.max_grad_norm", lambda v: v > 0, "> 0")
    _choice(cfg, "agent.loss_function", LOSS_FUNCTIONS)
    target = _choice(cfg, "agent.target_update", TARGET_UPDATERS)
    key, ok, allowed, integer = TARGET_UPDATER_SETTINGS[target]
    _number(cfg, f"agent.{key}", ok, allowed, integer=integer)
    eps_start = _number(cfg, "agent.eps_start", lambda v: 0 <= v <= 1, "in [0, 1]")
    _number(
        cfg, "agent.eps_end", lambda v: 0 <= v <= eps_start, f"in [0, agent.eps_start={eps_start}]"
    )
    _number(cfg, "agent.eps_decay_frames", lambda v: v >= 1, ">= 1", integer=True)

    network = dict(_get(cfg, "agent.network"))
    target_class = network.get("_target_")
    if not isinstance(target_class, str):
        raise ConfigError("agent.network._target_ is missing: name the Q-network class")
    try:
        from hydra.utils import get_class

        network_class = get_class(target_class)
    except Exception:
        raise ConfigError(
            f"agent.network._target_={target_class!r} is not an importable class"
        ) from None
    allowed = ["_target_", *arguments(network_class, exclude=("observation_shape", "num_actions"))]
    rows = int(_get(cfg, "env.observation_vehicles"))
    actions = num_actions(_get(cfg, "env.actions"))
    _build(
        "agent.network.",
        allowed,
        network,
        lambda: make_q_network(network, (rows, len(KINEMATICS_FEATURES)), actions),
    )


def validate_shield(cfg: Mapping[str, Any]) -> None:
    """No shield (an empty group), or a transform class (``_target_``) and its arguments."""
    shield = dict(cfg.get("shield") or {})
    if not shield:
        return
    target_class = shield.get("_target_")
    try:
        from hydra.utils import get_class

        shield_class = get_class(target_class)
    except Exception:
        raise ConfigError(f"shield._target_={target_class!r} is not an importable class") from None
    from safelane.env import num_actions

    allowed = ["_target_", *arguments(shield_class, exclude=("lanes_count", "num_actions"))]
    kwargs = {k: v for k, v in shield.items() if k != "_target_"}
    lanes, actions = int(_get(cfg, "env.lanes_count")), num_actions(_get(cfg, "env.actions"))
    _build(
        "shield.",
        allowed,
        shield,
        lambda: shield_class(lanes_count=lanes, num_actions=actions, **kwargs),
    )


def validate_agent_config(cfg: Mapping[str, Any]) -> None:
    """The groups that build a trained agent and its env (what a checkpoint's config must hold)."""
    validate_env(cfg)
    validate_reward(cfg)
    validate_metrics(cfg)
    validate_agent(cfg)
    validate_shield(cfg)
    _number(cfg, "seed", lambda v: v >= 0, ">= 0", integer=True)


def validate_train_config(cfg: Mapping[str, Any]) -> None:
    """Raises :class:`ConfigError` on the first bad value of a training config."""
    from safelane.logs import LOGGER_KINDS
    from safelane.replay import REPLAY_BUFFERS, REPLAY_STORE

    validate_agent_config(cfg)

    kind = _choice(cfg, "replay.kind", REPLAY_BUFFERS)
    _choice(cfg, "replay.store", REPLAY_STORE)
    batch = _get(cfg, "agent.batch_size")
    _number(
        cfg, "replay.capacity", lambda v: v >= batch, f">= agent.batch_size ({batch})", integer=True
    )
    if kind == "prioritized":
        _number(cfg, "replay.alpha", lambda v: v >= 0, ">= 0")
        _number(cfg, "replay.beta_start", lambda v: 0 <= v <= 1, "in [0, 1]")
        _number(cfg, "replay.beta_end", lambda v: 0 <= v <= 1, "in [0, 1]")
        _number(cfg, "replay.priority_eps", lambda v: v > 0, "> 0")

    total = _number(cfg, "budget.total_frames", lambda v: v >= 1, ">= 1", integer=True)
    per_batch = _number(
        cfg,
        "budget.frames_per_batch",
        lambda v: 1 <= v <= total,
        f"in [1, budget.total_frames={total}]",
        integer=True,
    )
    _number(
        cfg,
        "budget.total_frames",
        lambda v: v % per_batch == 0,
        f"a multiple of budget.frames_per_batch ({per_batch})",
        integer=True,
    )
    _number(
        cfg,
        "budget.init_random_frames",
        lambda v: 0 <= v <= total and v % per_batch == 0,
        f"a multiple of budget.frames_per_batch ({per_batch}) in [0, budget.total_frames={total}]",
        integer=True,
    )
    _number(cfg, "budget.updates_per_batch", lambda v: v >= 1, ">= 1", integer=True)
    num_envs = _number(cfg, "env.num_envs", lambda v: v >= 1, ">= 1", integer=True)
    for key in ("budget.frames_per_batch", "budget.init_random_frames"):
        _number(
            cfg,
            key,
            lambda v: v % num_envs == 0,
            f"a multiple of env.num_envs ({num_envs}): each env collects the same steps",
            integer=True,
        )

    _number(cfg, "greedy_eval.episodes", lambda v: v >= 1, ">= 1", integer=True)
    _number(cfg, "greedy_eval.interval_frames", lambda v: v >= 1, ">= 1", integer=True)
    _number(cfg, "greedy_eval.seed_offset", lambda v: v >= 1, ">= 1", integer=True)
    _number(cfg, "checkpoint.interval_frames", lambda v: v >= 1, ">= 1", integer=True)
    _number(cfg, "checkpoint.keep", lambda v: v >= 1, ">= 1", integer=True)
    _number(cfg, "threads", lambda v: v >= 0, ">= 0 (0: torch's default)", integer=True)
    _choice(cfg, "logger.kind", LOGGER_KINDS)


def check_train_jobs(jobs: list) -> None:
    """Checks the jobs of one command line together, before Hydra writes anything
    (``jobs``: ``(config, run_dir or None)`` pairs, None for a fresh timestamped directory):

    - two jobs of a sweep must not share a run directory;
    - a job whose run directory already holds checkpoints must be resumable with its config
      (else Hydra would overwrite that directory's ``.hydra/`` before the trainer refused).
    """
    from omegaconf import OmegaConf

    from safelane.resume import checkpoint_to_resume

    seen: dict[str, int] = {}
    for i, (cfg, run_dir) in enumerate(jobs):
        if run_dir is None:
            continue
        if str(run_dir) in seen:
            raise ConfigError(
                f"sweep jobs {seen[str(run_dir)]} and {i} would share the run directory "
                f"{run_dir}: sweep experiment and seed, or give "
                "'hydra.sweep.subdir=${hydra.job.num}'"
            )
        seen[str(run_dir)] = i
        try:
            checkpoint_to_resume(run_dir, OmegaConf.to_container(cfg, resolve=True), cfg.resume)
        except RuntimeError as error:  # ResumeError, CheckpointError
            raise ConfigError(str(error)) from None
