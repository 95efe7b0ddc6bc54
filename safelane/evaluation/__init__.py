"""Evaluation of trained agents on unseen traffic with reward-independent safety metrics.

- :mod:`safelane.evaluation.config`: config checks, evaluation seeds and their disjointness from
  training seeds;
- :mod:`safelane.evaluation.groups`: which runs are one agent (config minus seed), group names;
- :mod:`safelane.evaluation.runner`: loads checkpoints, drives every agent over the named
  scenarios and the grid;
- :mod:`safelane.evaluation.metrics`: t-intervals over seeds (Welch's for a difference), Wilson
  and bootstrap intervals over episodes, the exact permutation test;
- :mod:`safelane.evaluation.report`: ``episodes.csv``, ``report.md`` and the PNG plots;
- :mod:`safelane.evaluation.policies`: rule-based baselines (keep lane, MOBIL lane changes, and
  the reference driver: highway-env's IDM + MOBIL);
- :mod:`safelane.evaluation.peers`: peers trained outside SafeLane (highway-env's SB3 DQN
  recipe, ``benchmarks/peer_sb3.py``) as policies on the same episodes;
- :mod:`safelane.evaluation.video`: MP4 videos of headline episodes (``video=N``).

``python evaluate.py`` is the entry point.
"""

import shutil
import tempfile
from pathlib import Path

from safelane.evaluation.config import EvaluationError, check_output_dir, validate_config
from safelane.evaluation.report import write_reports
from safelane.evaluation.runner import evaluate_agents, load_agents, load_peers, rule_agents

__all__ = ["EvaluationError", "evaluate", "validate_config"]


def evaluate(cfg, output_dir) -> str:
    """Loads the agents of ``cfg``, evaluates them over the scenarios and the grid and writes the
    reports (and ``video=N`` videos) into ``output_dir``; returns what ``evaluate.py`` prints:
    the headline scenario's table, then the grid's agents x metrics table."""
    validate_config(cfg)
    check_output_dir(output_dir, hydra_ok=True)  # evaluate.py checked it before Hydra wrote .hydra/
    agents = []
    if cfg.get("checkpoint") is not None or cfg.get("sweep_dir") is not None:
        agents = load_agents(cfg.get("checkpoint"), cfg.get("sweep_dir"))
    agents += load_peers(cfg.get("peers") or [], trusted=cfg.get("peers_trusted") is True)
    if cfg.get("include_rule_based"):
        policies = cfg["eval"].get("rule_policies") or []
        overrides, shield = cfg["eval"].get("env_overrides"), cfg.get("rule_shield")
        agents += rule_agents(policies, agents, overrides, shield)
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    videos = Path(tempfile.mkdtemp(prefix=".videos-", dir=output_dir))  # moved in with the reports
    try:
        rows = evaluate_agents(cfg, agents, video_dir=videos)
        return write_reports(rows, agents, cfg, output_dir, videos=videos)
    finally:
        shutil.rmtree(videos, ignore_errors=True)
