"""Greedy episodes: the rollouts of in-training evaluation and of ``evaluate.py``."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

from safelane.torchrl_access import sub_envs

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


def greedy_episodes(
    env: EnvBase, policy, seeds: list[int], max_steps: int = MAX_STEPS
) -> list[TensorDictBase]:
    """:func:`greedy_episode` of every seed: the last step of each episode, the same as
    :func:`greedy_episode` gives. On a batched env (``make_env(..., num_envs=N)``, whose roads
    step as one array program) they run N at a time, for a multiple of N seeds: each sub-env is
    seeded as :func:`greedy_episode` seeds its env, and an env whose episode ended is not stepped
    again (TorchRL's partial steps). An unbatched env runs them one after the other.
    """
    subs = sub_envs(env)
    n = len(subs)
    if n == 1:
        return [greedy_episode(env, policy, seed, max_steps) for seed in seeds]
    if len(seeds) % n:
        raise ValueError(f"{len(seeds)} seeds for a batch of {n} envs: not a multiple")
    lasts = []
    for start in range(0, len(seeds), n):
        for sub, seed in zip(subs, seeds[start : start + n], strict=True):
            sub.set_seed(int(seed))
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            rollout = env.rollout(
                int(max_steps), policy, break_when_any_done=False, break_when_all_done=True
            )
        lasts.extend(rollout["next"][:, -1].unbind(0))
    return lasts
