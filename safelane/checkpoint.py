"""Checkpoints written atomically (temporary file, then rename), keeping the last K."""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import torch

_NAME = re.compile(r"checkpoint_(\d+)\.pt$")


class CheckpointError(RuntimeError):
    """A checkpoint is missing, truncated or corrupt."""


class CheckpointManager:
    """Saves ``checkpoint_<frames>.pt`` files in ``directory``; a kill mid-write leaves the
    previous checkpoint intact because the file appears only by ``os.replace``."""

    def __init__(self, directory: Path, keep: int = 3):
        self.directory = Path(directory)
        self.keep = max(int(keep), 1)

    def paths(self) -> list[Path]:
        """Existing checkpoints, oldest first."""
        if not self.directory.is_dir():
            return []
        found = [
            (int(m.group(1)), p) for p in self.directory.iterdir() if (m := _NAME.search(p.name))
        ]
        return [p for _, p in sorted(found)]

    def latest(self) -> Path | None:
        paths = self.paths()
        return paths[-1] if paths else None

    def save(self, state: dict[str, Any], frames: int) -> Path:
        self.directory.mkdir(parents=True, exist_ok=True)
        path = self.directory / f"checkpoint_{frames}.pt"
        tmp = path.with_suffix(".pt.tmp")
        with open(tmp, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        for old in self.paths()[: -self.keep]:
            old.unlink()
        return path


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
