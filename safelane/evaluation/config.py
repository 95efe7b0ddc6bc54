"""Checks of the evaluation config that need no env (run first), and the evaluation seeds."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from safelane.evaluation.policies import RULE_POLICY_CLASSES


class EvaluationError(ValueError):
    """Bad evaluation input; the message is one line naming the key, value or problem."""


def _ints(name: str, values: Any) -> list[int]:
    try:
        return [int(v) for v in values]
    except (TypeError, ValueError):
        raise EvaluationError(f"{name}={values!r} must be a list of integers") from None


def validate_config(cfg: Mapping[str, Any]) -> None:
    """Raises :class:`EvaluationError` for a config that cannot give an evaluation."""
    checkpoint, sweep_dir = cfg.get("checkpoint"), cfg.get("sweep_dir")
    if checkpoint is None and sweep_dir is None:
        raise EvaluationError(
            "give checkpoint=<path to checkpoint_<frames>.pt> or sweep_dir=<training sweep dir>"
        )
    if checkpoint is not None and sweep_dir is not None:
        raise EvaluationError(
            f"give checkpoint or sweep_dir, not both (checkpoint={checkpoint}, sweep_dir={sweep_dir})"
        )
    grid = cfg["eval"]
    episodes = grid.get("episodes_per_cell")
    if not isinstance(episodes, int) or isinstance(episodes, bool) or episodes < 1:
        raise EvaluationError(f"eval.episodes_per_cell={episodes!r} must be a positive integer")
    densities = list(grid.get("densities") or [])
    if not densities:
        raise EvaluationError("eval.densities is empty: the evaluation grid has no cell")
    for density in densities:
        if not isinstance(density, (int, float)) or isinstance(density, bool) or density <= 0:
            raise EvaluationError(f"eval.densities: {density!r} is not a positive number")
    lanes = _ints("eval.lanes", grid.get("lanes") or [])
    if not lanes:
        raise EvaluationError("eval.lanes is empty: the evaluation grid has no cell")
    if any(n < 1 for n in lanes):
        raise EvaluationError(f"eval.lanes={lanes} must hold positive lane counts")
    _ints("eval.seed_base", [grid.get("seed_base")])
    for policy in grid.get("rule_policies") or []:
        if policy not in RULE_POLICY_CLASSES:
            raise EvaluationError(
                f"eval.rule_policies: unknown policy {policy!r} (one of {list(RULE_POLICY_CLASSES)})"
            )
    report = grid["report"]
    if not 0 < float(report["confidence"]) < 1:
        raise EvaluationError(f"eval.report.confidence={report['confidence']} must be in (0, 1)")
    if int(report["block_episodes"]) < 1:
        raise EvaluationError(f"eval.report.block_episodes={report['block_episodes']} must be >= 1")


def evaluation_seeds(grid: Mapping[str, Any]) -> list[int]:
    """Episode ``i`` of every cell is seeded with ``seed_base + i``."""
    base = int(grid["seed_base"])
    return [base + i for i in range(int(grid["episodes_per_cell"]))]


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
