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
from torchrl.envs import ExplorationType, set_exploration_type

from safelane.agent import make_actor
from safelane.checkpoint import CheckpointManager, load_checkpoint
from safelane.env import make_env
from safelane.evaluation.config import (
    EvaluationError,
    check_disjoint_seeds,
    evaluation_seeds,
)
from safelane.evaluation.metrics import episode_metrics
from safelane.evaluation.policies import RULE_POLICY_CLASSES


@dataclass
class Agent:
    """One agent to evaluate: a trained checkpoint, or a rule-based policy (``rule``)."""

    group: str  # experiment_name, or rule_<policy>
    training_seed: int | None
    config: dict  # the resolved training config (rule-based: the reference agent's)
    checkpoint: Path | None = None
    state: dict | None = field(default=None, repr=False)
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
    (raises ``CheckpointError`` for a missing, truncated or corrupt file)."""
    paths = [Path(checkpoint)] if checkpoint is not None else find_checkpoints(sweep_dir)
    agents = []
    for path in paths:
        state = load_checkpoint(path)
        config = state["config"]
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
    observation_size = int(env.observation_spec["observation"].shape[-1])
    num_actions = int(env.action_spec.shape[-1])
    if int(state["observation_size"]) != observation_size:
        raise EvaluationError(
            f"checkpoint {agent.checkpoint}: observation size {state['observation_size']} does not "
            f"match the evaluation env's {observation_size} (env.observation_vehicles)"
        )
    if int(state["num_actions"]) != num_actions:
        raise EvaluationError(
            f"checkpoint {agent.checkpoint}: {state['num_actions']} actions do not match the "
            f"evaluation env's {num_actions} (env.actions)"
        )
    actor = make_actor(agent.config["agent"], observation_size, env.action_spec)
    try:
        actor.load_state_dict(state["actor"])
    except RuntimeError as error:
        first = str(error).strip().splitlines()[0]
        raise EvaluationError(f"checkpoint {agent.checkpoint}: actor weights: {first}") from None
    actor.eval()
    return actor


def run_episode(env, policy, seed: int, max_steps: int, metrics_cfg: Mapping) -> dict[str, float]:
    """One greedy episode seeded with ``seed``; its metrics."""
    env.set_seed(int(seed))
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        rollout = env.rollout(int(max_steps), policy, break_when_any_done=True)
    last = rollout["next"][-1]
    keys = [k for k in last.keys() if isinstance(k, str) and k.startswith("episode_")]  # noqa: SIM118 (iterating a TensorDict walks its batch)
    values = {key: float(last[key].reshape(-1)[0]) for key in keys}
    step_duration = 1.0 / float(env_policy_frequency(env))
    return episode_metrics(
        values, step_duration, metrics_cfg["ttc_thresholds"], metrics_cfg["headway_thresholds"]
    )


def env_policy_frequency(env) -> float:
    return float(env.base_env._env.unwrapped.config["policy_frequency"])


def evaluate_agents(cfg: Mapping[str, Any], agents: list[Agent], log=print) -> list[dict]:
    """Every agent on every cell, ``episodes_per_cell`` seeded episodes each: one row per episode."""
    grid = cfg["eval"]
    seeds = evaluation_seeds(grid)
    check_disjoint_seeds(seeds, [(a.name, a.config) for a in agents if a.rule is None])
    metrics_cfg = {
        "ttc_thresholds": [float(t) for t in grid["metrics"]["ttc_thresholds"]],
        "headway_thresholds": [float(t) for t in grid["metrics"]["headway_thresholds"]],
    }
    rows = []
    for agent in agents:
        cells = grid_cells(grid, agent.config["env"])
        for cell in cells:
            env_cfg = cell_env_config(agent.config["env"], cell, grid.get("env_overrides") or {})
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # gymnasium's env-checker chatter
                env = make_env(env_cfg, agent.config["reward"], metrics_cfg=metrics_cfg)
            try:
                policy = build_policy(agent, env)
                for seed in seeds:
                    metrics = run_episode(env, policy, seed, int(grid["max_steps"]), metrics_cfg)
                    if agent.rule is not None:
                        metrics["shaped_return"] = math.nan  # no reward of its own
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
