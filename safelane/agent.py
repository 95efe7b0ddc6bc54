"""The Double-DQN agent, built from TorchRL's components by small ``make_*`` functions.

The Q-network is the one module that varies (``conf/agent/network/``: its ``_target_`` names a
class of :data:`safelane.registry.NETWORKS`, built with plain arguments); the actor, exploration, loss, target updates and optimizer are TorchRL's.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
from tensordict.nn import TensorDictSequential
from torchrl.data import TensorSpec
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate, TargetNetUpdater

from safelane.registry import NETWORKS
from safelane.transforms.keys import OBSERVATION

#: ``agent.target_update``: Polyak averaging every update, or a copy every ``hard_update_interval``.
TARGET_UPDATERS: dict[str, Callable[[Mapping[str, Any], DQNLoss], TargetNetUpdater]] = {
    "soft": lambda cfg, loss: SoftUpdate(loss, tau=float(cfg["tau"])),
    "hard": lambda cfg, loss: HardUpdate(
        loss, value_network_update_interval=int(cfg["hard_update_interval"])
    ),
}
#: The key each target updater reads, and its range: (key, ok, allowed, integer).
TARGET_UPDATER_SETTINGS = {
    "soft": ("tau", lambda v: 0 < v <= 1, "in (0, 1]", False),
    "hard": ("hard_update_interval", lambda v: v >= 1, ">= 1", True),
}
LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")  # DQNLoss's loss_function


def make_q_network(
    network_cfg: Mapping[str, Any], observation_shape: Sequence[int], num_actions: int
) -> torch.nn.Module:
    """The ``agent.network`` config's registered class (``_target_``), for this observation and
    action count; a ``ValueError`` names the bad key (an unregistered class, a nested
    ``_target_``, the network's own argument checks)."""
    return NETWORKS.build(
        network_cfg, observation_shape=tuple(observation_shape), num_actions=int(num_actions)
    )


def make_actor(
    agent_cfg: Mapping[str, Any],
    observation_shape: Sequence[int],
    action_spec: TensorSpec,
    action_mask_key: str | None = None,
) -> QValueActor:
    """Greedy Q-value actor: writes ``action_value``, ``chosen_action_value`` and ``action``
    (the best action the mask allows, when a shield writes ``action_mask_key``)."""
    network = make_q_network(agent_cfg["network"], observation_shape, action_spec.shape[-1])
    return QValueActor(
        network, in_keys=[OBSERVATION], spec=action_spec, action_mask_key=action_mask_key
    )


def make_exploration(
    agent_cfg: Mapping[str, Any],
    actor,
    action_spec: TensorSpec,
    action_mask_key: str | None = None,
):
    """Epsilon-greedy on top of the actor, epsilon decaying linearly per collected frame."""
    egreedy = EGreedyModule(
        action_spec,
        eps_init=float(agent_cfg["eps_start"]),
        eps_end=float(agent_cfg["eps_end"]),
        annealing_num_steps=int(agent_cfg["eps_decay_frames"]),
        action_mask_key=action_mask_key,
    )
    return TensorDictSequential(actor, egreedy), egreedy


def make_loss(agent_cfg: Mapping[str, Any], actor, action_spec: TensorSpec) -> DQNLoss:
    """``DQNLoss`` with double-DQN targets (online argmax, target-network value)."""
    loss = DQNLoss(
        actor,
        loss_function=agent_cfg["loss_function"],
        delay_value=True,
        double_dqn=bool(agent_cfg["double_dqn"]),
        action_space=action_spec,
    )
    loss.make_value_estimator(gamma=float(agent_cfg["gamma"]))
    return loss


def make_target_updater(agent_cfg: Mapping[str, Any], loss: DQNLoss) -> TargetNetUpdater:
    """``SoftUpdate(tau)`` or ``HardUpdate(interval)``, as ``agent.target_update`` says."""
    return TARGET_UPDATERS[agent_cfg["target_update"]](agent_cfg, loss)


def make_optimizer(agent_cfg: Mapping[str, Any], loss: DQNLoss) -> torch.optim.Optimizer:
    return torch.optim.Adam(loss.parameters(), lr=float(agent_cfg["lr"]))
