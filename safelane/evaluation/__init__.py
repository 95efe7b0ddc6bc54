"""Evaluation of trained agents on unseen traffic with reward-independent safety metrics.

- :mod:`safelane.evaluation.config`: config checks, evaluation seeds and their disjointness from
  training seeds (no torch import: fast errors);
- :mod:`safelane.evaluation.runner`: loads checkpoints, drives every agent over the grid;
- :mod:`safelane.evaluation.metrics`: per-episode metrics, Wilson and bootstrap intervals;
- :mod:`safelane.evaluation.report`: ``episodes.csv``, ``report.md`` and the PNG plots;
- :mod:`safelane.evaluation.policies`: rule-based baselines (keep lane, IDM/MOBIL).

``python evaluate.py`` is the entry point.
"""

from safelane.evaluation.config import EvaluationError, validate_config

__all__ = ["EvaluationError", "evaluate", "validate_config"]


def evaluate(cfg, output_dir) -> str:
    """Loads the agents of ``cfg``, evaluates them over the grid and writes the reports into
    ``output_dir``; returns the agents x metrics Markdown table."""
    from safelane.evaluation.report import write_reports
    from safelane.evaluation.runner import evaluate_agents, load_agents, rule_agents

    validate_config(cfg)
    agents = load_agents(cfg.get("checkpoint"), cfg.get("sweep_dir"))
    if cfg.get("include_rule_based"):
        agents += rule_agents(cfg["eval"].get("rule_policies") or [], agents[0])
    rows = evaluate_agents(cfg, agents)
    return write_reports(rows, agents, cfg, output_dir)
