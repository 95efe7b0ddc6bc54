"""Checkpoints: a safe agent file, and resume state that only the run itself reads.

A checkpoint at ``F`` frames is three entries of the run's ``checkpoints/`` folder:

- ``checkpoint_<F>.pt``, **the agent**: the config that builds it, its observation shape and action
  count, the Q-network and target-network weights, a format version. Tensors and plain Python
  values only, loaded with ``torch.load(weights_only=True)``: sharing it or evaluating someone
  else's runs no code. :func:`load_agent` checks every entry before anything uses it.
- ``resume_<F>.pt``, **the resume state** that needs pickle (the simulator mid-episode, the
  collector's current step, RNG and optimizer states, schedules, counters): read only by
  :mod:`safelane.resume`, only from the run's own directory.
- ``replay_<F>/``: the replay buffer and its priorities (TorchRL's ``dumps``); the resume state
  records its files' sizes and hashes (:mod:`safelane.replay_files`).

Each is written under a temporary name and renamed, the agent file last, so a checkpoint exists only
once it is complete, and a kill at any moment leaves the previous one intact; a failed write (a full
disk) removes what it wrote and is a one-line :class:`CheckpointWriteError`.
"""

from __future__ import annotations

import errno
import io
import os
import pickle
import re
import reprlib
import shutil
import zipfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torchrl.data import PrioritizedSampler

from safelane import replay_files
from safelane.env import num_actions
from safelane.transforms import KINEMATICS_FEATURES
from safelane.transforms._common import check_number
from safelane.validation import ConfigError, check_loaded_bounds, validate_agent_config

FORMAT = "safelane-agent"
FORMAT_VERSION = 3  # 1: SafeLane 0.1's single pickled file; 2: components named by _target_
_NAME = re.compile(r"^checkpoint_(\d+)\.pt$")
CONVERT_HINT = "python -m safelane.convert_checkpoint"
#: An agent file is ~0.6 MB (the paper's MLP): a larger file is refused before it is read.
MAX_AGENT_FILE_BYTES = 256 * 2**20


class CheckpointError(RuntimeError):
    """A checkpoint is missing, truncated, corrupt, unsafe or of another format."""


@dataclass
class AgentFile:
    """The contents of a checkpoint's agent file, checked."""

    path: Path
    config: dict
    observation_shape: tuple[int, ...]
    num_actions: int
    actor: dict[str, torch.Tensor]
    loss_module: dict[str, torch.Tensor]
    frames: int


class CheckpointWriteError(RuntimeError):
    """A checkpoint could not be written (a full disk, no permission); the previous one is intact."""


def write_atomically(path: Path, save) -> None:
    """``save(file)`` into ``path.tmp``, synced, then renamed over ``path``; on a failure the
    temporary file is removed and ``path`` is left as it was.

    ``save`` writes into memory first, so a full disk is ``OSError(ENOSPC)`` from the plain write
    (torch's zip writer reports it as an unexplained ``RuntimeError``)."""
    data = io.BytesIO()
    save(data)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data.getbuffer())
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _replay_dump_bytes(replay_buffer) -> int:
    """About what ``replay_buffer.dumps`` writes: the storage at its full capacity, and a
    prioritized sampler's two float64 trees."""
    storage = replay_buffer.storage
    if len(storage) == 0:
        return 0
    prioritized = isinstance(replay_buffer.sampler, PrioritizedSampler)
    per_step = storage[0].bytes() + (16 if prioritized else 0)
    return int(storage.max_size) * per_step


def _check_space(directory: Path, needed: int) -> None:
    """TorchRL writes the sampler's trees through a memory map, and a memory-mapped write to a
    full disk kills the process with SIGBUS: refuse before starting instead."""
    free = shutil.disk_usage(directory).free
    if free < needed + 2**20:
        raise OSError(
            errno.ENOSPC,
            f"No space left on device: the replay buffer needs about {needed / 2**20:.1f} MiB "
            f"and 1 MiB to spare, {free / 2**20:.1f} MiB are free",
        )


def _reason(error: BaseException) -> str:
    if isinstance(error, OSError) and error.strerror:
        return error.strerror
    text = str(error).strip()
    return text.splitlines()[0] if text else type(error).__name__


