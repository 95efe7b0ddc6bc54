"""Checks a composed training config before any work starts: one line naming the key, the value
and what is allowed.

Imports nothing heavy (no torch): ``train.py`` checks every job of a command line with it before
Hydra starts, in about a second.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

ENV_IDS = ("highway-v0", "highway-fast-v0")
#: ``lateral``: the paper's 3 actions (0 = change to the left lane, 1 = keep lane, 2 = change to the
#: right lane; the speed is held by highway-env's controller). ``meta``: highway-env's 5 meta-actions.
ACTION_SETS = ("lateral", "meta")
REPLAY_KINDS = ("prioritized", "uniform")
LOGGER_KINDS = ("csv", "tensorboard", "wandb", "none")
FEATURE_SETTINGS = (
    "perception_range",
    "ttc_horizon",
    "headway_horizon",
    "density_radius",
    "lane_width",
    "vehicle_length",
    "vehicle_width",
    "max_steps_since_lane_change",
)

#: AdaptiveSafetyReward's magnitudes (signs are fixed by the reward) and its strictly positive scales.
REWARD_NON_NEGATIVE = (
    "progress_weight",
    "collision_penalty",
    "ttc_weight",
    "headway_weight",
    "cut_in_weight",
    "boundary_weight",
    "lane_change_weight",
    "repeat_lane_change_weight",
    "speed_change_weight",
    "threshold_density_gain",
    "threshold_speed_gain",
    "penalty_density_gain",
)
REWARD_POSITIVE = (
    "ttc_threshold",
    "headway_threshold",
    "lane_change_window",
    "speed_change_scale",
    "reference_density",
    "reference_speed",
)
REWARD_OTHER = (
    "name",
    "speed_range",
    "proximity_scaling",
    "reward_key",
    "env_reward_key",
    "crashed_key",
)


class ConfigError(ValueError):
    """A config value is out of range or of the wrong kind."""


#: Keys that may differ between a run and its resumption.
RESUME_FREE_KEYS = ("resume", "progress_bar")


def config_differences(saved: dict, current: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two resolved configs."""
    out = []
    for key in sorted(set(saved) | set(current)):
        name = f"{prefix}{key}"
        if name in RESUME_FREE_KEYS:
            continue
        a, b = saved.get(key), current.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += config_differences(a, b, prefix=f"{name}.")
        elif a != b:
            out.append(f"{name}: {a!r} -> {b!r}")
    return out


def _get(cfg: Mapping[str, Any], dotted: str, prefix: str = "") -> Any:
    value: Any = cfg
    for part in dotted.split("."):
        if not isinstance(value, Mapping) or part not in value:
            raise ConfigError(f"{prefix}{dotted} is missing from the config")
        value = value[part]
    return value


def _number(
    cfg,
    key: str,
    ok: Callable[[float], bool],
    allowed: str,
    integer: bool = False,
    prefix: str = "",
):
    value = _get(cfg, key)
    key = prefix + key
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


def validate_env(cfg: Mapping[str, Any]) -> None:
    _choice(cfg, "env.id", ENV_IDS)
    _choice(cfg, "env.actions", ACTION_SETS)
    _choice(cfg, "env.fast_sim", (True, False))
    _number(cfg, "env.lanes_count", lambda v: v >= 1, ">= 1", integer=True)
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
    features = _get(cfg, "env.features")
    for key in features:
        if key not in FEATURE_SETTINGS:
            raise ConfigError(
                f"env.features.{key} is not a SafetyFeatures setting: must be one of {list(FEATURE_SETTINGS)}"
            )
        _number(cfg, f"env.features.{key}", lambda v: v > 0, "> 0")


def check_reward_arguments(arguments: Mapping[str, Any]) -> None:
    """Raises :class:`ConfigError` for a bad AdaptiveSafetyReward argument (used by the transform
    itself and by config validation)."""
    for name in REWARD_NON_NEGATIVE:
        if name in arguments:
            _number(arguments, name, lambda v: v >= 0, ">= 0", prefix="reward.")
    for name in REWARD_POSITIVE:
        if name in arguments:
            _number(arguments, name, lambda v: v > 0, "> 0", prefix="reward.")
    if "speed_range" in arguments:
        low_high = list(arguments["speed_range"])
        if len(low_high) != 2 or not low_high[1] > low_high[0]:
            raise ConfigError(
                f"reward.speed_range={low_high!r} is out of range: must be [low, high] with high > low"
            )


def validate_reward(cfg: Mapping[str, Any]) -> None:
    reward = _get(cfg, "reward")
    known = set(REWARD_NON_NEGATIVE) | set(REWARD_POSITIVE) | set(REWARD_OTHER)
    for key in reward:
        if key not in known:
            raise ConfigError(
                f"reward.{key} is not a reward setting: must be one of {sorted(known)}"
            )
    check_reward_arguments(reward)


