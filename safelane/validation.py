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
import re
import reprlib
from collections.abc import Callable, Mapping
from typing import Any

import torch

from safelane.agent import (
    LOSS_FUNCTIONS,
    TARGET_UPDATERS,
    make_q_network,
)
from safelane.env import (
    ACTION_SETS,
    ENV_IDS,
    FEATURES_SET_BY_ENV,
    LONGITUDINAL,
    REWARD_LABEL,
    REWARD_SET_BY_ENV,
    make_reward,
    num_actions,
)
from safelane.logs import LOGGERS
from safelane.registry import HYDRA_KEYS, NETWORKS, SHIELDS
from safelane.replay import REPLAY_BUFFERS, REPLAY_STORE
from safelane.transforms import (
    KINEMATICS_FEATURES,
    AdaptiveSafetyReward,
    EpisodeStatistics,
    NormalizeKinematics,
    SafetyFeatures,
)
from safelane.transforms._common import check_flag, check_number

#: The most parameters a Q-network may have (checked on the meta device, before any allocation):
#: the paper's MLP has ~80,000, the attention network ~30,000.
MAX_PARAMETERS = 20_000_000
MAX_WIDTH, MAX_LAYERS = 65_536, 64  # any integer / list argument of a Q-network

#: Bounds on a config loaded from a file (an agent someone gave you), so that evaluating it cannot
#: run for hours or fill the memory: stock highway-v0 is 50 vehicles, 4 lanes, 40 s at 15 Hz.
LOADED_BOUNDS = {
    "env.vehicles_count": 500,
    "env.lanes_count": 10,
    "env.duration": 3600,  # [s]
    "env.policy_frequency": 100,  # [Hz]
    "env.simulation_frequency": 100,  # [Hz]
    "env.observation_vehicles": 100,
}
#: vehicles x duration x simulation frequency per episode: ~17 times stock highway-v0's 30,000
MAX_VEHICLE_STEPS = 500_000
#: [m/s] the IDM ego's desired speed (highway-env's vehicles drive 20-40 m/s)
MAX_IDM_TARGET_SPEED = 100.0
#: [s] the IDM ego's time gap (highway-env's IDM: 1.5 s)
MAX_IDM_TIME_GAP = 10.0
#: the IDM ego's acceleration exponent (highway-env's IDM: 4; its traffic draws 3.5-4.5)
MAX_IDM_ACCELERATION_EXPONENT = 20.0
#: The IDM ego's optional parameters: key -> (upper bound, unit); absent (a config saved before
#: the key existed) or null: highway-env's value.
_IDM_EGO_OPTIONS = {
    "env.idm_time_gap": (MAX_IDM_TIME_GAP, " (s)"),
    "env.idm_acceleration_exponent": (MAX_IDM_ACCELERATION_EXPONENT, ""),
}
#: highway-env's vehicles_density of a loaded env (its default is 1; the evaluation's grid, 0.5-2)
DENSITY_BOUNDS = (0.1, 10.0)
#: The shape of a loaded config: nesting depth, list length, string length, entries in all.
MAX_DEPTH, MAX_ITEMS, MAX_STRING, MAX_NODES = 8, 64, 1000, 10_000
#: Config keys whose values become a part of the run directory's path (``conf/config.yaml``).
PATH_NAME_KEYS = ("experiment_name",)
NAME = re.compile(r"[A-Za-z0-9._-]+")
MAX_NAME_LENGTH = 100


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
    """The value at ``key``, checked by :func:`~safelane.transforms._common.check_number`."""
    value = _get(cfg, key)
    try:
        check_number(key, value, ok, allowed, integer=integer)
    except ValueError as error:
        raise ConfigError(str(error)) from None
    return value


def _flag(cfg, key: str) -> bool:
    """The bool at ``key`` (``1`` or ``"yes"`` refused, not read as true)."""
    try:
        return check_flag(key, _get(cfg, key))
    except ValueError as error:
        raise ConfigError(str(error)) from None


def _idm_ego(cfg) -> None:
    limit = MAX_IDM_TARGET_SPEED
    _number(cfg, "env.idm_target_speed", lambda v: 0 < v <= limit, f"in (0, {limit}] (m/s)")
    for key, (bound, unit) in _IDM_EGO_OPTIONS.items():
        if _idm_option(cfg, key) is not None:
            _number(cfg, key, lambda v, b=bound: 0 < v <= b, f"in (0, {bound}]{unit}, or null")


