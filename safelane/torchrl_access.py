"""The only module that reaches into private TorchRL attributes (a test checks that no other does).

TorchRL has no public accessor for these; if a TorchRL release renames one, this module is the one
place to mend (the resume-after-SIGKILL test fails loudly first).
"""

from __future__ import annotations

from tensordict import TensorDictBase
from torchrl.data import TensorStorage
from torchrl.envs import ActionMask, EnvBase, SerialEnv, TransformedEnv

from safelane.sim import simulate_together


def _base(env: EnvBase) -> EnvBase:
    """The env under a ``TransformedEnv``, else ``env`` (by type: ``hasattr`` on a TorchRL env
    that lacks the attribute lists its whole ``dir()``, once per sub-env step: seen in cProfile)."""
    return env.base_env if isinstance(env, TransformedEnv) else env


def gym_env(env: EnvBase):
    """The gymnasium env under a (transformed) TorchRL ``GymEnv``/``GymWrapper``."""
    return _base(env)._env


def set_gym_env(env: EnvBase, gym_env) -> None:
    """Swap the gymnasium env under a TorchRL env (a simulator restored mid-episode)."""
    base = _base(env)
    base._env = gym_env


def gym_envs(env: EnvBase) -> list:
    """The gymnasium envs under a (transformed) TorchRL env: one, or each of a ``SerialEnv``'s."""
    base = _base(env)
    return [gym_env(sub) for sub in base._envs] if isinstance(base, SerialEnv) else [base._env]


def sub_envs(env: EnvBase) -> list[EnvBase]:
    """The envs a (transformed) ``SerialEnv`` batches, started, in batch order; ``[base]`` for
    an env that batches nothing."""
    base = _base(env)
    if not isinstance(base, SerialEnv):
        return [base]
    if base.is_closed:
        base.start()
    return list(base._envs)


def set_gym_envs(env: EnvBase, gym_envs_: list) -> None:
    """Swap the gymnasium envs under a TorchRL env (as :func:`gym_envs` lists them)."""
    base = _base(env)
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


def stored_steps(buffer) -> TensorDictBase:
    """The whole TensorDict a ``LazyTensorStorage``-backed buffer writes into (its capacity's rows,
    the first ``len(buffer)`` of them written): indexed by a sampler's indices it is what
    ``buffer.sample()`` returns less the sampler's info, without the slice of the written rows
    that ``TensorStorage.get`` takes first (whose length would change a compiled graph's guards
    at every write)."""
    return buffer.storage._storage


def samples_stored_rows(buffer) -> bool:
    """Whether ``buffer.sample()`` is the sampler's indices into :func:`stored_steps` and the
    sampler's info, nothing else: a ``TensorStorage`` of one dimension, no transform, no
    prefetch, no sample unit (what ``make_update_step``'s compiled path reproduces)."""
    return (
        isinstance(buffer.storage, TensorStorage)
        and buffer.storage.ndim == 1
        and len(buffer._transform) == 0
        and not buffer._prefetch
        and getattr(buffer, "_sample_unit", None) is None
    )


class HighwaySerialEnv(SerialEnv):
    """A ``SerialEnv`` of highway envs whose simulations run as one array program.

    Before the sub-envs step one by one (``SerialEnv._step``), the roads of the fast ones are
    stepped together (:func:`safelane.sim.fast.simulate_together`): each sub-env's step then only
    observes. Each road gives the same floats as alone, so the data are a plain ``SerialEnv``'s.

    Examples:
        >>> import functools
        >>> from hydra import compose, initialize_config_dir
        >>> from safelane.cli import CONF_DIR
        >>> from safelane.env import make_base_env
        >>> with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        ...     cfg = compose("config", overrides=["env=highway_fast"])
        >>> env = HighwaySerialEnv(2, functools.partial(make_base_env, dict(cfg.env)))
        >>> _ = env.set_seed(0)
        >>> env.rollout(3, break_when_any_done=False)["next", "reward"].shape
        torch.Size([2, 3, 1])
    """

    def _step(self, tensordict):
        if not self.is_closed:
            subs = self._envs
            stepping = tensordict.get("_step", None)
            rows = range(len(subs))
            if stepping is not None:
                rows = stepping.reshape(len(subs)).nonzero().flatten().tolist()
            actions = tensordict.get(self.action_key)
            simulate_together(
                [gym_env(subs[i]) for i in rows],
                [subs[i].read_action(actions[i]) for i in rows],
            )
        return super()._step(tensordict)
