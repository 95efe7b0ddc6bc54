"""The only module that reaches into private TorchRL attributes (a test checks that no other does).

TorchRL has no public accessor for these; if a TorchRL release renames one, this module is the one
place to mend (the resume-after-SIGKILL test fails loudly first).
"""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.envs import EnvBase


def gym_env(env: EnvBase):
    """The gymnasium env under a (transformed) TorchRL ``GymEnv``/``GymWrapper``."""
    base = env.base_env if hasattr(env, "base_env") else env
    return base._env


def set_gym_env(env: EnvBase, gym_env) -> None:
    """Swap the gymnasium env under a TorchRL env (a simulator restored mid-episode)."""
    base = env.base_env if hasattr(env, "base_env") else env
    base._env = gym_env


def collector_step(collector) -> TensorDictBase:
    """The collector's current step (the TensorDict it steps from; transform state included)."""
    return collector._carrier
