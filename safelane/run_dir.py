"""A training run's directory: one run at a time in it, and names that stay inside its parent.

``train.py`` locks every job's run directory (``flock`` on ``<run_dir>/.lock``) before Hydra writes
into it (:func:`safelane.cli.preflight`) and holds the lock until the process ends, so a second
``train.py`` on the same directory is refused without touching the running run's files. The kernel
releases a dead process's lock, so a run killed with SIGKILL never blocks its own resume. A job
that a launcher runs in another process (``hydra/launcher=local_parallel``) finds its directory in
``SAFELANE_LOCKED_RUN_DIRS``: locked by the command that launched it, which outlives its jobs.
"""

from __future__ import annotations

import errno
import fcntl
import os
from pathlib import Path

LOCK_NAME = ".lock"
#: The run directories the launching ``train.py`` holds locked, for its launcher's workers.
LOCKED_BY_LAUNCHER = "SAFELANE_LOCKED_RUN_DIRS"

_held: dict[str, int] = {}  # resolved run dir -> this process's locked descriptor of its .lock


class RunDirInUse(RuntimeError):
    """Another training run holds the run directory."""


def _key(run_dir: Path) -> str:
    return str(Path(run_dir).resolve())


def lock_run_dir(run_dir: Path) -> None:
    """Creates ``run_dir`` if needed and locks it for this process's lifetime, or raises
    :class:`RunDirInUse` (one line, naming the holder's pid) when another process holds it."""
    run_dir = Path(run_dir)
    if _key(run_dir) in _held:
        return
    run_dir.mkdir(parents=True, exist_ok=True)
    # O_NOFOLLOW: a planted link must not make the pid below land in another file
    fd = os.open(run_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as error:
        holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
        os.close(fd)
        if error.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
            raise
        raise RunDirInUse(
            f"{run_dir} is in use by another training run (pid {holder}): wait for it to end, "
            "or give another hydra.run.dir"
        ) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    _held[_key(run_dir)] = fd


def publish_locks() -> None:
    """Lists this process's locked run directories for the jobs a launcher starts elsewhere."""
    os.environ[LOCKED_BY_LAUNCHER] = os.pathsep.join(_held)


def hold_run_dir(run_dir: Path) -> None:
    """In a job: its run directory is locked by this process, by the command that launched this
    worker, or now (a directory whose name only Hydra's launch fixed, e.g. a timestamp)."""
    key = _key(run_dir)
    if key in _held or key in os.environ.get(LOCKED_BY_LAUNCHER, "").split(os.pathsep):
        return
    lock_run_dir(run_dir)
