"""Reads highway-env's info dict into the TensorDict, with specs."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite, Unbounded
from torchrl.envs.gym_like import BaseInfoDictReader

from safelane.transforms.keys import CRASHED, ON_ROAD, SPEED


class HighwayInfoReader(BaseInfoDictReader):
    """Writes highway-env's ``crashed``, ``speed`` and ``on_road`` info into the TensorDict.

    TorchRL's ``default_info_dict_reader`` fails on highway-env's plain Python ``bool``/``float``
    values, and a reader without an ``info_spec`` loses its keys in collectors; this one converts
    them to tensors shaped ``(1,)`` and declares their specs, so they survive collectors and
    replay buffers.

    Examples:
        >>> import gymnasium as gym
        >>> import highway_env  # noqa: F401
        >>> from torchrl.envs import GymWrapper
        >>> env = GymWrapper(gym.make("highway-fast-v0")).set_info_dict_reader(HighwayInfoReader())
        >>> sorted(k for k in env.reset().keys() if k in ("crashed", "speed", "on_road"))
        ['crashed', 'on_road', 'speed']
    """

    def __call__(self, info_dict: dict, tensordict: TensorDictBase) -> TensorDictBase:
        rewards = info_dict.get("rewards", {})
        tensordict.set(CRASHED, torch.tensor([bool(info_dict.get("crashed", False))]))
        tensordict.set(SPEED, torch.tensor([float(info_dict.get("speed", 0.0))]))
        on_road = bool(rewards.get("on_road_reward", 1.0) > 0)
        tensordict.set(ON_ROAD, torch.tensor([on_road]))
        return tensordict

    @property
    def info_spec(self) -> Composite:
        return Composite(
            {
                CRASHED: Categorical(2, shape=(1,), dtype=torch.bool),
                SPEED: Unbounded(shape=(1,), dtype=torch.float32),
                ON_ROAD: Categorical(2, shape=(1,), dtype=torch.bool),
            }
        )
