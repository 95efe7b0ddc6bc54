"""Small helpers shared by SafeLane's transforms."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase


def reset_mask(
    tensordict: TensorDictBase | None, tensordict_reset: TensorDictBase, like: torch.Tensor
) -> torch.Tensor:
    """Which envs of a batch are being reset, shaped like ``like`` (``(*batch, 1)``).

    A batched env (``ParallelEnv``) resets only the envs whose ``"_reset"`` entry is set; the
    others keep their state, exactly as :class:`~torchrl.envs.transforms.StepCounter` does.
    """
    reset = None if tensordict is None else tensordict.get("_reset", None)
    if reset is None:
        return torch.ones_like(like, dtype=torch.bool)
    return reset.reshape(like.shape).to(like.device)


def keep_where_not_reset(
    key: str,
    fresh: torch.Tensor,
    tensordict: TensorDictBase | None,
    tensordict_reset: TensorDictBase,
) -> torch.Tensor:
    """``fresh`` for the envs being reset; the previous value of ``key`` for the others."""
    previous = None if tensordict is None else tensordict.get(key, None)
    if previous is None:
        return fresh
    mask = reset_mask(tensordict, tensordict_reset, fresh)
    return torch.where(mask, fresh, previous.to(fresh.dtype).reshape(fresh.shape))


def check_flag(name: str, value) -> bool:
    """``value`` if it is a bool, or ``ValueError("<name>=<value> is not true or false")``: a
    ``1`` or a ``"yes"`` is refused rather than read as true."""
    if not isinstance(value, bool):
        raise ValueError(f"{name}={value!r} is not a boolean: must be true or false")
    return value


def check_number(name: str, value, ok, allowed: str, integer: bool = False) -> float | int:
    """``value`` as a float (``integer``: an int), or ``ValueError("<name>=<value> ... must be
    <allowed>")``: SafeLane's one number check. Each transform checks its own arguments with it,
    and the app's config checks (training, evaluation, agent files) report its messages."""
    kind = int if integer else (int, float)
    finite = isinstance(value, int) or (isinstance(value, float) and math.isfinite(value))
    if isinstance(value, bool) or not isinstance(value, kind) or not finite:
        raise ValueError(
            f"{name}={value!r} is not {'an integer' if integer else 'a number'}: must be {allowed}"
        )
    if not ok(value):
        raise ValueError(f"{name}={value!r} is out of range: must be {allowed}")
    return int(value) if integer else float(value)
