"""Checks of the evaluation config that need no env (run first), and the evaluation seeds."""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from safelane.env import ENV_IDS, TRAFFIC_KEYS
from safelane.evaluation.errors import EvaluationError
from safelane.evaluation.peers import validate_peers
from safelane.evaluation.policies import RULE_POLICY_CLASSES
from safelane.registry import SHIELDS
from safelane.transforms import SafetyFeatures
from safelane.transforms._common import check_number
from safelane.validation import arguments, feature_settings

GRID = "grid"  # the ``scenario`` column of a density x lanes grid cell's episodes

#: The env keys a named scenario (``eval.scenarios.<name>``) fixes, all of them: the stock env id
#: and its traffic. Every other env key (action set, observation, safety features) is the agent's.
SCENARIO_KEYS = ("id", *TRAFFIC_KEYS)


#: The plots an evaluation writes beside ``report.md`` and ``episodes.csv``.
PLOTS = (
    "learning_curves.png",
    "collision_vs_density.png",
    "ttc_vs_density.png",
    "training_blocks.png",
)
#: What marks a training run's directory (train.py): its checkpoints, scalar logs, Hydra log.
TRAINING_ENTRIES = ("checkpoints", "logs", "train.log")
#: What an evaluation writes into its output directory (besides Hydra's ``.hydra/`` and log).
REPORT_ENTRIES = ("report.md", "episodes.csv", "videos", *PLOTS)


def _hydra_job_name(folder: Path) -> str | None:
    """The job name (``train``, ``evaluate``...) in ``folder/.hydra/hydra.yaml``, if readable."""
    try:
        hydra = yaml.safe_load((folder / ".hydra" / "hydra.yaml").read_text())["hydra"]
        return str(hydra["job"]["name"])
    except Exception:  # missing, unreadable or not Hydra's layout: unknown
        return None


def _is_training_log(path: Path) -> bool:
    """Whether ``episodes.csv`` is a training run's (``episode``, ``frame``...), not an
    evaluation's (``group``, ``eval_seed``...): its header decides."""
    try:
        with path.open(encoding="utf-8", errors="replace") as file:
            header = file.readline().strip().split(",")
    except OSError:
        return False
    return "frame" in header and "eval_seed" not in header


def check_output_dir(folder: str | Path, key: str = "output_dir", hydra_ok: bool = False) -> None:
    """Refuses an output directory holding a training run (``checkpoints/``, ``logs/``,
    ``train.log``, a training ``episodes.csv``, a train.py job's ``.hydra/``) or another
    evaluation's report (``report.md``, an evaluation's ``episodes.csv``, plots, ``videos/``): the
    evaluation would overwrite or mix with their files. ``hydra_ok``: ``.hydra/`` is the current
    job's own, already written. A missing or empty folder, or one of unrelated files, is fine."""
    folder = Path(folder)
    if not folder.exists():
        return
    if not folder.is_dir():
        raise EvaluationError(f"{key}={folder} is not a directory")
    entries = {p.name for p in folder.iterdir()}
    hydra = ".hydra" in entries and not hydra_ok
    job = _hydra_job_name(folder) if hydra else None
    training = sorted(entries & set(TRAINING_ENTRIES))
    if "episodes.csv" in entries and _is_training_log(folder / "episodes.csv"):
        training.append("episodes.csv")
    if training or job == "train":
        held = [*training, *([".hydra"] if hydra else [])]
        what = f"a training run ({', '.join(held)})"
    elif entries & set(REPORT_ENTRIES):
        what = f"another evaluation's report ({', '.join(sorted(entries & set(REPORT_ENTRIES)))})"
    else:  # e.g. the .hydra/ of an evaluation that wrote no report: Hydra rewrites only that
        return
    raise EvaluationError(
        f"{key}={folder} holds {what}: the evaluation would overwrite or mix with its files; "
        "give a new or empty directory"
    )


def _number(name: str, value: Any, ok, allowed: str, integer: bool = False) -> float | int:
    """SafeLane's one number check (:func:`~safelane.transforms._common.check_number`)."""
    try:
        return check_number(name, value, ok, allowed, integer=integer)
    except ValueError as error:
        raise EvaluationError(str(error)) from None


def _positive_int(name: str, value: Any) -> int:
    return _number(name, value, lambda v: v >= 1, "an integer >= 1", integer=True)


def _count(name: str, value: Any) -> int:
    """An integer >= 0 (a seed, a count that may be zero); not a bool, a float or a string."""
    return _number(name, value, lambda v: v >= 0, "an integer >= 0", integer=True)


