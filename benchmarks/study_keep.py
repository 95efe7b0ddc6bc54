"""Keep a finished training run's small outputs in the repository, so that a study outlives the
machine it ran on: the agent file, its logs and its resolved config, never the replay dumps or
the resume state.

    python benchmarks/study_keep.py outputs/paper_scale/paper/full/seed0 \\
        docs/study/paper_scale/paper/full/seed0 --log outputs/paper_scale/logs/paper_full_seed0.log

Copies ``checkpoints/checkpoint_<total_frames>.pt`` (the agent file ``evaluate.py`` loads),
``episodes.csv``, ``logs/scalars/**.csv`` and ``.hydra/{config,overrides}.yaml``, and with
``--log`` the run's console output (its last line has the wall-clock time), into a fresh
``dest`` (``evaluate.py sweep_dir=`` finds it there). A run that has not reached its budget, or a
``dest`` that exists, is refused in one line; the copy is written beside ``dest`` and renamed into
place, so a failure leaves no half-kept run.
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
import tempfile
from pathlib import Path

import yaml

CHECKPOINT = re.compile(r"checkpoint_(\d+)\.pt")


class KeepError(Exception):
    """A run that cannot be kept (unfinished, missing files, an existing destination)."""


def agent_file(run: Path) -> Path:
    """The run's final agent file: ``checkpoint_<budget.total_frames>.pt``."""
    config_path = run / ".hydra" / "config.yaml"
    if not config_path.is_file():
        raise KeepError(f"{run}: no .hydra/config.yaml (not a training run directory)")
    total = int(yaml.safe_load(config_path.read_text())["budget"]["total_frames"])
    frames = [
        int(m.group(1))
        for p in (run / "checkpoints").glob("checkpoint_*.pt")
        if (m := CHECKPOINT.fullmatch(p.name))
    ]
    if not frames or max(frames) != total:
        latest = max(frames) if frames else 0
        raise KeepError(f"{run}: not finished (latest checkpoint at {latest} of {total} frames)")
    return run / "checkpoints" / f"checkpoint_{total}.pt"


def small_outputs(run: Path) -> list[Path]:
    """The files to keep, relative to ``run``."""
    files = [agent_file(run), run / "episodes.csv"]
    files += sorted((run / "logs" / "scalars").rglob("*.csv"))
    files += [run / ".hydra" / "config.yaml", run / ".hydra" / "overrides.yaml"]
    missing = [str(f.relative_to(run)) for f in files if not f.is_file()]
    if missing:
        raise KeepError(f"{run}: missing {', '.join(missing)}")
    return [f.relative_to(run) for f in files]


def keep(run: Path, dest: Path, log: Path | None = None) -> list[Path]:
    """Copy the run's small outputs into a new ``dest``; returns the kept paths (in ``dest``)."""
    if dest.exists():
        raise KeepError(f"{dest} exists: keep each run once, into a fresh directory")
    if log is not None and not log.is_file():
        raise KeepError(f"--log {log}: not a file")
    files = small_outputs(run)
    dest.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        for relative in files:
            (staging / relative).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(run / relative, staging / relative)
        if log is not None:
            shutil.copy2(log, staging / "console.log")
            files.append(Path("console.log"))
        staging.rename(dest)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return [dest / f for f in files]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="the training run directory (hydra.run.dir)")
    parser.add_argument("dest", type=Path, help="where to keep it, e.g. docs/study/paper_scale/...")
    parser.add_argument("--log", type=Path, help="the run's console output, kept as console.log")
    args = parser.parse_args(argv)
    try:
        kept = keep(args.run, args.dest, args.log)
    except (KeepError, OSError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    size = sum(p.stat().st_size for p in kept)
    print(f"kept {len(kept)} files ({size / 1e6:.1f} MB) in {args.dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
