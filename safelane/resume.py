"""Everything a run needs to continue after a kill exactly as if it had not stopped, in one place.

The resume state (the simulator mid-episode, the collector's current step, RNG states, optimizer,
schedules, counters) needs pickle, so it lives in ``resume_<F>.pt`` beside the safe agent file
(:mod:`safelane.checkpoint`) and is read only from the run's own ``checkpoints/`` folder.
"""

from __future__ import annotations

import pickle
import random
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from safelane.checkpoint import CheckpointError, CheckpointManager, load_agent
from safelane.env import apply_action_mask
from safelane.torchrl_access import collector_step, gym_envs, set_gym_envs

#: Keys that may differ between a run and its resumption.
RESUME_FREE_KEYS = ("resume", "progress_bar")


class ResumeError(RuntimeError):
    """The run directory's checkpoint cannot be resumed with this config."""


def config_differences(saved: Mapping, current: Mapping, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two resolved configs."""
    out = []
    for key in sorted(set(saved) | set(current)):
        name = f"{prefix}{key}"
        if name in RESUME_FREE_KEYS:
            continue
        a, b = saved.get(key), current.get(key)
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += config_differences(a, b, prefix=f"{name}.")
        elif a != b:
            out.append(f"{name}: {a!r} -> {b!r}")
    return out


def checkpoint_to_resume(run_dir: Path, config: Mapping[str, Any], resume: bool) -> Path | None:
    """The checkpoint a run in ``run_dir`` continues from (None: a fresh run), or
    :class:`ResumeError` when it must not: ``resume=false``, or a config that differs from the
    checkpoint's. Called before Hydra writes into the run dir, and again by the trainer."""
    latest = CheckpointManager(Path(run_dir) / "checkpoints").latest()
    if latest is None:
        return None
    if not resume:
        raise ResumeError(
            f"{run_dir} already holds checkpoints; pass resume=true to continue it or use a new run directory"
        )
    changed = config_differences(load_agent(latest).config, config)
    if changed:
        raise ResumeError(f"cannot resume {latest}: the config differs ({'; '.join(changed[:3])})")
    return latest


# -- RNG -------------------------------------------------------------------------------------------
def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def rng_states() -> dict:
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }


def set_rng_states(states: Mapping) -> None:
    torch.set_rng_state(states["torch"])
    np.random.set_state(states["numpy"])
    random.setstate(states["python"])


# -- the state of a run ----------------------------------------------------------------------------
@dataclass
class Counters:
    frames: int = 0
    episodes: int = 0
    updates: int = 0


def capture(parts, counters: Counters, collector) -> tuple[dict, dict]:
    """(agent file entries, resume state) of a run now; ``parts`` is the trainer's components."""
    agent = {
        "config": parts.config,
        "observation_shape": list(parts.observation_shape),
        "num_actions": int(parts.env.action_spec.shape[-1]),
        "actor": parts.actor.state_dict(),
        "loss_module": parts.loss_module.state_dict(),  # online and target networks
    }
    beta = parts.beta_schedule
    resume_state = {
        "optimizer": parts.optimizer.state_dict(),
        "egreedy": parts.egreedy.state_dict(),
        "target_updater_counter": getattr(parts.target_updater, "counter", None),
        "beta_schedule": beta.state_dict() if beta else None,
        "beta": float(parts.replay_buffer.sampler.beta) if beta else None,
        "counters": vars(counters).copy(),
        "rng": rng_states(),
        # one per env of env.num_envs; none once the collector has closed them (the run's end)
        "simulators": None if parts.env.is_closed else pickle.dumps(gym_envs(parts.env)),
        "collector_step": collector_step(collector).clone(),
    }
    return agent, resume_state


def _load_resume_state(checkpoints: CheckpointManager, frames: int) -> dict:
    """The pickled resume state, only from the run's own ``checkpoints/`` folder."""
    path = checkpoints.resume_path(frames)
    folder = checkpoints.directory.resolve()
    if path.is_symlink() or path.resolve().parent != folder:
        raise CheckpointError(f"resume state {path} is not a file of the run's own {folder}")
    if not path.is_file():
        raise CheckpointError(f"resume state {path} is missing")
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as error:
        raise CheckpointError(
            f"resume state {path} is corrupt or truncated ({type(error).__name__})"
        ) from None


def restore(parts, checkpoints: CheckpointManager, latest: Path) -> tuple[Counters, dict]:
    """Loads the networks, optimizer, schedules, replay buffer and counters of ``latest`` into
    ``parts``; returns the counters and the resume state (the rest is for
    :func:`restore_collector`, once the collector exists)."""
    agent = load_agent(latest)
    state = _load_resume_state(checkpoints, agent.frames)
    parts.actor.load_state_dict(agent.actor)
    parts.loss_module.load_state_dict(agent.loss_module)
    parts.optimizer.load_state_dict(state["optimizer"])
    parts.egreedy.load_state_dict(state["egreedy"])
    if hasattr(parts.target_updater, "counter"):
        parts.target_updater.counter = state["target_updater_counter"]
    counters = Counters(**state["counters"])
    try:
        parts.replay_buffer.loads(checkpoints.replay_path(counters.frames))
    except Exception as error:  # missing or damaged replay_<frames>/ directory
        raise CheckpointError(
            f"replay buffer {checkpoints.replay_path(counters.frames)} of {latest} cannot be "
            f"loaded ({type(error).__name__})"
        ) from None
    if parts.beta_schedule is not None:
        parts.beta_schedule.load_state_dict(state["beta_schedule"])
        parts.replay_buffer.sampler.beta = state["beta"]
    return counters, state


def restore_collector(parts, collector, state: Mapping) -> None:
    """The simulator mid-episode, the collector's current step (transform state included) and
    the RNG states: the collector continues where the checkpoint was taken."""
    if state["simulators"] is None:
        raise ResumeError("the checkpoint is a finished run's last one: there is nothing to resume")
    set_gym_envs(parts.env, pickle.loads(state["simulators"]))
    collector_step(collector).update(state["collector_step"])
    apply_action_mask(parts.env, collector_step(collector))  # a shield's mask: the restored one
    set_rng_states(state["rng"])
