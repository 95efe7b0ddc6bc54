"""The Double-DQN agent, built from TorchRL's components by small ``make_*`` functions."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from tensordict.nn import TensorDictSequential
from torchrl.data import TensorSpec
from torchrl.modules import MLP, EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate, TargetNetUpdater

TARGET_UPDATES = ("soft", "hard")


def make_q_network(observation_size: int, num_actions: int, hidden_sizes) -> MLP:
    """The paper's MLP: hidden layers with ReLU (two of 256 by default), one Q-value per action."""
    return MLP(
        in_features=observation_size,
        out_features=num_actions,
        num_cells=[int(h) for h in hidden_sizes],
        activation_class=torch.nn.ReLU,
    )


def make_actor(agent_cfg: Mapping[str, Any], observation_size: int, action_spec: TensorSpec):
    """Greedy Q-value actor: writes ``action_value``, ``chosen_action_value`` and ``action``."""
    num_actions = action_spec.shape[-1]
    network = make_q_network(observation_size, num_actions, agent_cfg["hidden_sizes"])
    return QValueActor(network, in_keys=["observation"], spec=action_spec)


def make_exploration(agent_cfg: Mapping[str, Any], actor, action_spec: TensorSpec):
    """Epsilon-greedy on top of the actor, epsilon decaying linearly per collected frame."""
    egreedy = EGreedyModule(
        action_spec,
        eps_init=float(agent_cfg["eps_start"]),
        eps_end=float(agent_cfg["eps_end"]),
        annealing_num_steps=int(agent_cfg["eps_decay_frames"]),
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
    """``SoftUpdate(tau)`` (Polyak averaging every step) or ``HardUpdate(interval)``."""
    kind = agent_cfg["target_update"]
    if kind == "soft":
        return SoftUpdate(loss, tau=float(agent_cfg["tau"]))
    if kind == "hard":
        return HardUpdate(
            loss, value_network_update_interval=int(agent_cfg["hard_update_interval"])
        )
    raise ValueError(f"agent.target_update must be one of {list(TARGET_UPDATES)}, got {kind!r}")


def make_optimizer(agent_cfg: Mapping[str, Any], loss: DQNLoss) -> torch.optim.Optimizer:
    return torch.optim.Adam(loss.parameters(), lr=float(agent_cfg["lr"]))
