"""Command-line plumbing shared by ``train.py`` and ``evaluate.py``: check every config a command
line composes before Hydra starts a job, and turn known errors into one line and an exit code."""

from __future__ import annotations

import argparse
import shutil
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, OmegaConf, open_dict

from safelane import hydra_access
from safelane.run_dir import lock_run_dir, publish_locks

CONF_DIR = Path(__file__).resolve().parents[1] / "conf"
#: Hydra flags after which no job runs (help, config printing, completion): nothing to check.
_INFO_FLAGS = {
    "--help",
    "-h",
    "--hydra-help",
    "--cfg",
    "-c",
    "--info",
    "-i",
    "--shell-completion",
    "-sc",
}
_VALUE_FLAGS = {
    "-cn",
    "--config-name",
    "-cp",
    "--config-path",
    "-cd",
    "--config-dir",
    "-p",
    "--package",
}


def positive_int(text: str) -> int:
    """An ``argparse`` type for a count (frames, steps, runs): an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is out of range: must be >= 1")
    return value


def fail(message: str, code: int = 2) -> None:
    """Print ``error: <message>`` (one line) to stderr and exit."""
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr)
    sys.exit(code)


def expand_sweep(overrides: Sequence[str]) -> list[list[str]]:
    """Every override list a multirun would launch: Hydra's basic sweeper's own expansion
    (``a=1,2``, ``range()``, ``choice()``, ``glob()`` over config groups)."""
    return hydra_access.expand_sweep(CONF_DIR, overrides)


def _is_group(key: str) -> bool:
    return "/" in key or (CONF_DIR / key).is_dir()


def _flat_keys(cfg, prefix: str = "") -> set[str]:
    out = set()
    for key, value in cfg.items():
        name = f"{prefix}{key}"
        out |= _flat_keys(value, f"{name}.") if isinstance(value, Mapping) else {name}
    return out


def check_added_keys(
    config_name: str, overrides: Sequence[str], cfg, open_groups: Mapping[str, Callable]
) -> None:
    """``+key=value`` may add only keys that the key's group takes: the keys it has without the
    addition, or, for a group of constructor arguments (``open_groups``), those arguments."""
    added = [
        o for o in overrides if o.startswith("+") and not _is_group(o.lstrip("+").split("=")[0])
    ]
    if not added:
        return
    base = compose(config_name, overrides=[o for o in overrides if o not in added])
    base_cfg = OmegaConf.to_container(base, resolve=False)
    job_cfg = OmegaConf.to_container(cfg, resolve=False)
    for key in sorted(_flat_keys(job_cfg) - _flat_keys(base_cfg)):
        group, _, leaf = key.rpartition(".")
        if group in open_groups and leaf in open_groups[group]():
            continue
        node = OmegaConf.select(base, group) if group else base
        known = set(node.keys()) if isinstance(node, DictConfig) else set()
        known = sorted(known | set(open_groups[group]() if group in open_groups else ()))
        where = group or "the top level"
        raise ValueError(f"{key} is not a known key: {where} takes {known}")


def _run_dir(cfg: DictConfig, job_num: int, multirun: bool) -> Path | None:
    """The job's run directory as Hydra will name it (None: unknown, e.g. a pattern only a
    launcher can fill)."""
    with open_dict(cfg):
        cfg.hydra.job.num = job_num
        cfg.hydra.job.id = str(job_num)
    try:
        if multirun:
            return Path(str(cfg.hydra.sweep.dir)) / str(cfg.hydra.sweep.subdir)
        return Path(str(cfg.hydra.run.dir))
    except Exception:  # interpolations that only Hydra's launch fills
        return None


def _is_timestamped(cfg: DictConfig, multirun: bool) -> bool:
    """Whether the job's run directory is named after the time (Hydra's default, ``${now:...}``):
    Hydra fixes the name only when it starts the job, perhaps a second after this preflight."""
    node = cfg.hydra.sweep if multirun else cfg.hydra.run
    return "${now:" in str(OmegaConf.to_container(node, resolve=False).get("dir"))


def preflight(
    argv: Sequence[str],
    config_name: str,
    validate: Callable,
    check_jobs: Callable[[list], None] | None = None,
    open_groups: Mapping[str, Callable] | None = None,
    lock_run_dirs: bool = False,
) -> None:
    """Compose and validate every job of the command line; exit with one line on the first error.

    Runs before Hydra creates any run directory, so bad input leaves nothing behind.
    ``check_jobs([(config, run_dir), ...])`` may check the jobs together (e.g. their run dirs).
    ``lock_run_dirs``: lock each job's run directory for this process (:mod:`safelane.run_dir`):
    an existing one before ``check_jobs`` reads it, a new one (created) once all checks passed; a
    timestamped one is locked by its job, once Hydra has named it.
    """
    if any(arg.split("=")[0] in _INFO_FLAGS for arg in argv):
        return
    args = list(argv)
    for i, arg in enumerate(argv):  # drop Hydra flags that take a separate value
        if arg in _VALUE_FLAGS and i + 1 < len(argv):
            args[i + 1] = "-"
    overrides = [a for a in args if not a.startswith("-")]
    hydra_overrides = [a for a in overrides if a.lstrip("+").startswith(("hydra.", "hydra/"))]
    overrides = [a for a in overrides if a not in hydra_overrides]
    multirun = any(a in ("-m", "--multirun") for a in argv)
    try:
        combos = expand_sweep(overrides) if multirun else [overrides]
        with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
            jobs, timestamped = [], set()
            for num, combo in enumerate(combos):
                cfg = compose(
                    config_name, overrides=[*combo, *hydra_overrides], return_hydra_config=True
                )
                run_dir = _run_dir(cfg, num, multirun)
                if run_dir is not None and _is_timestamped(cfg, multirun):
                    timestamped.add(run_dir)
                with open_dict(cfg):
                    del cfg["hydra"]
                check_added_keys(config_name, combo, cfg, open_groups or {})
                validate(cfg)
                jobs.append((cfg, run_dir))
        run_dirs = [run_dir for _, run_dir in jobs if run_dir is not None]
        if lock_run_dirs:  # a running run's directory is refused before anything reads it
            for run_dir in run_dirs:
                if run_dir.is_dir():
                    lock_run_dir(run_dir)
        if check_jobs is not None:
            check_jobs(jobs)
        if lock_run_dirs:
            for run_dir in run_dirs:
                if run_dir not in timestamped:
                    lock_run_dir(run_dir)
            publish_locks()
    except Exception as error:  # Hydra's and ours: all are a bad command line here
        fail(str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__)


def remove_fresh_run_dir(run_dir: Path) -> None:
    """Remove a run directory that holds nothing but Hydra's own files (a job that failed before
    doing any work), so no half-written run is left behind."""
    if not run_dir.is_dir():
        return
    entries = {p.name for p in run_dir.iterdir()}
    if entries <= {".hydra", "train.log", "evaluate.log", ".lock"}:
        shutil.rmtree(run_dir, ignore_errors=True)
