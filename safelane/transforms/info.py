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
        for key, value in self.read_batch([info_dict]).items():
            tensordict.set(key, value.reshape(1))
        return tensordict

    @staticmethod
    def values(info_dict: dict) -> tuple[bool, float, bool]:
        """``(crashed, speed, on_road)`` of one info dict, as Python scalars."""
        rewards = info_dict.get("rewards", {})
        return (
            bool(info_dict.get("crashed", False)),
            float(info_dict.get("speed", 0.0)),
            bool(rewards.get("on_road_reward", 1.0) > 0),
        )

    @classmethod
    def read_batch(cls, info_dicts) -> dict[str, torch.Tensor]:
        """The entries of several envs' info dicts, one row each (shape ``(n, 1)``): what
        ``__call__`` writes for each, stacked (``HighwaySerialEnv`` reads its sub-envs at once)."""
        crashed, speed, on_road = zip(*map(cls.values, info_dicts), strict=True)
        return {
            CRASHED: torch.tensor(crashed).reshape(-1, 1),
            SPEED: torch.tensor(speed).reshape(-1, 1),
            ON_ROAD: torch.tensor(on_road).reshape(-1, 1),
        }

    @property
    def info_spec(self) -> Composite:
        return Composite(
            {
                CRASHED: Categorical(2, shape=(1,), dtype=torch.bool),
                SPEED: Unbounded(shape=(1,), dtype=torch.float32),
                ON_ROAD: Categorical(2, shape=(1,), dtype=torch.bool),
            }
        )
