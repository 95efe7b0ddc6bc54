"""Command-line plumbing shared by ``train.py`` and ``evaluate.py``: check every config a command
line composes before Hydra starts a job, and turn known errors into one line and an exit code."""

from __future__ import annotations

import itertools
import shutil
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from hydra import compose, initialize_config_dir

CONF_DIR = str(Path(__file__).resolve().parents[1] / "conf")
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
_MAX_SWEEP = 500


def fail(message: str, code: int = 2) -> None:
    """Print ``error: <message>`` (one line) to stderr and exit."""
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr)
    sys.exit(code)


def expand_overrides(overrides: Sequence[str]) -> list[list[str]]:
    """Every override list a (multi)run would compose, sweeps expanded as Hydra's basic sweeper does."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(list(overrides))
    choices = []
    for override in parsed:
        if override.is_sweep_override():
            key = override.get_key_element()
            choices.append([f"{key}={value}" for value in override.sweep_string_iterator()])
        else:
            choices.append([override.input_line])
    combos = list(itertools.islice(itertools.product(*choices), _MAX_SWEEP))
    return [list(c) for c in combos]


def preflight(
    argv: Sequence[str],
    config_name: str,
    validate: Callable,
    check_jobs: Callable[[list, list[str], bool], None] | None = None,
) -> None:
    """Compose and validate every job of the command line; exit with one line on the first error.

    Runs before Hydra creates any run directory, so bad input leaves nothing behind.
    ``check_jobs(configs, hydra_overrides, multirun)`` may check the jobs together (e.g. their run dirs).
    """
    if any(arg.split("=")[0] in _INFO_FLAGS for arg in argv):
        return
    args = list(argv)
    for i, arg in enumerate(argv):  # drop Hydra flags that take a separate value
        if arg in _VALUE_FLAGS and i + 1 < len(argv):
            args[i + 1] = "-"
    overrides = [a for a in args if not a.startswith("-")]
    hydra_overrides = [a for a in overrides if a.startswith(("hydra.", "hydra/"))]
    overrides = [a for a in overrides if a not in hydra_overrides]
    multirun = any(a in ("-m", "--multirun") for a in argv)
    try:
        combos = expand_overrides(overrides) if multirun else [overrides]
    except Exception:  # glob(), interval() and other sweeps only Hydra's sweepers can list
        return
    try:
        with initialize_config_dir(CONF_DIR, version_base="1.3"):
            configs = [compose(config_name, overrides=combo) for combo in combos]
            for cfg in configs:
                validate(cfg)
        if check_jobs is not None:
            check_jobs(configs, hydra_overrides, multirun)
    except Exception as error:  # Hydra's and ours: all are a bad command line here
        fail(str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__)


def remove_fresh_run_dir(run_dir: Path) -> None:
    """Remove a run directory that holds nothing but Hydra's own files (a job that failed before
    doing any work), so no half-written run is left behind."""
    if not run_dir.is_dir():
        return
    entries = {p.name for p in run_dir.iterdir()}
    if entries <= {".hydra", "train.log", "evaluate.log"}:
        shutil.rmtree(run_dir, ignore_errors=True)
