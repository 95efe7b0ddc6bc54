"""The Double-DQN agent, built from TorchRL's components by small ``make_*`` functions.

The Q-network is the one module that varies (``conf/agent/network/``: its ``kind`` names a class
of :data:`safelane.registry.NETWORKS`, built with plain arguments); the actor, exploration, loss,
target updates and optimizer are TorchRL's.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from tensordict.nn import TensorDictSequential
from torchrl.data import TensorSpec
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate, TargetNetUpdater

from safelane.registry import NETWORKS, Registry
from safelane.transforms._common import check_number
from safelane.transforms.keys import OBSERVATION


def soft_update(loss: DQNLoss | None, tau: float) -> SoftUpdate | None:
    """Polyak averaging of the target network every update: ``target += tau (online - target)``.
    ``loss=None`` checks the settings only (the config check, before anything is built)."""
    tau = check_number("tau", tau, lambda v: 0 < v <= 1, "in (0, 1]")
    return None if loss is None else SoftUpdate(loss, tau=tau)


def hard_update(loss: DQNLoss | None, interval: int) -> HardUpdate | None:
    """A copy of the online network every ``interval`` updates (``loss=None``: a check only)."""
    interval = check_number("interval", interval, lambda v: v >= 1, ">= 1", integer=True)
    return None if loss is None else HardUpdate(loss, value_network_update_interval=interval)


#: ``agent.target_updater.kind`` (``conf/agent/target_updater/``): TorchRL's target updaters.
TARGET_UPDATERS = Registry("agent.target_updater", {"soft": soft_update, "hard": hard_update})
LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")  # DQNLoss's loss_function


def make_q_network(
    network_cfg: Mapping[str, Any], observation_shape: Sequence[int], num_actions: int
) -> torch.nn.Module:
    """The ``agent.network`` config's registered class (``kind``), for this observation and
    action count; a ``ValueError`` names the bad key (an unregistered class, a nested mapping
    with Hydra keys, the network's own argument checks)."""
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
    """``SoftUpdate(tau)`` or ``HardUpdate(interval)``, as ``agent.target_updater`` says."""
    return TARGET_UPDATERS.build(agent_cfg["target_updater"], loss=loss)


def make_optimizer(agent_cfg: Mapping[str, Any], loss: DQNLoss) -> torch.optim.Optimizer:
    """Adam, as PyTorch's fused kernel: the same update rule as its default per-parameter loop,
    in one call for all parameters (an optimizer step ~0.75 -> 0.30 ms for the paper's MLP, one
    CPU thread: ``benchmarks/profile_train.py --only update``, call by call). A resumed run keeps the
    implementation its saved optimizer state names."""
    return torch.optim.Adam(loss.parameters(), lr=float(agent_cfg["lr"]), fused=True)