def _idm_option(cfg, key: str) -> Any:
    """An :data:`_IDM_EGO_OPTIONS` key; absent (configs saved before it existed) reads as null."""
    env = _get(cfg, "env")
    return env.get(key.split(".", 1)[1]) if isinstance(env, Mapping) else None


def _choice(cfg, key: str, choices) -> Any:
    value = _get(cfg, key)
    try:
        known = value in choices
    except TypeError:  # an unhashable value (a list, a mapping)
        known = False
    if not known:
        raise ConfigError(f"{key}={reprlib.repr(value)} is unknown: must be one of {list(choices)}")
    return value


def _kind(cfg, slot: str, registry) -> str:
    """The registered ``<slot>.kind`` of a slot whose settings its builder checks itself."""
    kind = _get(cfg, f"{slot}.kind")
    if kind not in registry:
        raise ConfigError(
            f"{slot}.kind={reprlib.repr(kind)} is unknown: must be one of {registry.names()}"
        )
    return kind


def arguments(callable_, exclude=()) -> list[str]:
    """The keyword arguments a constructor takes: the keys its config group may hold."""
    return [
        name
        for name, p in inspect.signature(callable_).parameters.items()
        if name not in exclude and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    ]


def _build(prefix: str, allowed: list[str], settings: Mapping[str, Any], build: Callable) -> Any:
    """``build()``, after checking ``settings``' keys against ``allowed``; the builder's own
    ``ValueError`` (or ``TypeError``: a value of the wrong kind) becomes a ConfigError naming the
    key under ``prefix``."""
    if not isinstance(settings, Mapping):
        raise ConfigError(f"{prefix.rstrip('.')}={reprlib.repr(settings)} is not a mapping")
    for key in settings:
        if key not in allowed:
            raise ConfigError(f"{prefix}{key} is not a known setting: must be one of {allowed}")
    try:
        return build()
    except ValueError as error:
        raise ConfigError(f"{prefix}{error}") from None
    except TypeError as error:  # a value of the wrong kind (an int where a list goes...)
        text = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise ConfigError(
            f"{prefix.rstrip('.')}={reprlib.repr(dict(settings))} holds a value of the wrong "
            f"kind ({text})"
        ) from None


def reward_settings() -> list[str]:
    return ["kind", REWARD_LABEL, *arguments(AdaptiveSafetyReward, exclude=REWARD_SET_BY_ENV)]


def feature_settings() -> list[str]:
    return arguments(SafetyFeatures, exclude=FEATURES_SET_BY_ENV)


#: Config groups whose keys are a constructor's arguments: ``+group.key=value`` may add any of them.
OPEN_GROUPS = {"reward": reward_settings, "env.features": feature_settings}


def validate_env(cfg: Mapping[str, Any]) -> None:
    _choice(cfg, "env.id", ENV_IDS)
    actions = _choice(cfg, "env.actions", ACTION_SETS)
    if _choice(cfg, "env.longitudinal", LONGITUDINAL) == "idm":
        if actions != "lateral":
            raise ConfigError(
                f"env.longitudinal=idm needs env.actions=lateral (with {actions} actions the agent "
                "drives its own speed): use env.longitudinal=fixed or auto"
            )
        _idm_ego(cfg)
    _flag(cfg, "env.fast_sim")
    lanes = _number(cfg, "env.lanes_count", lambda v: v >= 1, ">= 1", integer=True)
    if _get(cfg, "env.longitudinal") == "auto" and actions == "lateral":
        _idm_ego(cfg)
    elif _get(cfg, "env.longitudinal") != "idm":
        for key in _IDM_EGO_OPTIONS:
            if _idm_option(cfg, key) is not None:
                raise ConfigError(
                    f"{key}={_idm_option(cfg, key)!r} needs the IDM ego (env.longitudinal=idm, "
                    f"or auto with env.actions=lateral); with env.actions={actions} and "
                    f"env.longitudinal={_get(cfg, 'env.longitudinal')} the agent drives its own "
                    "speed"
                )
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
    reward = _get(cfg, "reward")
    lanes = int(_get(cfg, "env.lanes_count"))  # checked by validate_env, which runs first
    _build("reward.", reward_settings(), reward, lambda: make_reward(reward, lanes_count=lanes))