def validate_scenarios(grid: Mapping[str, Any]) -> None:
    """``eval.scenarios``: each fixes every key of :data:`SCENARIO_KEYS`, with valid values;
    ``eval.headline`` names one of them (or is null)."""
    scenarios = grid.get("scenarios") or {}
    if not isinstance(scenarios, Mapping):
        raise EvaluationError(f"eval.scenarios={scenarios!r} must map scenario names to env keys")
    for name, scenario in scenarios.items():
        where = f"eval.scenarios.{name}"
        if name == GRID:
            raise EvaluationError(f"{where}: 'grid' names the density x lanes grid's cells")
        if not isinstance(scenario, Mapping):
            raise EvaluationError(f"{where}={scenario!r} must map env keys to values")
        unknown = sorted(set(scenario) - set(SCENARIO_KEYS))
        if unknown:
            raise EvaluationError(
                f"{where}.{unknown[0]} is not a scenario key: a scenario fixes {list(SCENARIO_KEYS)} "
                "(the agent keeps its own action set, observation and features)"
            )
        missing = [key for key in SCENARIO_KEYS if key not in scenario]
        if missing:
            raise EvaluationError(
                f"{where} does not fix {missing}: a scenario fixes all of {list(SCENARIO_KEYS)}"
            )
        if scenario["id"] not in ENV_IDS:
            raise EvaluationError(
                f"{where}.id={scenario['id']!r} is unknown: must be one of {list(ENV_IDS)}"
            )
        _positive_int(f"{where}.lanes_count", scenario["lanes_count"])
        count = scenario["vehicles_count"]
        if not isinstance(count, int) or isinstance(count, bool) or count < 0:
            raise EvaluationError(f"{where}.vehicles_count={count!r} must be an integer >= 0")
        _number(f"{where}.vehicles_density", scenario["vehicles_density"], lambda v: v > 0, "> 0")
        _positive_int(f"{where}.duration", scenario["duration"])
        policy = _positive_int(f"{where}.policy_frequency", scenario["policy_frequency"])
        simulation = _positive_int(
            f"{where}.simulation_frequency", scenario["simulation_frequency"]
        )
        if simulation < policy:
            raise EvaluationError(
                f"{where}.simulation_frequency={simulation} must be >= its policy_frequency ({policy})"
            )
    if scenarios:
        _positive_int("eval.episodes_per_scenario", grid.get("episodes_per_scenario"))
    elif grid.get("episodes_per_scenario") is not None:  # unused without scenarios, but a count
        _count("eval.episodes_per_scenario", grid.get("episodes_per_scenario"))
    headline = grid.get("headline")
    if headline is not None and headline not in scenarios:
        raise EvaluationError(
            f"eval.headline={headline!r} is not a scenario: must be one of {list(scenarios)} or null"
        )


def validate_features(grid: Mapping[str, Any]) -> None:
    """``eval.features``: SafetyFeatures settings (as in ``env.features``) for every agent's metrics."""
    features = grid.get("features") or {}
    allowed = feature_settings()
    for key in features:
        if key not in allowed:
            raise EvaluationError(
                f"eval.features.{key} is not a known setting: must be one of {allowed}"
            )
    try:
        SafetyFeatures(lanes_count=1, **dict(features))
    except (TypeError, ValueError) as error:
        raise EvaluationError(f"eval.features: {error}") from None


def validate_config(cfg: Mapping[str, Any]) -> None:
    """Raises :class:`EvaluationError` for a config that cannot give an evaluation."""
    checkpoint, sweep_dir = cfg.get("checkpoint"), cfg.get("sweep_dir")
    peers = validate_peers(cfg.get("peers"))
    trusted = cfg.get("peers_trusted", False)
    if not isinstance(trusted, bool):
        raise EvaluationError(f"peers_trusted={trusted!r} must be true or false")
    if checkpoint is None and sweep_dir is None and not peers:
        raise EvaluationError(
            "give checkpoint=<path to checkpoint_<frames>.pt> or sweep_dir=<training sweep dir> "
            "(and/or peers=[<peer model.zip>, ...])"
        )
    if checkpoint is not None and sweep_dir is not None:
        raise EvaluationError(
            f"give checkpoint or sweep_dir, not both (checkpoint={checkpoint}, sweep_dir={sweep_dir})"
        )
    if cfg.get("workers", 1) != "auto":
        _number("workers", cfg.get("workers", 1), lambda v: v >= 1, "auto or an integer >= 1", True)
    _number("batch_envs", cfg.get("batch_envs", 1), lambda v: v >= 1, "an integer >= 1", True)
    grid = cfg["eval"]
    _positive_int("eval.episodes_per_cell", grid.get("episodes_per_cell"))
    densities = list(grid.get("densities") or [])
    if not densities:
        raise EvaluationError("eval.densities is empty: the evaluation grid has no cell")
    for i, density in enumerate(densities):
        _number(f"eval.densities[{i}]", density, lambda v: 0 < v < math.inf, "a positive number")
    lanes = list(grid.get("lanes") or [])
    if not lanes:
        raise EvaluationError("eval.lanes is empty: the evaluation grid has no cell")
    for n in lanes:
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise EvaluationError(f"eval.lanes={lanes} must hold positive integer lane counts")
    validate_scenarios(grid)
    validate_features(grid)
    _count("eval.seed_base", grid.get("seed_base"))
    _positive_int("eval.max_steps", grid.get("max_steps"))
    for policy in grid.get("rule_policies") or []:
        if policy not in RULE_POLICY_CLASSES:
            raise EvaluationError(
                f"eval.rule_policies: unknown policy {policy!r} (one of {list(RULE_POLICY_CLASSES)})"
            )
    validate_rule_shield(cfg)
    report = grid["report"]
    _number("eval.report.confidence", report.get("confidence"), lambda v: 0 < v < 1, "in (0, 1)")
    _positive_int("eval.report.bootstrap_resamples", report.get("bootstrap_resamples"))
    _count("eval.report.bootstrap_seed", report.get("bootstrap_seed"))
    _positive_int("eval.report.block_episodes", report.get("block_episodes"))
    _positive_int("eval.report.curve_bins", report.get("curve_bins"))
    _number(
        "eval.report.infeasible_above",
        report.get("infeasible_above"),
        lambda v: 0 <= v < 1,
        "in [0, 1): the reference driver's collision rate above which a cell is flagged",
    )
    validate_video(cfg)


