"""The files of a checkpoint's ``replay_<F>/`` folder (TorchRL's ``ReplayBuffer.dumps``), recorded
when it is written and checked before ``loads`` reads them.

``loads`` follows links and unpickles ``prefetch.pkl``, and a truncated memmap or an edited
``meta.json`` loads as other data without an error, so the resume state records every file's
relative path, size and SHA-256, and a replay folder is restored only when it holds exactly those
files, each a regular file (no links, the folder itself included) inside the run's ``checkpoints/``.
Hashing costs little beside the write: 0.017 s for the 22.7 MB a full 50,000-step buffer dumps.
"""

from __future__ import annotations

import hashlib
import os
import stat
from collections.abc import Mapping
from pathlib import Path


class ReplayFilesError(RuntimeError):
    """A replay folder is not the one its checkpoint recorded."""


def _sha256(path: Path) -> str:
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    with os.fdopen(fd, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def record(folder: Path) -> dict[str, dict]:
    """``{relative path: {"bytes": size, "sha256": digest}}`` of every file under ``folder``."""
    files = {}
    for root, _, names in os.walk(folder):
        for name in names:
            path = Path(root) / name
            files[path.relative_to(folder).as_posix()] = {
                "bytes": path.lstat().st_size,
                "sha256": _sha256(path),
            }
    return files


def is_record(value) -> bool:
    return isinstance(value, Mapping) and all(
        isinstance(name, str)
        and isinstance(entry, Mapping)
        and isinstance(entry.get("bytes"), int)
        and isinstance(entry.get("sha256"), str)
        for name, entry in value.items()
    )


def verify(folder: Path, checkpoints: Path, recorded: Mapping[str, Mapping]) -> None:
    """Raises :class:`ReplayFilesError` unless ``folder`` is a real folder of ``checkpoints``
    holding exactly the ``recorded`` files, each a regular file of the recorded size and hash."""
    if folder.is_symlink():
        raise ReplayFilesError(f"replay buffer {folder} is a link, not the run's own folder")
    if not folder.is_dir():
        raise ReplayFilesError(f"replay buffer {folder} is missing")
    if folder.resolve().parent != Path(checkpoints).resolve():
        raise ReplayFilesError(f"replay buffer {folder} is not a folder of the run's {checkpoints}")
    found = set()
    for root, dirs, names in os.walk(folder):  # links to folders are listed, never entered
        for name in [*dirs, *names]:
            path = Path(root) / name
            mode = path.lstat().st_mode
            if stat.S_ISLNK(mode):
                raise ReplayFilesError(f"replay file {path} is a link: refused")
            if stat.S_ISDIR(mode):
                continue
            if not stat.S_ISREG(mode):
                raise ReplayFilesError(f"replay file {path} is not a regular file: refused")
            relative = path.relative_to(folder).as_posix()
            if relative not in recorded:
                raise ReplayFilesError(f"replay file {path} was not written by its checkpoint")
            found.add(relative)
    for relative, entry in recorded.items():
        path = folder / relative
        if relative not in found:
            raise ReplayFilesError(f"replay file {path} is missing")
        size = path.lstat().st_size
        if size != entry["bytes"]:
            raise ReplayFilesError(
                f"replay file {path} has {size} bytes, its checkpoint recorded {entry['bytes']} "
                "(truncated or changed)"
            )
        if _sha256(path) != entry["sha256"]:
            raise ReplayFilesError(
                f"replay file {path} differs from what its checkpoint recorded (SHA-256)"
            )