def validate_metrics(cfg: Mapping[str, Any]) -> None:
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
    _number(cfg, "agent.gamma", lambda v: 0 < v <= 1, "in (0, 1]")
    _number(cfg, "agent.lr", lambda v: v > 0, "> 0")
    _number(cfg, "agent.batch_size", lambda v: v >= 1, ">= 1", integer=True)
    _number(cfg, "agent.max_grad_norm", lambda v: v > 0, "> 0")
    _choice(cfg, "agent.loss_function", LOSS_FUNCTIONS)
    _flag(cfg, "agent.double_dqn")
    if _get(cfg, "agent.compile") != "auto":
        try:
            check_flag("agent.compile", _get(cfg, "agent.compile"))
        except ValueError as error:
            raise ConfigError(f"{error} (or auto)") from None
    updater = _get(cfg, "agent.target_updater")
    updater_fn, settings = _resolve(TARGET_UPDATERS, "agent.target_updater.", updater)
    _build(
        "agent.target_updater.",
        ["kind", *arguments(updater_fn, exclude=("loss",))],
        updater,
        lambda: updater_fn(loss=None, **settings),  # checks the settings, builds nothing
    )
    eps_start = _number(cfg, "agent.eps_start", lambda v: 0 <= v <= 1, "in [0, 1]")
    _number(
        cfg, "agent.eps_end", lambda v: 0 <= v <= eps_start, f"in [0, agent.eps_start={eps_start}]"
    )
    _number(cfg, "agent.eps_decay_frames", lambda v: v >= 1, ">= 1", integer=True)

    network = _get(cfg, "agent.network")
    rows = int(_get(cfg, "env.observation_vehicles"))
    actions = num_actions(_get(cfg, "env.actions"))
    network_class, settings = _resolve(NETWORKS, "agent.network.", network)
    for key, value in settings.items():
        sizes = value if isinstance(value, list) else [value]
        if len(sizes) > MAX_LAYERS or any(
            isinstance(n, int) and not isinstance(n, bool) and n > MAX_WIDTH for n in sizes
        ):
            raise ConfigError(
                f"agent.network.{key}={value!r} is out of range: at most {MAX_LAYERS} layers "
                f"of at most {MAX_WIDTH} units"
            )
    allowed = ["kind", *arguments(network_class, exclude=("observation_shape", "num_actions"))]
    with torch.device("meta"):  # checks the arguments and counts parameters, allocating nothing
        built = _build(
            "agent.network.",
            allowed,
            network,
            lambda: make_q_network(network, (rows, len(KINEMATICS_FEATURES)), actions),
        )
    count = sum(p.numel() for p in built.parameters())
    if count > MAX_PARAMETERS:
        raise ConfigError(
            f"agent.network has {count:,} parameters: must be at most {MAX_PARAMETERS:,}"
        )


def _resolve(registry, prefix: str, settings: Any) -> tuple[Any, dict]:
    """The registered entry and plain arguments of a ``kind`` entry (:mod:`safelane.registry`):
    never an import, never a nested build."""
    try:
        return registry.resolve(settings)
    except ValueError as error:
        raise ConfigError(f"{prefix}{error}") from None


def validate_shield(cfg: Mapping[str, Any]) -> None:
    """No shield (``kind: none``), or a registered transform class (``kind``) and its
    arguments."""
    shield = _get(cfg, "shield")
    shield_class, kwargs = _resolve(SHIELDS, "shield.", shield)
    if shield_class is None:
        return
    allowed = ["kind", *arguments(shield_class, exclude=("lanes_count", "num_actions"))]
    lanes, actions = int(_get(cfg, "env.lanes_count")), num_actions(_get(cfg, "env.actions"))
    _build(
        "shield.",
        allowed,
        shield,
        lambda: shield_class(lanes_count=lanes, num_actions=actions, **kwargs),
    )