class CheckpointManager:
    def __init__(self, directory: Path, keep: int = 3):
        self.directory = Path(directory)
        self.keep = max(int(keep), 1)

    def frames(self) -> list[int]:
        """Frame counts of the complete checkpoints, oldest first."""
        if not self.directory.is_dir():
            return []
        found = (_NAME.match(p.name) for p in self.directory.iterdir())
        return sorted(int(m.group(1)) for m in found if m)

    def path(self, frames: int) -> Path:
        return self.directory / f"checkpoint_{frames}.pt"

    def resume_path(self, frames: int) -> Path:
        return self.directory / f"resume_{frames}.pt"

    def replay_path(self, frames: int) -> Path:
        return self.directory / f"replay_{frames}"

    def latest(self) -> Path | None:
        frames = self.frames()
        return self.path(frames[-1]) if frames else None

    def save(
        self, agent: dict[str, Any], resume_state: dict[str, Any], frames: int, replay_buffer=None
    ) -> Path:
        """Writes the checkpoint at ``frames``; the resume state records the replay files
        (:mod:`safelane.replay_files`). A failure (a full disk) removes what this save wrote and
        raises :class:`CheckpointWriteError` naming the file: the previous checkpoint stays the
        latest, intact."""
        agent = dict(agent, format=FORMAT, format_version=FORMAT_VERSION, frames=int(frames))
        path, resume, replay = self.path(frames), self.resume_path(frames), self.replay_path(frames)
        tmp_replay = replay.with_name(replay.name + ".tmp")
        target = self.directory
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            if replay_buffer is not None:
                for stale in (tmp_replay, replay):
                    shutil.rmtree(stale, ignore_errors=True)
                target = tmp_replay
                _check_space(self.directory, _replay_dump_bytes(replay_buffer))
                replay_buffer.dumps(tmp_replay)
                resume_state = dict(resume_state, replay_files=replay_files.record(tmp_replay))
                target = replay
                os.replace(tmp_replay, replay)
            target = resume
            write_atomically(resume, lambda f: torch.save(resume_state, f))
            target = path
            write_atomically(path, lambda f: torch.save(agent, f))
        except BaseException as error:
            if not path.exists():  # no checkpoint at ``frames``: nothing of it may stay
                for partial in (tmp_replay, replay):
                    shutil.rmtree(partial, ignore_errors=True)
                resume.unlink(missing_ok=True)
            if not isinstance(error, Exception):  # an interruption: not a write error
                raise
            latest = self.latest()
            kept = f"the last checkpoint, {latest}, is intact" if latest else "no checkpoint yet"
            raise CheckpointWriteError(f"cannot write {target}: {_reason(error)}; {kept}") from None
        self._prune()
        return path

    def _prune(self) -> None:
        kept = set(self.frames()[-self.keep :])
        for entry in self.directory.iterdir():
            match = re.match(r"^(?:checkpoint|resume|replay)_(\d+)", entry.name)
            if match and int(match.group(1)) not in kept:
                if entry.is_dir():
                    shutil.rmtree(entry, ignore_errors=True)
                else:
                    entry.unlink(missing_ok=True)


# -- loading the agent: no code runs, every entry checked -------------------------------------------
def _check(condition: bool, path: Path, problem: str) -> None:
    if not condition:
        raise CheckpointError(f"checkpoint {path}: {problem}")


def _is_state_dict(value) -> bool:
    return isinstance(value, Mapping) and all(
        isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in value.items()
    )


#: The most weights an agent file may hold (the paper's MLP has ~80,000 per network).
MAX_WEIGHTS = 50_000_000
WEIGHT_DTYPES = (torch.float32, torch.float64, torch.float16, torch.bfloat16)


def _weights_problem(tensors: Mapping[str, torch.Tensor]) -> str | None:
    """Why these tensors are not plain weights, or None: dense CPU floating-point tensors that own
    their elements (a stride-0 view of one element would unfold into gigabytes), finite, and at
    most :data:`MAX_WEIGHTS` in all."""
    total = 0
    for name, value in tensors.items():
        if value.layout != torch.strided or value.device.type != "cpu":
            return f"{name!r} is not a dense CPU tensor"
        if value.dtype not in WEIGHT_DTYPES:
            return f"{name!r} has dtype {value.dtype}, not a floating-point weight"
        if value.numel() and 0 in value.stride():
            return f"{name!r} repeats its elements (a zero stride)"
        if value.numel() * value.element_size() > value.untyped_storage().nbytes():
            return f"{name!r} has more elements than its storage holds"
        total += value.numel()
        if total > MAX_WEIGHTS:
            return f"it holds over {MAX_WEIGHTS:,} weights"
        if not value.isfinite().all():
            return f"{name!r} holds non-finite (NaN or inf) weights"
    return None


def _positive_int(value) -> bool:
    try:
        check_number("", value, lambda v: v >= 1, ">= 1", integer=True)
    except ValueError:
        return False
    return True


