"""Replay buffers: TorchRL's prioritized (PER) or uniform buffer, chosen by ``conf/replay``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from tensordict import TensorDictBase
from torchrl.data import (
    LazyTensorStorage,
    TensorDictPrioritizedReplayBuffer,
    TensorDictReplayBuffer,
)
from torchrl.data.replay_buffers.scheduler import LinearScheduler

#: Where the replay priority |TD error| is written before the buffer's priorities are updated.
PRIORITY_KEY = "td_error_abs"


def make_prioritized_buffer(replay_cfg: Mapping[str, Any], storage, batch_size: int):
    return TensorDictPrioritizedReplayBuffer(
        alpha=float(replay_cfg["alpha"]),
        beta=float(replay_cfg["beta_start"]),
        eps=float(replay_cfg["priority_eps"]),
        storage=storage,
        batch_size=batch_size,
        priority_key=PRIORITY_KEY,
    )


def make_uniform_buffer(replay_cfg: Mapping[str, Any], storage, batch_size: int):
    return TensorDictReplayBuffer(storage=storage, batch_size=batch_size)


#: ``replay.kind``: prioritized experience replay (PER) or uniform sampling.
REPLAY_BUFFERS = {"prioritized": make_prioritized_buffer, "uniform": make_uniform_buffer}


def make_replay_buffer(replay_cfg: Mapping[str, Any], batch_size: int) -> TensorDictReplayBuffer:
    storage = LazyTensorStorage(int(replay_cfg["capacity"]))
    return REPLAY_BUFFERS[replay_cfg["kind"]](replay_cfg, storage, batch_size)


def make_beta_schedule(
    replay_cfg: Mapping[str, Any], buffer: TensorDictReplayBuffer, num_updates: int
) -> LinearScheduler | None:
    """Importance-sampling exponent beta, annealed linearly to ``beta_end`` over the updates."""
    if replay_cfg["kind"] != "prioritized":
        return None
    return LinearScheduler(
        buffer, param_name="beta", final_value=float(replay_cfg["beta_end"]), num_steps=num_updates
    )


def update_priorities(buffer: TensorDictReplayBuffer, sample: TensorDictBase) -> None:
    """Give the sampled transitions their new priority |delta| after an optimisation step.

    ``DQNLoss`` writes the *squared* TD error (``td_error``); the sampler stores
    ``(priority + eps) ** alpha``, so passing ``td_error`` as is would make the effective
    exponent ``2 * alpha``. The square root restores PER's ``|delta| ** alpha``.
    """
    if not isinstance(buffer, TensorDictPrioritizedReplayBuffer):
        return
    sample.set(PRIORITY_KEY, sample.get("td_error").sqrt())
    buffer.update_tensordict_priority(sample)
