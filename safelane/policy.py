"""A trained agent as a TorchRL policy: ``load_policy(path)`` for users, ``build_actor`` for the
evaluation."""

from __future__ import annotations

from pathlib import Path

from torchrl.data import OneHot
from torchrl.modules import QValueActor

from safelane.agent import make_actor
from safelane.checkpoint import AgentFile, CheckpointError, load_agent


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


def load_policy(path: str | Path) -> QValueActor:
    """The greedy policy of a checkpoint, ready to run on the SafeLane env it was trained for.

    The file is loaded without running any code (``torch.load(weights_only=True)``) and checked
    entry by entry first; a bad file raises :class:`~safelane.checkpoint.CheckpointError` with
    a one-line message. Build the env from the same file's config::

        agent = load_agent(path)
        env = make_env(agent.config["env"], agent.config["reward"], agent.config["metrics"])
        env.rollout(100, load_policy(path))

    Run it under ``set_exploration_type(ExplorationType.DETERMINISTIC)`` (it has no exploration).
    """
    return build_actor(load_agent(path))