def validate_metrics(cfg: Mapping[str, Any]) -> None:
    for key in ("metrics.ttc_thresholds", "metrics.headway_thresholds"):
        values = _get(cfg, key)
        if not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in values
        ):
            raise ConfigError(f"{key}={list(values)!r} is out of range: must be numbers > 0")


def validate_train_config(cfg: Mapping[str, Any]) -> None:
    """Raises :class:`ConfigError` on the first bad value of a training config."""
    validate_env(cfg)
    validate_reward(cfg)
    validate_metrics(cfg)
    _number(cfg, "seed", lambda v: v >= 0, ">= 0", integer=True)

    _number(cfg, "agent.gamma", lambda v: 0 < v <= 1, "in (0, 1]")
    _number(cfg, "agent.lr", lambda v: v > 0, "> 0")
    _number(cfg, "agent.batch_size", lambda v: v >= 1, ">= 1", integer=True)
    _number(cfg, "agent.max_grad_norm", lambda v: v > 0, "> 0")
    _choice(cfg, "agent.loss_function", ("l2", "l1", "smooth_l1"))
    hidden = _get(cfg, "agent.hidden_sizes")
    if not all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in hidden):
        raise ConfigError(
            f"agent.hidden_sizes={list(hidden)!r} is out of range: must be integers >= 1"
        )
    target = _choice(cfg, "agent.target_update", ("soft", "hard"))
    if target == "soft":
        _number(cfg, "agent.tau", lambda v: 0 < v <= 1, "in (0, 1]")
    else:
        _number(cfg, "agent.hard_update_interval", lambda v: v >= 1, ">= 1", integer=True)
    eps_start = _number(cfg, "agent.eps_start", lambda v: 0 <= v <= 1, "in [0, 1]")
    _number(
        cfg, "agent.eps_end", lambda v: 0 <= v <= eps_start, f"in [0, agent.eps_start={eps_start}]"
    )
    _number(cfg, "agent.eps_decay_frames", lambda v: v >= 1, ">= 1", integer=True)

    kind = _choice(cfg, "replay.kind", REPLAY_KINDS)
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

    _number(cfg, "eval.episodes", lambda v: v >= 1, ">= 1", integer=True)
    _number(cfg, "eval.interval_frames", lambda v: v >= 1, ">= 1", integer=True)
    _number(cfg, "eval.seed_offset", lambda v: v >= 1, ">= 1", integer=True)
    _number(cfg, "checkpoint.interval_frames", lambda v: v >= 1, ">= 1", integer=True)
    _number(cfg, "checkpoint.keep", lambda v: v >= 1, ">= 1", integer=True)
    _choice(cfg, "logger.kind", LOGGER_KINDS)


def check_train_jobs(configs: list, hydra_overrides: list[str], multirun: bool) -> None:
    """Checks the jobs of one command line together, before Hydra writes anything:

    - two jobs of a sweep must not share a run directory (``<experiment_name>/seed<seed>``);
    - a job whose run directory already holds checkpoints must be resumable with its config
      (else Hydra would overwrite that directory's ``.hydra/`` before the trainer refused).
    """
    from pathlib import Path

    from omegaconf import OmegaConf

    given = dict(o.split("=", 1) for o in hydra_overrides if "=" in o)
    if multirun and "hydra.sweep.subdir" not in given:
        seen: dict[tuple, int] = {}
        for i, cfg in enumerate(configs):
            key = (cfg.experiment_name, cfg.seed)
            if key in seen:
                raise ConfigError(
                    f"sweep jobs {seen[key]} and {i} would share the run directory "
                    f"{key[0]}/seed{key[1]}: sweep experiment and seed, or give "
                    "'hydra.sweep.subdir=${hydra.job.num}'"
                )
            seen[key] = i
    for cfg in configs:
        if multirun and "hydra.sweep.dir" in given and "hydra.sweep.subdir" not in given:
            run_dir = Path(given["hydra.sweep.dir"]) / str(cfg.experiment_name) / f"seed{cfg.seed}"
        elif not multirun and "hydra.run.dir" in given:
            run_dir = Path(given["hydra.run.dir"])
        else:
            continue  # a fresh, timestamped directory
        if not any((run_dir / "checkpoints").glob("checkpoint_*.pt")):
            continue
        if not cfg.resume:
            raise ConfigError(
                f"{run_dir} already holds checkpoints; pass resume=true to continue it or use a new run directory"
            )
        saved = run_dir / ".hydra" / "config.yaml"
        if saved.is_file():
            before = OmegaConf.to_container(OmegaConf.load(saved), resolve=True)
            changed = config_differences(before, OmegaConf.to_container(cfg, resolve=True))
            if changed:
                raise ConfigError(
                    f"cannot resume {run_dir}: the config differs ({'; '.join(changed[:3])})"
                )
