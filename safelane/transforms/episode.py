"""Per-episode statistics accumulated in the TensorDict, for training logs and evaluation."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from safelane.transforms import keys
from safelane.transforms._common import check_number, keep_where_not_reset
from safelane.transforms.keys import (
    EPISODE_DISTANCE,
    EPISODE_LENGTH,
    EPISODE_MIN_TTC,
    REWARD_TERM_KEYS,
    episode_headway_below,
    episode_sum,
    episode_ttc_below,
)

DEFAULT_SUM_KEYS = (
    keys.REWARD,
    keys.ENV_REWARD,
    *REWARD_TERM_KEYS,
    keys.LANE_CHANGE,
    keys.CRASHED,
)


class EpisodeStatistics(Transform):
    """Accumulates, from the reset to the current step, per-episode statistics of an env's steps.

    Like :class:`~torchrl.envs.transforms.RewardSum`, but for any key (RewardSum only sums keys of
    the reward spec), and for the safety counts evaluation needs. Writes, each ``(*batch, 1)``:

    - ``episode_<key>``: the sum of ``key`` over the episode's steps, for each of ``sum_keys``
      (``episode_reward`` is the shaped return, ``episode_env_reward`` highway-env's own return,
      ``episode_lane_change`` the lane changes, ``episode_crashed`` the collisions);
    - ``episode_length``: steps; ``episode_distance``: metres driven (ego speed x ``step_duration``);
    - ``episode_ttc_below_<T>s`` / ``episode_headway_below_<T>s``: steps whose time-to-collision /
      time headway is below each threshold ``T`` (s);
    - ``episode_min_ttc``: the smallest time-to-collision seen, from the reset on.

    The counts use :class:`~safelane.transforms.SafetyFeatures`' keys, which come from the
    observation, not from any reward, so they measure every agent the same way.

    Examples:
        Inside an env it runs step by step; on a trajectory (what ``env.rollout()`` returns) it
        computes the same statistics (:meth:`forward`):

        >>> import torch
        >>> from tensordict import TensorDict
        >>> stats = EpisodeStatistics(
        ...     sum_keys=("reward",), ttc_thresholds=(2.0,), headway_thresholds=(), step_duration=1.0
        ... )
        >>> def column(*values):
        ...     return torch.tensor(values).unsqueeze(-1)
        >>> step = TensorDict(
        ...     reward=column(1.0, 2.0, 0.5), time_to_collision=column(3.0, 1.0, 4.0),
        ...     time_headway=column(3.0, 3.0, 3.0), ego_speed=column(20.0, 20.0, 20.0),
        ...     done=column(False, True, False), batch_size=[3])
        >>> trajectory = TensorDict(
        ...     next=step, time_to_collision=column(10.0, 3.0, 8.0), batch_size=[3], names=["time"])
        >>> out = stats(trajectory)["next"]
        >>> out["episode_reward"].flatten(), out["episode_ttc_below_2s"].flatten()
        (tensor([1.0000, 3.0000, 0.5000]), tensor([0., 1., 0.]))
        >>> out["episode_min_ttc"].flatten()  # the second episode starts from its reset's TTC, 8 s
        tensor([3., 1., 4.])
    """

    def __init__(
        self,
        sum_keys: Sequence[str] = DEFAULT_SUM_KEYS,
        *,
        ttc_thresholds: Sequence[float],
        headway_thresholds: Sequence[float],
        step_duration: float,
    ):
        self.sum_keys = list(sum_keys)
        self.ttc_thresholds = [
            check_number("ttc_thresholds", t, lambda v: v > 0, "> 0") for t in ttc_thresholds
        ]
        self.headway_thresholds = [
            check_number("headway_thresholds", t, lambda v: v > 0, "> 0")
            for t in headway_thresholds
        ]
        self.step_duration = check_number("step_duration", step_duration, lambda v: v > 0, "> 0")
        out_keys = [episode_sum(key) for key in self.sum_keys]
        out_keys += [EPISODE_LENGTH, EPISODE_DISTANCE, EPISODE_MIN_TTC]
        out_keys += [episode_ttc_below(t) for t in self.ttc_thresholds]
        out_keys += [episode_headway_below(t) for t in self.headway_thresholds]
        in_keys = [*self.sum_keys, keys.TIME_TO_COLLISION, keys.TIME_HEADWAY, keys.EGO_SPEED]
        super().__init__(in_keys=in_keys, out_keys=out_keys)

    def _increments(self, step: TensorDictBase) -> dict[str, torch.Tensor]:
        ttc, headway = step.get(keys.TIME_TO_COLLISION), step.get(keys.TIME_HEADWAY)
        increments = {episode_sum(key): step.get(key).float() for key in self.sum_keys}
        increments[EPISODE_LENGTH] = torch.ones_like(ttc)
        increments[EPISODE_DISTANCE] = step.get(keys.EGO_SPEED).float() * self.step_duration
        for t in self.ttc_thresholds:
            increments[episode_ttc_below(t)] = (ttc < t).float()
        for t in self.headway_thresholds:
            increments[episode_headway_below(t)] = (headway < t).float()
        return increments

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        for key, increment in self._increments(next_tensordict).items():
            previous = tensordict.get(key, None)
            next_tensordict.set(key, increment if previous is None else previous + increment)
        ttc = next_tensordict.get(keys.TIME_TO_COLLISION)
        previous_min = tensordict.get(EPISODE_MIN_TTC, ttc)
        next_tensordict.set(EPISODE_MIN_TTC, torch.minimum(previous_min, ttc))
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        ttc = tensordict_reset.get(keys.TIME_TO_COLLISION).float()
        for key in self.out_keys:
            fresh = ttc if key == EPISODE_MIN_TTC else torch.zeros_like(ttc)
            tensordict_reset.set(
                key, keep_where_not_reset(key, fresh, tensordict, tensordict_reset)
            )
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``transform(trajectory)`` outside an env: the statistics of a trajectory's steps.

        Episode sums need every earlier step of the episode, so this takes a trajectory: a
        TensorDict with a ``"time"`` dimension and ``"next"`` (what ``env.rollout()`` returns),
        whose first step starts an episode. The statistics restart after each ``("next",
        "done")`` step, and are written at every step under ``"next"`` and, as they stood before
        the step, at the root, as the env writes them. A single transition (a replay buffer's
        random sample) does not hold the earlier steps and is refused (``ValueError``).
        """
        step = tensordict.get(keys.NEXT, None)
        if keys.TIME not in tensordict.names or step is None:
            raise ValueError(
                "EpisodeStatistics sums over an episode's steps: transform(tensordict) needs a "
                "trajectory starting an episode (a 'time' dimension and 'next', as env.rollout() "
                "returns); single transitions do not hold the earlier steps"
            )
        dim = tensordict.names.index(keys.TIME)
        increments = {key: value.unbind(dim) for key, value in self._increments(step).items()}
        ttc_next = step.get(keys.TIME_TO_COLLISION).float().unbind(dim)
        ttc_root = tensordict.get(keys.TIME_TO_COLLISION).float().unbind(dim)
        done = step.get(keys.DONE).unbind(dim)
        sums = {key: torch.zeros_like(ttc_next[0]) for key in increments}
        min_ttc = ttc_root[0]
        before, after = {key: [] for key in self.out_keys}, {key: [] for key in self.out_keys}
        for t in range(len(done)):
            before[EPISODE_MIN_TTC].append(min_ttc)
            min_ttc = torch.minimum(min_ttc, ttc_next[t])
            after[EPISODE_MIN_TTC].append(min_ttc)
            for key in sums:
                before[key].append(sums[key])
                sums[key] = sums[key] + increments[key][t]
                after[key].append(sums[key])
            if t + 1 < len(done):  # an episode that ended restarts from the next step's reset
                ended = done[t].to(torch.bool)
                sums = {k: torch.where(ended, torch.zeros_like(v), v) for k, v in sums.items()}
                min_ttc = torch.where(ended, ttc_root[t + 1], min_ttc)
        for key in self.out_keys:
            tensordict.set(key, torch.stack(before[key], dim))
            step.set(key, torch.stack(after[key], dim))
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = (*observation_spec.shape, 1)
        for key in self.out_keys:
            observation_spec[key] = Unbounded(
                shape=shape, dtype=torch.float32, device=observation_spec.device
            )
        return observation_spec
