"""The only module that reaches into private TorchRL attributes (a test checks that no other does).

TorchRL has no public accessor for these; if a TorchRL release renames one, this module is the one
place to mend (the resume-after-SIGKILL test fails loudly first).
"""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.envs import ActionMask, EnvBase, SerialEnv


def gym_env(env: EnvBase):
    """The gymnasium env under a (transformed) TorchRL ``GymEnv``/``GymWrapper``."""
    base = env.base_env if hasattr(env, "base_env") else env
    return base._env


def set_gym_env(env: EnvBase, gym_env) -> None:
    """Swap the gymnasium env under a TorchRL env (a simulator restored mid-episode)."""
    base = env.base_env if hasattr(env, "base_env") else env
    base._env = gym_env


def gym_envs(env: EnvBase) -> list:
    """The gymnasium envs under a (transformed) TorchRL env: one, or each of a ``SerialEnv``'s."""
    base = env.base_env if hasattr(env, "base_env") else env
    return [gym_env(sub) for sub in base._envs] if isinstance(base, SerialEnv) else [base._env]


def serial_envs(env: SerialEnv) -> list[EnvBase]:
    """A ``SerialEnv``'s sub-envs (started), in batch order."""
    return list(env._envs)


def set_gym_envs(env: EnvBase, gym_envs_: list) -> None:
    """Swap the gymnasium envs under a TorchRL env (as :func:`gym_envs` lists them)."""
    base = env.base_env if hasattr(env, "base_env") else env
    subs = base._envs if isinstance(base, SerialEnv) else [base]
    if len(subs) != len(gym_envs_):
        raise ValueError(f"{len(gym_envs_)} simulators for {len(subs)} envs")
    for sub, simulator in zip(subs, gym_envs_, strict=True):
        set_gym_env(sub, simulator)


def collector_step(collector) -> TensorDictBase:
    """The collector's current step (the TensorDict it steps from; transform state included)."""
    return collector._carrier


def refresh_action_mask(transform: ActionMask, step: TensorDictBase) -> None:
    """Give the env's action spec the mask of ``step`` (a restored collector step), as
    ``ActionMask`` does after every step (its ``_call``: TorchRL has no public way)."""
    transform._call(step)
