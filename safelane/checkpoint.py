"""Checkpoints written atomically, keeping the last K.

A checkpoint at ``F`` frames is ``checkpoint_<F>.pt`` (agent, optimizer, schedules, counters, RNG
states, the simulator and collector state, the config) plus, for resuming, ``replay_<F>/`` (the
replay buffer's ``dumps``: contents and priorities). Each is written under a temporary name and
renamed; the ``.pt`` comes last, so a checkpoint exists only once it is complete, and a kill at any
moment leaves the previous one intact.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path
from typing import Any

import torch

_NAME = re.compile(r"^checkpoint_(\d+)\.pt$")


class CheckpointError(RuntimeError):
    """A checkpoint is missing, truncated or corrupt."""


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

    def replay_path(self, frames: int) -> Path:
        return self.directory / f"replay_{frames}"

    def latest(self) -> Path | None:
        frames = self.frames()
        return self.path(frames[-1]) if frames else None

    def save(self, state: dict[str, Any], frames: int, replay_buffer=None) -> Path:
        self.directory.mkdir(parents=True, exist_ok=True)
        if replay_buffer is not None:
            replay = self.replay_path(frames)
            tmp_replay = replay.with_name(replay.name + ".tmp")
            for stale in (tmp_replay, replay):
                shutil.rmtree(stale, ignore_errors=True)
            replay_buffer.dumps(tmp_replay)
            os.replace(tmp_replay, replay)
        path = self.path(frames)
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        self._prune()
        return path

    def _prune(self) -> None:
        kept = set(self.frames()[-self.keep :])
        for entry in self.directory.iterdir():
            match = re.match(r"^(?:checkpoint|replay)_(\d+)", entry.name)
            if match and int(match.group(1)) not in kept:
                if entry.is_dir():
                    shutil.rmtree(entry, ignore_errors=True)
                else:
                    entry.unlink(missing_ok=True)


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Loads a checkpoint, with a one-line error for a missing, truncated or corrupt file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as error:  # torch raises several types for damaged files
        raise CheckpointError(
            f"checkpoint {path} is corrupt or truncated ({type(error).__name__})"
        ) from None
    required = {"config", "actor", "observation_size", "num_actions"}
    if not isinstance(state, dict) or not required <= state.keys():
        raise CheckpointError(f"checkpoint {path} is not a SafeLane checkpoint")
    return state
