"""A trained agent as a TorchRL policy and its env: ``load_policy(path)`` and ``load_env(path)``
for users, ``build_actor`` for the evaluation.

An agent trained with a shield (``shield=ttc``) drives only through it: the policy takes the best
action the shield's ``action_mask`` allows, and the env that :func:`load_env` builds writes that
mask, as in training and in ``evaluate.py``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from highway_env.envs import HighwayEnv, HighwayEnvFast
from torchrl.data import OneHot
from torchrl.envs import TransformedEnv
from torchrl.modules import QValueActor

from safelane.agent import make_actor
from safelane.checkpoint import AgentFile, CheckpointError, load_agent
from safelane.env import TRAFFIC_KEYS, make_env, num_actions
from safelane.registry import SHIELDS
from safelane.transforms._common import check_number
from safelane.validation import ConfigError, check_loaded_bounds, validate_env

#: ``load_env(scenario=...)``: stock highway-env's own traffic of each env id (its
#: ``default_config``), the keys ``evaluate.py``'s named scenarios fix (``conf/eval/default.yaml``).
SCENARIO_ENVS = {"highway-v0": HighwayEnv, "highway-fast-v0": HighwayEnvFast}


#: Env keys that make the agent's observation or action set: ``load_env`` keeps the agent's own.
INTERFACE_KEYS = ("actions", "observation_vehicles", "observation_scales", "longitudinal")


def check_seed(seed: Any) -> None:
    try:
        check_number("seed", seed, lambda v: 0 <= v < 2**63, "an integer in [0, 2**63)", True)
    except ValueError as error:
        raise ConfigError(str(error)) from None


def _agent(agent: str | Path | AgentFile) -> AgentFile:
    return agent if isinstance(agent, AgentFile) else load_agent(agent)


def shield_mask_key(config: Mapping[str, Any]) -> str | None:
    """The action-mask key of the shield an agent's config carries (None: no shield)."""
    shield = config.get("shield")
    if not SHIELDS.enabled(shield):
        return None
    env = config["env"]
    return SHIELDS.build(
        shield, lanes_count=int(env["lanes_count"]), num_actions=num_actions(env["actions"])
    ).action_mask_key


def build_actor(agent: AgentFile, action_mask_key: str | None = None) -> QValueActor:
    """The greedy Q-value actor of a checked agent file, its weights loaded (eval mode)."""
    spec = OneHot(agent.num_actions)
    try:
        actor = make_actor(
            agent.config["agent"], agent.observation_shape, spec, action_mask_key=action_mask_key
        )
        actor.load_state_dict(agent.actor)
    except Exception as error:  # a config the builder rejects, or weights of other shapes
        first = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise CheckpointError(
            f"checkpoint {agent.path}: the actor cannot be built from it ({first})"
        ) from None
    return actor.eval()


def load_policy(agent: str | Path | AgentFile) -> QValueActor:
    """The greedy policy of a checkpoint, with its shield: on the env of :func:`load_env`, it
    takes the actions ``evaluate.py`` takes.

    The file is loaded without running any code (``torch.load(weights_only=True)``, only
    registered classes built) and checked entry by entry first; a bad file raises
    :class:`~safelane.checkpoint.CheckpointError` with a one-line message. A shielded agent's
    policy reads the shield's ``action_mask`` from its input, so it runs only on an env that
    writes one (a ``KeyError`` naming the key otherwise). Run it under
    ``set_exploration_type(ExplorationType.DETERMINISTIC)`` (it has no exploration).
    """
    agent = _agent(agent)
    return build_actor(agent, action_mask_key=shield_mask_key(agent.config))


def load_env(
    agent: str | Path | AgentFile,
    seed: int | None = None,
    scenario: str | None = None,
    **env_overrides: Any,
) -> TransformedEnv:
    """The SafeLane env an agent was trained for, its shield included (if it has one).

    ``scenario``: ``"highway-v0"`` or ``"highway-fast-v0"``, that env with stock highway-env's
    own traffic (what ``evaluate.py``'s named scenarios are; None: the training env's traffic).
    ``env_overrides``: any ``env`` config key (e.g. ``vehicles_density=2.0``), checked as a
    training config's; a bad one is a one-line :class:`~safelane.validation.ConfigError`.
    """
    agent = _agent(agent)
    config = agent.config
    env_cfg = dict(config["env"])
    if seed is not None:
        check_seed(seed)
    changed_interface = sorted(set(env_overrides) & set(INTERFACE_KEYS))
    if changed_interface:
        raise ConfigError(
            f"env.{changed_interface[0]} is the agent's own (its observation or actions): "
            f"load_env cannot change {list(INTERFACE_KEYS)}"
        )
    if scenario is not None:
        if not isinstance(scenario, str) or scenario not in SCENARIO_ENVS:
            raise ConfigError(
                f"scenario={scenario!r} is unknown: must be one of {list(SCENARIO_ENVS)}"
            )
        stock = SCENARIO_ENVS[scenario].default_config()
        env_cfg.update(id=scenario, **{key: stock[key] for key in TRAFFIC_KEYS})
    unknown = sorted(set(env_overrides) - set(env_cfg))
    if unknown:
        raise ConfigError(f"env.{unknown[0]} is not a known key: env takes {sorted(env_cfg)}")
    env_cfg.update(env_overrides)
    checked = dict(config, env=env_cfg)
    check_loaded_bounds(checked)
    validate_env(checked)
    return make_env(
        env_cfg,
        config["reward"],
        config["metrics"],
        seed=seed,
        shield_cfg=config.get("shield") or None,
    )
