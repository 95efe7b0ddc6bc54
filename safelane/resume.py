"""Everything a run needs to continue after a kill exactly as if it had not stopped, in one place.

The resume state (the simulator mid-episode, the collector's current step, RNG states, optimizer,
schedules, counters) needs pickle, so it lives in ``resume_<F>.pt`` beside the safe agent file
(:mod:`safelane.checkpoint`) and is read only from the run's own ``checkpoints/`` folder. A
checkpoint is checked whole before anything of it is applied (:func:`load_resume_point`): each
entry's type, its replay files against the record the resume state holds
(:mod:`safelane.replay_files`), its simulators unpickled; what still does not fit the run when
applied (other shapes) is a one-line :class:`~safelane.checkpoint.CheckpointError` as well. A
damaged checkpoint is refused, naming the newest intact older one to fall back to by hand.
"""

from __future__ import annotations

import pickle
import random
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase

from safelane import replay_files
from safelane.checkpoint import AgentFile, CheckpointError, CheckpointManager, load_agent
from safelane.env import apply_action_mask
from safelane.torchrl_access import collector_step, gym_envs, set_gym_envs
from safelane.validation import ConfigError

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
    """The checkpoint a run in ``run_dir`` continues from (None: a fresh run), checked whole
    (:func:`load_resume_point`), or :class:`ResumeError` when it must not: ``resume=false``, or a
    config that differs from the checkpoint's. Called before Hydra writes into the run dir, and
    again by the trainer."""
    checkpoints = CheckpointManager(Path(run_dir) / "checkpoints")
    frames = checkpoints.frames()
    if not frames:
        return None
    latest = checkpoints.path(frames[-1])
    if not resume:
        raise ResumeError(
            f"{run_dir} already holds checkpoints; pass resume=true to continue it or use a new run directory"
        )
    # the safe agent file's config first: a run that must not resume unpickles nothing
    changed = config_differences(load_agent(latest).config, config)
    if changed:
        raise ResumeError(f"cannot resume {latest}: the config differs ({'; '.join(changed[:3])})")
    load_resume_point(checkpoints, frames[-1])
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


def _load_resume_state(checkpoints: CheckpointManager, frames: int) -> dict:
    """The pickled resume state, only from the run's own ``checkpoints/`` folder."""
    path = checkpoints.resume_path(frames)
    folder = checkpoints.directory.resolve()
    if checkpoints.directory.is_symlink():
        raise CheckpointError(f"{checkpoints.directory} is a link, not the run's own folder")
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


