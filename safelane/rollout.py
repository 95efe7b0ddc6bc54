"""One greedy episode: the single rollout used by in-training evaluation and by ``evaluate.py``."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

MAX_STEPS = 10_000  # a safety cap: highway-env truncates at its duration long before


def greedy_episode(env: EnvBase, policy, seed: int, max_steps: int = MAX_STEPS) -> TensorDictBase:
    """Runs one episode from ``env.set_seed(seed)`` with exploration off; returns its last step
    (``rollout["next"][-1]``, which holds the episode's statistics).

    An episode is a pure function of the policy's weights and the seed: the same at every call,
    and after a resume.
    """
    env.set_seed(int(seed))
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        rollout = env.rollout(int(max_steps), policy, break_when_any_done=True)
    return rollout["next"][-1]