def _read_agent_file(path: Path) -> Mapping:
    """The file's contents by ``torch.load(weights_only=True)``, of SafeLane's current format."""
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    size = path.stat().st_size
    _check(
        size <= MAX_AGENT_FILE_BYTES,
        path,
        f"is {size:,} bytes: an agent file is at most {MAX_AGENT_FILE_BYTES:,}",
    )
    try:
        if not zipfile.is_zipfile(path):  # torch.save's format is a zip archive
            raise ValueError("not a zip archive")
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:  # a complete file torch's safe unpickler refuses
        raise CheckpointError(
            f"checkpoint {path} is not a safe SafeLane agent file: torch's weights-only loader "
            f"refuses it ({_refusal(error)}): it asks to unpickle code or a value no agent file "
            f"holds, so it was not loaded (a SafeLane 0.1 checkpoint? if you trust it, convert it "
            f"with '{CONVERT_HINT} {path}')"
        ) from None
    except Exception as error:  # torch raises several types for damaged files
        raise CheckpointError(
            f"checkpoint {path} is corrupt or truncated ({type(error).__name__})"
        ) from None
    _check(isinstance(state, Mapping), path, "is not a SafeLane agent file")
    _check(state.get("format") == FORMAT, path, "is not a SafeLane agent file (no format tag)")
    version = state.get("format_version")
    _check(_positive_int(version), path, f"format_version={version!r} is not a version number")
    if version > FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {version}, newer than this SafeLane's "
            f"({FORMAT_VERSION}): upgrade SafeLane to load it"
        )
    if version < FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path} has the old format version {version}: convert it with "
            f"'{CONVERT_HINT} {path}'"
        )
    return state


def _refusal(error: pickle.UnpicklingError) -> str:
    """The reason in torch's weights-only refusal (``Unsupported global: ...``, ``Unsupported
    operand 139``: a huge integer), without its advice to load with ``weights_only=False``."""
    advice = ("Weights only load failed", "Please file an issue", "Check the documentation")
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    reasons = [
        line.removeprefix("WeightsUnpickler error:").strip()
        for line in lines
        if not line.startswith(advice)
    ]
    return next((r for r in reasons if r), "an object it does not rebuild")[:200]


def _check_entries(state: Mapping, path: Path) -> None:
    """Every entry present and of its type; the weights finite."""
    for entry in ("config", "observation_shape", "num_actions", "actor", "loss_module", "frames"):
        _check(entry in state, path, f"the entry {entry!r} is missing")
    config = state["config"]
    _check(isinstance(config, Mapping), path, "'config' is not a mapping")
    seed = config.get("seed")
    _check(
        isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0,
        path,
        f"config.seed={seed!r} is missing or not an integer >= 0",
    )
    for group in ("env", "reward", "agent", "metrics"):
        _check(isinstance(config.get(group), Mapping), path, f"config.{group} is missing")
    _check(
        isinstance(config["agent"].get("network"), Mapping)
        and isinstance(config["agent"]["network"].get("kind"), str),
        path,
        "config.agent.network is missing or names no kind",
    )
    shape = state["observation_shape"]
    _check(
        isinstance(shape, (list, tuple)) and len(shape) == 2 and all(map(_positive_int, shape)),
        path,
        f"observation_shape={reprlib.repr(shape)} is not two positive integers",
    )
    _check(_positive_int(state["num_actions"]), path, "num_actions is not a positive integer")
    _check(_is_state_dict(state["actor"]), path, "'actor' is not a state dict of tensors")
    _check(
        _is_state_dict(state["loss_module"]), path, "'loss_module' is not a state dict of tensors"
    )
    frames = state["frames"]
    _check(type(frames) is int and frames >= 0, path, "'frames' is not a count")
    for entry in ("actor", "loss_module"):
        problem = _weights_problem(state[entry])
        _check(problem is None, path, f"'{entry}': {problem}")


def _check_config(state: Mapping, path: Path) -> None:
    """A bounded, buildable config (nothing built from it but SafeLane's registered classes, on
    torch's meta device) that gives the file's observation shape and action count."""
    config = state["config"]
    try:  # bounds first: nothing is built from an oversized config
        check_loaded_bounds(config)
        validate_agent_config(config)
    except ConfigError as error:
        raise CheckpointError(f"checkpoint {path}: its config is unusable ({error})") from None
    except Exception as error:  # a value of a kind no check foresaw: still one line
        text = (str(error).strip().splitlines() or [""])[0][:200]
        raise CheckpointError(
            f"checkpoint {path}: its config is unusable ({type(error).__name__}: {text})"
        ) from None
    shape = list(state["observation_shape"])
    expected = [int(config["env"]["observation_vehicles"]), len(KINEMATICS_FEATURES)]
    _check(
        shape == expected,
        path,
        f"observation_shape={shape} does not match its config's env ({expected})",
    )
    actions = num_actions(config["env"]["actions"])
    _check(
        state["num_actions"] == actions,
        path,
        f"num_actions={state['num_actions']} does not match its config's env.actions ({actions})",
    )


def load_agent(path: str | Path) -> AgentFile:
    """Loads and checks a checkpoint's agent file with ``torch.load(weights_only=True)``; a missing,
    truncated, corrupt, unsafe (pickled code), old-format, oversized or damaged file is a one-line
    :class:`CheckpointError`."""
    path = Path(path)
    state = _read_agent_file(path)
    _check_entries(state, path)
    _check_config(state, path)
    return AgentFile(
        path=path,
        config=dict(state["config"]),
        observation_shape=tuple(state["observation_shape"]),
        num_actions=int(state["num_actions"]),
        actor=dict(state["actor"]),
        loss_module=dict(state["loss_module"]),
        frames=int(state["frames"]),
    )
