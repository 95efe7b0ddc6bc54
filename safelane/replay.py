"""Replay buffers: TorchRL's prioritized (PER) or uniform buffer, chosen by ``conf/replay``."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torchrl.data import (
    LazyTensorStorage,
    TensorDictPrioritizedReplayBuffer,
    TensorDictReplayBuffer,
)
from torchrl.data.replay_buffers.scheduler import LinearScheduler

from safelane.registry import Registry

#: The buffer's priority key (TorchRL's ``priority_key``): SafeLane writes priorities by index
#: (:func:`write_priorities`), so no sample carries it.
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
REPLAY_BUFFERS = Registry(
    "replay", {"prioritized": make_prioritized_buffer, "uniform": make_uniform_buffer}
)

#: ``replay.store``: which keys of a collected step the buffer keeps. ``loss``: the ones the loss
#: reads (its ``in_keys``: observations, action, reward, done flags, the shield's masks), which
#: makes storing, sampling and checkpointing cheaper (a step carries ~90 keys: safety features,
#: reward terms, episode statistics); ``all``: every key, e.g. to re-score the stored steps with
#: another reward later (docs/transforms.md, "Using the transforms in your own TorchRL project").
REPLAY_STORE = ("loss", "all")


def stored_keys(replay_cfg: Mapping[str, Any], loss_module) -> list | None:
    """The keys to keep of each collected step, or None for all of them."""
    return None if replay_cfg["store"] == "all" else list(loss_module.in_keys)


def make_replay_buffer(replay_cfg: Mapping[str, Any], batch_size: int) -> TensorDictReplayBuffer:
    storage = LazyTensorStorage(int(replay_cfg["capacity"]))
    return REPLAY_BUFFERS.get(replay_cfg["kind"])(replay_cfg, storage, batch_size)


def make_beta_schedule(
    replay_cfg: Mapping[str, Any], buffer: TensorDictReplayBuffer, num_updates: int
) -> LinearScheduler | None:
    """Importance-sampling exponent beta, annealed linearly to ``beta_end`` over the updates."""
    if replay_cfg["kind"] != "prioritized":
        return None
    return LinearScheduler(
        buffer, param_name="beta", final_value=float(replay_cfg["beta_end"]), num_steps=num_updates
    )


def write_priorities(
    buffer: TensorDictReplayBuffer, index: torch.Tensor, squared_td_error: torch.Tensor
) -> None:
    """Give the sampled transitions ``index`` their new priority |delta| after an optimisation
    step (TorchRL's ``ReplayBuffer.update_priority``; nothing for a uniform buffer).

    ``DQNLoss`` writes the *squared* TD error (``td_error``); the sampler stores
    ``(priority + eps) ** alpha``, so passing ``td_error`` as is would make the effective
    exponent ``2 * alpha``. The square root restores PER's ``|delta| ** alpha``.
    """
    if not isinstance(buffer, TensorDictPrioritizedReplayBuffer):
        return
    buffer.update_priority(index, squared_td_error.detach().sqrt().reshape(index.shape))