def check_loaded_bounds(cfg: Mapping[str, Any]) -> None:
    """A config loaded from a file (agent file, resume state) is plain data of a bounded size
    whose env is bounded by :data:`LOADED_BOUNDS`: checked before anything is built."""
    nodes = 0

    def walk(value: Any, where: str, depth: int) -> None:
        nonlocal nodes
        nodes += 1
        if nodes > MAX_NODES or depth > MAX_DEPTH:
            raise ConfigError(
                f"the config is too large (over {MAX_NODES} entries or {MAX_DEPTH} levels)"
            )
        if isinstance(value, str) and len(value) > MAX_STRING:
            raise ConfigError(
                f"{where} is a string of {len(value)} characters: at most {MAX_STRING}"
            )
        if isinstance(value, str) and "${" in value:  # a saved config is resolved: no resolvers
            raise ConfigError(f"{where}={value!r} holds an interpolation")
        if isinstance(value, (list, tuple)):
            if len(value) > MAX_ITEMS:
                raise ConfigError(f"{where} has {len(value)} items: at most {MAX_ITEMS}")
            for i, item in enumerate(value):
                walk(item, f"{where}[{i}]", depth + 1)
        elif isinstance(value, Mapping):
            for key, item in value.items():
                name = f"{where}.{key}" if where else str(key)
                if not isinstance(key, str):
                    raise ConfigError(f"{where}: key {key!r} is not a string")
                if key in HYDRA_KEYS:  # components are named by kind, in SafeLane's registries
                    raise ConfigError(
                        f"{name}: Hydra's {key!r} is not allowed in a SafeLane config"
                    )
                walk(item, name, depth + 1)
        elif not isinstance(value, (str, int, float, bool, type(None))):
            raise ConfigError(f"{where}={value!r} is not a plain value")

    walk(cfg, "", 0)
    check_env_bounds(_get(cfg, "env"))


def check_env_bounds(env: Mapping[str, Any], prefix: str = "env") -> None:
    """An env config of a loaded file, or one the evaluation builds from it (a grid cell scales
    its vehicle count by the density), within :data:`LOADED_BOUNDS`."""
    if not isinstance(env, Mapping):
        raise ConfigError(f"{prefix} is not a mapping")
    cfg = {"env": env}
    for key, limit in LOADED_BOUNDS.items():
        _number(cfg, key, lambda v, limit=limit: v <= limit, f"<= {limit}", integer=True)
    low, high = DENSITY_BOUNDS
    _number(cfg, "env.vehicles_density", lambda v: low <= v <= high, f"in [{low}, {high}]")
    steps = (
        _get(cfg, "env.vehicles_count")
        * _get(cfg, "env.duration")
        * _get(cfg, "env.simulation_frequency")
    )
    if steps > MAX_VEHICLE_STEPS:
        raise ConfigError(
            f"env.vehicles_count x env.duration x env.simulation_frequency = {steps:,} simulated "
            f"vehicle steps per episode: at most {MAX_VEHICLE_STEPS:,}"
        )


def validate_agent_config(cfg: Mapping[str, Any]) -> None:
    """The groups that build a trained agent and its env (what a checkpoint's config must hold)."""
    validate_env(cfg)
    validate_reward(cfg)
    validate_metrics(cfg)
    validate_agent(cfg)
    validate_shield(cfg)
    # np.random.seed (seed_everything) takes [0, 2**32)
    _number(cfg, "seed", lambda v: 0 <= v < 2**32, "in [0, 2**32)", integer=True)


def validate_train_config(cfg: Mapping[str, Any]) -> None:
    """Raises :class:`ConfigError` on the first bad value of a training config."""
    validate_path_names(cfg)
    validate_agent_config(cfg)

    kind = _kind(cfg, "replay", REPLAY_BUFFERS)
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
    _kind(cfg, "logger", LOGGERS)


def validate_path_names(cfg: Mapping[str, Any]) -> None:
    """Values that become a directory name (``experiment_name``) are one plain name: letters,
    digits, ``.``, ``_``, ``-``, not ``.`` or ``..``, at most ``MAX_NAME_LENGTH`` characters, so a
    run directory stays inside its parent."""
    for key in PATH_NAME_KEYS:
        value = cfg.get(key)
        if isinstance(value, str) and len(value) > MAX_NAME_LENGTH:
            raise ConfigError(
                f"{key} is {len(value)} characters long: must be at most {MAX_NAME_LENGTH}"
            )
        if not isinstance(value, str) or not NAME.fullmatch(value) or value in (".", ".."):
            raise ConfigError(
                f"{key}={value!r} is not a plain name: must be letters, digits, '.', '_' or '-' "
                "(it names the run directory)"
            )