def _is_count(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


#: What each entry of a resume state must be (:class:`RunState` writes them, ``replay_files``
#: :meth:`CheckpointManager.save`), checked before any is applied.
_RESUME_ENTRIES = {
    "optimizer": lambda v: (
        isinstance(v, Mapping)
        and isinstance(v.get("state"), Mapping)
        and isinstance(v.get("param_groups"), list)
    ),
    "egreedy": lambda v: isinstance(v, Mapping),
    "target_updater_counter": lambda v: v is None or _is_count(v),
    "beta_schedule": lambda v: v is None or isinstance(v, Mapping),
    "beta": lambda v: v is None or isinstance(v, float),
    "counters": lambda v: (
        isinstance(v, Mapping)
        and set(v) == {"frames", "episodes", "updates"}
        and all(_is_count(n) for n in v.values())
    ),
    "rng": lambda v: (
        isinstance(v, Mapping)
        and isinstance(v.get("torch"), torch.Tensor)
        and isinstance(v.get("numpy"), tuple)
        and isinstance(v.get("python"), tuple)
    ),
    "simulators": lambda v: v is None or isinstance(v, bytes),
    "collector_step": lambda v: isinstance(v, TensorDictBase),
    "replay_files": replay_files.is_record,
}


@dataclass
class ResumePoint:
    """A checkpoint checked whole: its agent file, its resume state, the simulators unpickled
    (None: a finished run's last checkpoint), its replay files as recorded."""

    agent: AgentFile
    state: dict
    simulators: list | None


def _load_checkpoint(checkpoints: CheckpointManager, frames: int) -> ResumePoint:
    agent = load_agent(checkpoints.path(frames))
    path = checkpoints.resume_path(frames)
    if agent.frames != frames:
        raise CheckpointError(f"checkpoint {agent.path} holds frame {agent.frames}, not {frames}")
    state = _load_resume_state(checkpoints, frames)
    if not isinstance(state, Mapping):
        raise CheckpointError(f"resume state {path} is not a SafeLane resume state")
    if "replay_files" not in state and "optimizer" in state:
        raise CheckpointError(
            f"resume state {path} records no replay files (written before SafeLane checked "
            "them), so its replay buffer cannot be verified"
        )
    for entry, ok in _RESUME_ENTRIES.items():
        if entry not in state:
            raise CheckpointError(f"resume state {path}: the entry {entry!r} is missing")
        if not ok(state[entry]):
            raise CheckpointError(f"resume state {path}: the entry {entry!r} is malformed")
    if state["counters"]["frames"] != frames:
        raise CheckpointError(
            f"resume state {path} is of frame {state['counters']['frames']}, not {frames}"
        )
    try:
        replay_files.verify(
            checkpoints.replay_path(frames), checkpoints.directory, state["replay_files"]
        )
    except (replay_files.ReplayFilesError, OSError) as error:
        raise CheckpointError(str(error)) from None
    simulators = None
    if state["simulators"] is not None:
        try:  # the run's own file, from its own folder (checked above)
            simulators = pickle.loads(state["simulators"])
        except Exception as error:
            raise CheckpointError(
                f"resume state {path}: its simulators cannot be unpickled ({type(error).__name__})"
            ) from None
        if not (
            isinstance(simulators, list)
            and simulators
            and all(isinstance(s, gymnasium.Env) for s in simulators)
        ):
            raise CheckpointError(f"resume state {path}: its simulators are not gymnasium envs")
    return ResumePoint(agent=agent, state=dict(state), simulators=simulators)


def load_resume_point(checkpoints: CheckpointManager, frames: int) -> ResumePoint:
    """The checkpoint at ``frames``, checked whole before anything is applied; a damaged one is a
    one-line :class:`CheckpointError` that names the newest intact older checkpoint, if any."""
    if checkpoints.directory.is_symlink():  # then no checkpoint of it is the run's own
        raise CheckpointError(f"{checkpoints.directory} is a link, not the run's own folder")
    try:
        return _load_checkpoint(checkpoints, frames)
    except CheckpointError as error:
        raise CheckpointError(f"{error}; {_older_intact(checkpoints, frames)}") from None


def _older_intact(checkpoints: CheckpointManager, frames: int) -> str:
    """How to resume from the newest intact checkpoint older than ``frames``. Nothing is deleted
    or skipped automatically: which checkpoints to give up is the user's decision."""
    given_up = [f for f in checkpoints.frames() if f >= frames]
    for older in reversed([f for f in checkpoints.frames() if f < frames]):
        try:
            _load_checkpoint(checkpoints, older)
        except CheckpointError:
            given_up.insert(0, older)
            continue
        names = ", ".join(
            f"checkpoint_{f}.pt, resume_{f}.pt and replay_{f}/" for f in sorted(given_up)
        )
        return (
            f"checkpoint_{older} is intact: delete {names} in {checkpoints.directory} to resume "
            "from it"
        )
    return "no older checkpoint is intact: start afresh in a new run directory"


def _reason(error: Exception) -> str:
    text = str(error).strip()
    return f"{type(error).__name__}: {text.splitlines()[0]}" if text else type(error).__name__


def _load_optimizer(optimizer: torch.optim.Optimizer, saved: Mapping) -> None:
    """``load_state_dict`` takes state tensors of other shapes (the first step fails): checked."""
    optimizer.load_state_dict(saved)
    for group in optimizer.param_groups:
        for param in group["params"]:
            for name, value in optimizer.state.get(param, {}).items():
                if isinstance(value, torch.Tensor) and value.ndim and value.shape != param.shape:
                    raise ValueError(
                        f"its {name} has shape {list(value.shape)}, its parameter "
                        f"{list(param.shape)}"
                    )


def _fits_step(saved: TensorDictBase, current: TensorDictBase) -> bool:
    """Whether a saved collector step has every entry of the current one, of the same shape and
    dtype (it may hold more: the last action, which a fresh collector has not taken yet)."""
    keys = set(current.keys(True, True))
    return (
        saved.batch_size == current.batch_size
        and keys <= set(saved.keys(True, True))
        and all(
            saved.get(k).shape == current.get(k).shape
            and saved.get(k).dtype == current.get(k).dtype
            for k in keys
        )
    )


@dataclass
class Entry:
    """One part of a run's resumable state: how to read it now (``save``) and put it back
    (``load``); :data:`_RESUME_ENTRIES` says what a saved one must look like."""

    save: Callable[[], Any]
    load: Callable[[Any], None]


class RunState:
    """A run's state in one place, as a registry of named entries (TorchRL's ``Checkpoint``
    registry is the model): :meth:`save` writes the agent file, every entry and the replay
    buffer into a checkpoint; :meth:`load` reads a checked checkpoint back, entry by entry.

    The collector is built from the restored frame count, so its entries (the simulators
    mid-episode, its current step, the RNG states last) are put back by :meth:`load_collector`
    once it exists; :meth:`load` puts back the networks, optimizer, schedules, counters and the
    replay buffer.
    """

    def __init__(self, parts, counters: Counters, checkpoints: CheckpointManager):
        self.parts, self.counters, self.checkpoints = parts, counters, checkpoints
        beta, sampler = parts.beta_schedule, parts.replay_buffer.sampler
        updater = parts.target_updater
        self.entries = {  # applied in this order by load()
            "optimizer": Entry(
                parts.optimizer.state_dict, lambda s: _load_optimizer(parts.optimizer, s)
            ),
            "egreedy": Entry(parts.egreedy.state_dict, parts.egreedy.load_state_dict),
            "target_updater_counter": Entry(
                lambda: getattr(updater, "counter", None),
                lambda v: setattr(updater, "counter", v) if hasattr(updater, "counter") else None,
            ),
            "beta_schedule": Entry(
                lambda: beta.state_dict() if beta else None,
                lambda s: beta.load_state_dict(s) if beta else None,
            ),
            "beta": Entry(
                lambda: float(sampler.beta) if beta else None,
                lambda v: setattr(sampler, "beta", v) if beta else None,
            ),
            "counters": Entry(
                lambda: vars(counters).copy(),
                lambda v: [setattr(counters, k, n) for k, n in v.items()],
            ),
        }
        self.collector_entries: dict[str, Entry] = {}

    def track_collector(self, collector) -> None:
        """Its entries: the simulators (one per env of ``env.num_envs``; none once the collector
        has closed them, at the run's end), its current step, the RNG states."""
        env = self.parts.env
        self.collector_entries = {
            "simulators": Entry(
                lambda: None if env.is_closed else pickle.dumps(gym_envs(env)),
                lambda v: set_gym_envs(env, v),
            ),
            "collector_step": Entry(
                lambda: collector_step(collector).clone(),
                lambda v: collector_step(collector).update(v),
            ),
            "rng": Entry(rng_states, set_rng_states),
        }
        self.collector = collector

    def save(self, frames: int) -> Path:
        """The checkpoint at ``frames`` (:meth:`CheckpointManager.save`: atomic, agent file last)."""
        parts = self.parts
        agent = {
            "config": parts.config,
            "observation_shape": list(parts.observation_shape),
            "num_actions": int(parts.env.action_spec.shape[-1]),
            "actor": parts.actor.state_dict(),
            "loss_module": parts.loss_module.state_dict(),  # online and target networks
        }
        entries = {**self.entries, **self.collector_entries}
        resume_state = {name: entry.save() for name, entry in entries.items()}
        return self.checkpoints.save(agent, resume_state, frames, parts.replay_buffer)

    def load(self, latest: Path) -> ResumePoint:
        """Puts ``latest``'s networks, entries and replay buffer back into the run's components
        (the counters included); returns the checked checkpoint for :meth:`load_collector`.
        What does not fit this run is a one-line :class:`CheckpointError`."""
        checkpoints, parts = self.checkpoints, self.parts
        frames = int(latest.name.removeprefix("checkpoint_").removesuffix(".pt"))
        point = load_resume_point(checkpoints, frames)
        part = "networks"
        try:
            parts.actor.load_state_dict(point.agent.actor)
            parts.loss_module.load_state_dict(point.agent.loss_module)
            for name, entry in self.entries.items():
                part = "optimizer state" if name == "optimizer" else f"{name} state"
                entry.load(point.state[name])
            part = f"replay buffer {checkpoints.replay_path(frames)}"
            parts.replay_buffer.loads(checkpoints.replay_path(frames))  # its files checked above
        except Exception as error:
            raise CheckpointError(
                f"checkpoint {latest}: its {part} does not fit this run ({_reason(error)}); "
                f"{_older_intact(checkpoints, frames)}"
            ) from None
        return point

    def load_collector(self, point: ResumePoint) -> None:
        """The simulator mid-episode, the collector's current step (transform state included) and
        the RNG states: the collector continues where the checkpoint was taken."""
        if point.simulators is None:
            raise ResumeError(
                "the checkpoint is a finished run's last one: there is nothing to resume"
            )
        state, path = point.state, point.agent.path
        if not _fits_step(state["collector_step"], collector_step(self.collector)):
            raise CheckpointError(
                f"checkpoint {path}: its collector step does not fit this run's env"
            )
        try:
            self.collector_entries["simulators"].load(point.simulators)
            self.collector_entries["collector_step"].load(state["collector_step"])
            # a shield's mask: the restored one
            apply_action_mask(self.parts.env, collector_step(self.collector))
            self.collector_entries["rng"].load(state["rng"])
        except Exception as error:
            raise CheckpointError(
                f"checkpoint {path}: its simulators or RNG states do not fit this run "
                f"({_reason(error)})"
            ) from None


def check_train_jobs(jobs: list) -> None:
    """Checks the jobs of one command line together, before Hydra writes anything
    (``jobs``: ``(config, run_dir or None)`` pairs, None for a fresh timestamped directory):

    - two jobs of a sweep must not share a run directory;
    - a job whose run directory already holds checkpoints must be resumable with its config
      (else Hydra would overwrite that directory's ``.hydra/`` before the trainer refused).
    """
    seen: dict[str, int] = {}
    for i, (cfg, run_dir) in enumerate(jobs):
        if run_dir is None:
            continue
        if str(run_dir) in seen:
            raise ConfigError(
                f"sweep jobs {seen[str(run_dir)]} and {i} would share the run directory "
                f"{run_dir}: sweep experiment and seed, or give "
                "'hydra.sweep.subdir=${hydra.job.num}'"
            )
        seen[str(run_dir)] = i
        try:
            checkpoint_to_resume(run_dir, OmegaConf.to_container(cfg, resolve=True), cfg.resume)
        except RuntimeError as error:  # ResumeError, CheckpointError
            raise ConfigError(str(error)) from None