def validate_video(cfg: Mapping[str, Any]) -> None:
    """``video=N``: N >= 0 episodes per agent recorded in the headline scenario."""
    video = cfg.get("video", 0)
    if not isinstance(video, int) or isinstance(video, bool) or video < 0:
        raise EvaluationError(
            f"video={video!r} must be an integer >= 0 (episodes recorded per agent)"
        )
    if video == 0:
        return
    grid = cfg["eval"]
    if grid.get("headline") is None:
        raise EvaluationError(
            f"video={video} records the headline scenario, but eval.headline is null"
        )
    episodes = int(grid["episodes_per_scenario"])
    if video > episodes:
        raise EvaluationError(
            f"video={video} is more than the headline's eval.episodes_per_scenario={episodes}"
        )
    if importlib.util.find_spec("moviepy") is None:
        raise EvaluationError(
            f"video={video} needs moviepy (gymnasium's RecordVideo writes MP4 with it): "
            "pip install -e '.[video]'"
        )


def validate_rule_shield(cfg: Mapping[str, Any]) -> None:
    """``shield@rule_shield=<name>``: a registered shield (:mod:`safelane.registry`) with its own
    arguments, and a rule baseline that acts through the env's actions."""
    shield = cfg.get("rule_shield")
    if not SHIELDS.enabled(shield):
        return
    try:
        shield_class, settings = SHIELDS.resolve(shield)
    except ValueError as error:
        raise EvaluationError(f"rule_shield.{error}") from None
    allowed = arguments(shield_class, exclude=("lanes_count", "num_actions"))
    unknown = sorted(set(settings) - set(allowed))
    if unknown:
        raise EvaluationError(
            f"rule_shield.{unknown[0]} is not a known setting: must be one of {allowed}"
        )
    policies = list(cfg["eval"].get("rule_policies") or []) if cfg.get("include_rule_based") else []
    maskable = [p for p in policies if not getattr(RULE_POLICY_CLASSES[p], "drives_itself", False)]
    if not maskable:
        raise EvaluationError(
            f"shield@rule_shield: no rule baseline to shield (include_rule_based="
            f"{cfg.get('include_rule_based')}, eval.rule_policies={policies}; idm_mobil drives "
            "itself): add keep_lane or mobil, or drop the rule shield"
        )


def episodes_in(grid: Mapping[str, Any], scenario: str | None) -> int:
    """Episodes per cell: ``episodes_per_scenario`` in a named scenario, ``episodes_per_cell`` in
    a grid cell (``scenario`` None)."""
    key = "episodes_per_cell" if scenario is None else "episodes_per_scenario"
    return int(grid[key])


def evaluation_seeds(grid: Mapping[str, Any], episodes: int | None = None) -> list[int]:
    """Episode ``i`` of every cell and scenario is seeded with ``seed_base + i``. Without
    ``episodes``: the seeds of the longest cell (every seed the evaluation uses)."""
    if episodes is None:
        episodes = int(grid["episodes_per_cell"])
        if grid.get("scenarios"):
            episodes = max(episodes, int(grid["episodes_per_scenario"]))
    base = int(grid["seed_base"])
    return [base + i for i in range(int(episodes))]


def training_seeds(train_cfg: Mapping[str, Any]) -> set[int]:
    """The env seeds a training run used: ``seed`` (training env) and ``seed +
    greedy_eval.seed_offset + i`` for each of its ``greedy_eval.episodes`` in-training episodes."""
    seed = int(train_cfg["seed"])
    train_eval = train_cfg.get("greedy_eval", {})
    offset = train_eval.get("seed_offset")
    if offset is None:
        return {seed}
    return {seed} | {seed + int(offset) + i for i in range(int(train_eval.get("episodes", 1)))}


def check_disjoint_seeds(
    eval_seeds: Iterable[int], agents: Iterable[tuple[str, Mapping[str, Any]]]
) -> None:
    """Raises :class:`EvaluationError` if an evaluation seed is a training seed of any agent
    (``agents``: ``(name, training config)`` pairs)."""
    eval_seeds = set(eval_seeds)
    for name, train_cfg in agents:
        overlap = sorted(eval_seeds & training_seeds(train_cfg))
        if overlap:
            raise EvaluationError(
                f"eval.seed_base: evaluation seeds {overlap} are training seeds of {name} "
                f"(seed={train_cfg['seed']}); choose a disjoint eval.seed_base"
            )
