"""Loads agents from checkpoints and drives them, greedily, over the evaluation grid.

Each episode is a pure function of (checkpoint, cell, evaluation seed): ``env.set_seed(seed)``
before every rollout, a deterministic policy, and evaluation seeds disjoint from every agent's
training seeds. Every agent (and the rule-based baselines) meets the same seeds in every cell.
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from safelane import metrics as episode
from safelane.checkpoint import AgentFile, CheckpointManager, load_agent
from safelane.env import action_mask_key, make_env, observation_shape, step_duration
from safelane.evaluation.config import (
    EvaluationError,
    check_disjoint_seeds,
    evaluation_seeds,
)
from safelane.evaluation.policies import RULE_POLICY_CLASSES
from safelane.policy import build_actor
from safelane.rollout import greedy_episode


@dataclass
class Agent:
    """One agent to evaluate: a trained checkpoint, or a rule-based policy (``rule``)."""

    group: str  # experiment_name, or rule_<policy>
    training_seed: int | None
    config: dict  # the resolved training config (rule-based: the reference agent's)
    checkpoint: Path | None = None
    state: AgentFile | None = field(default=None, repr=False)
    rule: str | None = None

    @property
    def name(self) -> str:
        if self.rule is not None:
            return self.group
        return f"{self.group} (seed {self.training_seed}, {self.checkpoint})"

    @property
    def run_dir(self) -> Path | None:
        """The training run directory (holds ``episodes.csv`` and ``checkpoints/``)."""
        return None if self.checkpoint is None else self.checkpoint.parent.parent


@dataclass(frozen=True)
class Cell:
    density: float
    vehicles: int
    lanes: int


def find_checkpoints(sweep_dir: str | Path) -> list[Path]:
    """The latest ``checkpoint_<frames>.pt`` of every ``checkpoints/`` folder below ``sweep_dir``."""
    sweep_dir = Path(sweep_dir)
    if not sweep_dir.is_dir():
        raise EvaluationError(f"sweep_dir={sweep_dir}: not a directory")
    found = []
    for folder in sorted(p for p in sweep_dir.rglob("checkpoints") if p.is_dir()):
        latest = CheckpointManager(folder).latest()
        if latest is not None:
            found.append(latest)
    if not found:
        raise EvaluationError(
            f"sweep_dir={sweep_dir}: no checkpoints/checkpoint_<frames>.pt below it (empty sweep)"
        )
    return found


def load_agents(checkpoint: str | None, sweep_dir: str | None) -> list[Agent]:
    """The trained agents of ``checkpoint=`` or ``sweep_dir=``, grouped by ``experiment_name``
    (raises ``CheckpointError`` for a missing, truncated, corrupt or unsafe file)."""
    paths = [Path(checkpoint)] if checkpoint is not None else find_checkpoints(sweep_dir)
    agents = []
    for path in paths:
        state = load_agent(path)
        config = state.config
        agents.append(
            Agent(
                group=str(config.get("experiment_name", "agent")),
                training_seed=int(config["seed"]),
                config=config,
                checkpoint=path,
                state=state,
            )
        )
    return sorted(agents, key=lambda a: (a.group, a.training_seed, str(a.checkpoint)))


def rule_agents(policies, reference: Agent) -> list[Agent]:
    """Rule-based baselines, on the reference agent's training env."""
    return [
        Agent(group=f"rule_{policy}", training_seed=None, config=reference.config, rule=policy)
        for policy in policies
    ]


def grid_cells(grid: Mapping[str, Any], env_cfg: Mapping[str, Any]) -> list[Cell]:
    """Density x lane count; ``vehicles_count`` scales with the density from the training env's
    count (``count x density / training density``)."""
    count, density = int(env_cfg["vehicles_count"]), float(env_cfg["vehicles_density"])
    cells = []
    for d in grid["densities"]:
        vehicles = max(1, round(count * float(d) / density))
        cells.extend(Cell(float(d), vehicles, int(lanes)) for lanes in grid["lanes"])
    return cells


def cell_env_config(env_cfg: Mapping[str, Any], cell: Cell, overrides: Mapping) -> dict:
    out = copy.deepcopy(dict(env_cfg))
    out.update(copy.deepcopy(dict(overrides)))
    out.update(vehicles_density=cell.density, vehicles_count=cell.vehicles, lanes_count=cell.lanes)
    return out


def build_policy(agent: Agent, env):
    """The agent's greedy policy on ``env``; checks the checkpoint fits the env."""
    if agent.rule is not None:
        return RULE_POLICY_CLASSES[agent.rule](env)
    state = agent.state
    shape, num_actions = observation_shape(env), int(env.action_spec.shape[-1])
    if tuple(state.observation_shape) != shape:
        raise EvaluationError(
            f"checkpoint {agent.checkpoint}: observation shape {list(state.observation_shape)} "
            f"does not match the evaluation env's {list(shape)} (env.observation_vehicles)"
        )
    if state.num_actions != num_actions:
        raise EvaluationError(
            f"checkpoint {agent.checkpoint}: {state.num_actions} actions do not match the "
            f"evaluation env's {num_actions} (env.actions)"
        )
    return build_actor(state, action_mask_key=action_mask_key(env))


def run_episode(env, policy, seed: int, max_steps: int, table, seconds_per_step: float):
    """One greedy episode seeded with ``seed``; its metrics (float64, as floats)."""
    last = greedy_episode(env, policy, seed, max_steps)
    values = episode.compute(table, last, seconds_per_step, dtype=torch.float64)
    return {name: float(value) for name, value in values.items()}


def evaluate_agents(cfg: Mapping[str, Any], agents: list[Agent], log=print) -> list[dict]:
    """Every agent on every cell, ``episodes_per_cell`` seeded episodes each: one row per episode."""
    grid, metrics_cfg = cfg["eval"], cfg["metrics"]
    seeds = evaluation_seeds(grid)
    check_disjoint_seeds(seeds, [(a.name, a.config) for a in agents if a.rule is None])
    table = [m for m in episode.episode_metrics(metrics_cfg) if m.label is not None]
    rows = []
    for agent in agents:
        cells = grid_cells(grid, agent.config["env"])
        for cell in cells:
            env_cfg = cell_env_config(agent.config["env"], cell, grid.get("env_overrides") or {})
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # gymnasium's env-checker chatter
                env = make_env(
                    env_cfg,
                    agent.config["reward"],
                    metrics_cfg,
                    shield_cfg=agent.config.get("shield"),
                )
            try:
                policy = build_policy(agent, env)
                for seed in seeds:
                    metrics = run_episode(
                        env, policy, seed, int(grid["max_steps"]), table, step_duration(env_cfg)
                    )
                    if agent.rule is not None:
                        metrics[episode.SHAPED_RETURN] = math.nan  # no reward of its own
                    rows.append(
                        {
                            "group": agent.group,
                            "training_seed": agent.training_seed,
                            "checkpoint": "" if agent.checkpoint is None else str(agent.checkpoint),
                            "density": cell.density,
                            "vehicles": cell.vehicles,
                            "lanes": cell.lanes,
                            "eval_seed": seed,
                            **metrics,
                        }
                    )
            finally:
                env.close()
        log(f"evaluated {agent.name}: {len(cells)} cells x {len(seeds)} episodes")
    return rows
