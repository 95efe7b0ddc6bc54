"""The only module that reaches into private TorchRL attributes (a test checks that no other does).

TorchRL has no public accessor for these; if a TorchRL release renames one, this module is the one
place to mend (the resume-after-SIGKILL test fails loudly first).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorStorage
from torchrl.envs import ActionMask, EnvBase, GymWrapper, SerialEnv, TransformedEnv

from safelane.sim import simulate_together
from safelane.transforms.info import HighwayInfoReader

#: the entries a highway env's step writes besides its info reader's (``GymLikeEnv._step``)
OBSERVATION, REWARD = "observation", "reward"
DONE_KEYS = ("done", "terminated", "truncated")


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

    Before the sub-envs step, the roads of the fast ones are stepped together
    (:func:`safelane.sim.fast.simulate_together`): each sub-env's step then only observes. Each
    road gives the same floats as alone, so the data are a plain ``SerialEnv``'s. When every
    sub-env is a plain ``GymWrapper`` with SafeLane's info reader (``make_base_env``'s), their
    steps are also read as one batch (:meth:`_read_together`: one tensor per key instead of one
    TensorDict per sub-env, which cost ~10 % of a batched step in TorchRL's per-env plumbing);
    otherwise ``SerialEnv._step`` reads them one by one.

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
        if self.is_closed:  # SerialEnv._step starts the sub-envs, then steps them one by one
            return super()._step(tensordict)
        subs = self._envs
        stepping = tensordict.get("_step", None)
        partial = stepping is not None and not stepping.all()
        workers = self._step_worker_mask(stepping) if partial else None
        rows = workers.nonzero().flatten().tolist() if partial else list(range(len(subs)))
        actions = tensordict.get(self.action_key)
        envs = [gym_env(subs[i]) for i in rows]
        moves = [subs[i].read_action(actions[i]) for i in rows]
        simulate_together(envs, moves)
        if not rows or not self._reads_together():
            return super()._step(tensordict)
        out = self._read_together([env.step(move) for env, move in zip(envs, moves, strict=True)])
        if not partial:
            return out
        # as SerialEnv._step's partial step: the rows not stepped keep a copy of their input's
        # entries (zeros where it has none), the stepped ones get their step's
        result = out.new_zeros(tensordict.shape)
        result.update(tensordict.select(*result.keys(True, True), strict=False).clone())
        result[workers] = out
        return result

    def _reads_together(self) -> bool:
        """Whether every sub-env's step is a plain ``GymWrapper`` step read by
        :class:`~safelane.transforms.HighwayInfoReader` alone, on this env's device, with
        exactly the keys :meth:`_read_together` writes (decided once: the sub-envs are fixed)."""
        known = self.__dict__.get("_sl_reads_together")
        if known is None:
            keys = {OBSERVATION, REWARD, *DONE_KEYS, *HighwayInfoReader().info_spec.keys()}
            known = (
                not self._non_tensor_keys
                and set(self._selected_step_keys) == keys
                and all(
                    type(sub) is GymWrapper
                    and sub.wrapper_frame_skip == 1
                    and sub.device == self.device
                    and list(map(type, sub.info_dict_reader)) == [HighwayInfoReader]
                    and set(sub.observation_spec.keys())
                    - set(sub.info_dict_reader[0].info_spec.keys())
                    == {OBSERVATION}
                    for sub in self._envs
                )
            )
            self.__dict__["_sl_reads_together"] = known
        return known

    def _read_together(self, results) -> TensorDictBase:
        """What ``GymLikeEnv._step`` makes of each ``gym_env.step`` result (the observation and
        the reward in their specs' dtypes, the done flags, the info reader's entries), for all
        of them at once: one row per result, in order."""
        observations, rewards, terminated, truncated, infos = zip(*results, strict=True)
        n = len(results)
        sub = self._envs[0]
        terminated = torch.tensor(terminated, dtype=torch.bool).reshape(n, 1)
        truncated = torch.tensor(truncated, dtype=torch.bool).reshape(n, 1)
        values = {
            OBSERVATION: torch.as_tensor(
                np.stack(observations), dtype=sub.observation_spec[OBSERVATION].dtype
            ),
            REWARD: torch.tensor(rewards, dtype=sub.reward_spec.dtype).reshape(n, 1),
            "done": terminated | truncated,
            "terminated": terminated,
            "truncated": truncated,
            **HighwayInfoReader.read_batch(infos),
        }
        return TensorDict._new_unsafe(values, batch_size=torch.Size([n]), device=self.device)
