"""The only module that reaches into Hydra's private modules (a test checks that no other does).

Hydra has no public way to expand a multirun's overrides into its jobs without launching them;
its basic sweeper's own expansion is reused so that ``train.py -m ...`` checks exactly the jobs
Hydra will run. If a Hydra release moves these, this module is the one place to mend.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from hydra._internal.config_loader_impl import ConfigLoaderImpl
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra._internal.utils import create_config_search_path
from hydra.core.override_parser.overrides_parser import OverridesParser


def expand_sweep(conf_dir: Path, overrides: Sequence[str]) -> list[list[str]]:
    """Every override list a multirun over ``conf_dir`` would launch: Hydra's basic sweeper's own
    expansion (``a=1,2``, ``range()``, ``choice()``, ``glob()`` over config groups)."""
    loader = ConfigLoaderImpl(config_search_path=create_config_search_path(str(conf_dir)))
    parsed = OverridesParser.create(config_loader=loader).parse_overrides(list(overrides))
    return [job for batch in BasicSweeper.split_arguments(parsed, None) for job in batch]
