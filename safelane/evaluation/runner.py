"""Loads agents from checkpoints and drives them, greedily, over the named scenarios and the grid.

Each episode is a pure function of (checkpoint, cell, evaluation seed): ``env.set_seed(seed)``
before every rollout, a deterministic policy, and evaluation seeds disjoint from every agent's
training seeds. Every agent (and the rule-based baselines) meets the same seeds in every cell.
"""

from __future__ import annotations

import copy
import json
import math
import multiprocessing
import os
import re
import signal
import threading
import warnings
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from joblib.externals.loky import get_reusable_executor
from joblib.externals.loky.process_executor import TerminatedWorkerError

from safelane import metrics as episode
from safelane.checkpoint import AgentFile, CheckpointManager, load_agent
from safelane.env import (
    SUB_ENV_KEYS,
    action_mask_key,
    make_env,
    observation_shape,
    step_duration,
)
from safelane.evaluation.config import (
    GRID,
    EvaluationError,
    check_disjoint_seeds,
    episodes_in,
    evaluation_seeds,
)
from safelane.evaluation.groups import agent_settings, distinct_names, settings_key
from safelane.evaluation.peers import PeerPolicy, load_model, peer_group, read_peer
from safelane.evaluation.policies import RULE_POLICY_CLASSES, RowPolicies, ShieldedRulePolicy
from safelane.evaluation.video import make_video_env, video_name
from safelane.policy import build_actor
from safelane.registry import SHIELDS
from safelane.rollout import greedy_episode, greedy_episodes
from safelane.torchrl_access import sub_envs
from safelane.validation import ConfigError, check_env_bounds

#: Env keys that do not make two training envs different for a rule-based baseline: the
#: simulation is bit-identical either way, the safety features only feed the (agent's) reward
#: and the metrics, whose settings the evaluation fixes (``eval.features``), and the evaluation
#: always builds one env, whatever ``env.num_envs`` the training collected from.
RULE_ENV_IGNORED = ("env.fast_sim", "env.features", "env.num_envs")


@dataclass
class Agent:
    """One agent to evaluate: a trained checkpoint, a rule-based policy (``rule``), or a peer
    trained outside SafeLane (``peer``: its SB3 model, :mod:`~.peers`)."""

    group: (
        str  # experiment_name [+ differing keys], rule_<policy> [+ differing env keys], peer_<name>
    )
    training_seed: int | None
    config: (
        dict  # the resolved training config (rule-based: the reference agent's; peer: peer.json)
    )
    checkpoint: Path | None = None  # a peer: its model.zip
    state: AgentFile | None = field(default=None, repr=False)
    rule: str | None = None
    peer: Any = field(default=None, repr=False)

    @property
    def name(self) -> str:
        if self.rule is not None:
            return self.group
        return f"{self.group} (seed {self.training_seed}, {self.checkpoint})"

    @property
    def slug(self) -> str:
        """A file-name-safe name, distinct per agent and seed (its video folder)."""
        name = self.group if self.rule is not None else f"{self.group}_seed{self.training_seed}"
        return re.sub(r"[^A-Za-z0-9.-]+", "_", name).strip("_")

    @property
    def run_dir(self) -> Path | None:
        """The training run directory (holds ``episodes.csv`` and ``checkpoints/``); None for a
        rule-based policy and a peer (no SafeLane training log)."""
        if self.checkpoint is None or self.peer is not None:
            return None
        return self.checkpoint.parent.parent


@dataclass(frozen=True)
class Cell:
    """Where episodes are run: a grid cell (density x lanes on the agent's training env) or a
    named scenario (``fixed``: every env key it sets, :data:`~.config.SCENARIO_KEYS`)."""

    density: float
    vehicles: int
    lanes: int
    scenario: str = GRID
    fixed: tuple[tuple[str, Any], ...] = ()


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
    """The trained agents of ``checkpoint=`` or ``sweep_dir=``, grouped by their training config
    minus the seed and the keys that do not change the agent (:mod:`~.groups`).

    Two runs with the same config and seed are refused: training is deterministic, so they are
    the same agent twice, not two seeds. Raises ``CheckpointError`` for a missing, truncated,
    corrupt or unsafe file.
    """
    paths = [Path(checkpoint)] if checkpoint is not None else find_checkpoints(sweep_dir)
    states = [load_agent(path) for path in paths]
    settings = [agent_settings(state.config) for state in states]
    keys = [settings_key(s) for s in settings]
    seen: dict[tuple[str, int], Path] = {}
    for path, state, key in zip(paths, states, keys, strict=True):
        seed = int(state.config["seed"])
        if (key, seed) in seen:
            raise EvaluationError(
                f"runs {seen[key, seed]} and {path} have the same training config and seed "
                f"{seed}: the same agent twice (training is deterministic), not two seeds; "
                "evaluate one of them"
            )
        seen[key, seed] = path
    groups = list(dict.fromkeys(keys))
    group_settings = [settings[keys.index(k)] for k in groups]
    bases = [str(s.get("experiment_name", "agent")) for s in group_settings]
    names = dict(zip(groups, distinct_names(bases, group_settings), strict=True))
    agents = [
        Agent(
            group=names[key],
            training_seed=int(state.config["seed"]),
            config=state.config,
            checkpoint=path,
            state=state,
        )
        for path, state, key in zip(paths, states, keys, strict=True)
    ]
    return sorted(agents, key=lambda a: (a.group, a.training_seed, str(a.checkpoint)))


def load_peers(paths: Sequence[str], trusted: bool = False) -> list[Agent]:
    """The peers of ``peers=[...]`` (:mod:`~.peers`: SB3 models written by
    ``benchmarks/peer_sb3.py``); two with the same group and training seed are refused.
    ``trusted`` (``peers_trusted=true``): SB3's own loader, which unpickles the files' objects;
    otherwise nothing is unpickled (:func:`~.peers.load_model`)."""
    agents, seen = [], {}
    for path in paths:
        model_path, meta = read_peer(path)
        group, seed = peer_group(meta), int(meta["seed"])
        if (group, seed) in seen:
            raise EvaluationError(
                f"peers {seen[group, seed]} and {model_path} are both {group} with training seed "
                f"{seed}: the same peer twice, not two seeds; evaluate one of them"
            )
        seen[group, seed] = model_path
        agents.append(
            Agent(
                group=group,
                training_seed=seed,
                config=meta,
                checkpoint=model_path,
                peer=load_model(model_path, meta, trusted=trusted),
            )
        )
    return sorted(agents, key=lambda a: (a.group, a.training_seed, str(a.checkpoint)))


def rule_agents(
    policies: Sequence[str],
    trained: Sequence[Agent],
    overrides: Mapping | None = None,
    shield: Mapping | None = None,
) -> list[Agent]:
    """Rule-based baselines, one per policy and distinct training env among ``trained`` (after
    ``eval.env_overrides``); with several envs, each is named by the env keys that differ.

    With an action ``shield`` (a ``conf/shield/`` config of a ``kind`` but ``none``), every policy that
    acts through the env's actions is also evaluated under it, as ``rule_<policy>+shield``
    (``idm_mobil`` drives itself: no shield can mask it)."""
    envs: dict[str, tuple[dict, Agent]] = {}
    for agent in trained:
        env = copy.deepcopy({**agent.config["env"], **dict(overrides or {})})
        settings = agent_settings({"env": env}, dropped=RULE_ENV_IGNORED)
        envs.setdefault(settings_key(settings), (settings, agent))
    entries = list(envs.values())
    suffixes = [
        name.removeprefix("rule")
        for name in distinct_names(["rule"] * len(entries), [s for s, _ in entries])
    ]
    shields = [("", None)]
    if SHIELDS.enabled(shield):
        shields.append(("+shield", dict(shield)))
    return [
        Agent(
            group=f"rule_{policy}{tag}{suffix}",
            training_seed=None,
            config={**ref.config, "shield": copy.deepcopy(shield_cfg)},  # not the agent's own
            rule=policy,
        )
        for tag, shield_cfg in shields
        for policy in policies
        if shield_cfg is None or not getattr(RULE_POLICY_CLASSES[policy], "drives_itself", False)
        for (_, ref), suffix in zip(entries, suffixes, strict=True)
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


def scenario_cells(grid: Mapping[str, Any]) -> list[Cell]:
    """The named scenarios (``eval.scenarios``), the headline first: the same for every agent."""
    scenarios = dict(grid.get("scenarios") or {})
    headline = grid.get("headline")
    names = sorted(scenarios, key=lambda name: name != headline)  # stable: config order otherwise
    return [
        Cell(
            density=float(scenarios[name]["vehicles_density"]),
            vehicles=int(scenarios[name]["vehicles_count"]),
            lanes=int(scenarios[name]["lanes_count"]),
            scenario=str(name),
            fixed=tuple(sorted(dict(scenarios[name]).items())),
        )
        for name in names
    ]


def cell_env_config(
    env_cfg: Mapping[str, Any],
    cell: Cell,
    overrides: Mapping,
    features: Mapping | None = None,
) -> dict:
    """The agent's training env, then ``eval.env_overrides``, then what the cell fixes (a
    scenario's keys; a grid cell's density, vehicle and lane counts), then ``eval.features`` over
    the safety-feature settings."""
    out = copy.deepcopy(dict(env_cfg))
    out.update(copy.deepcopy(dict(overrides)))
    out.update(dict(cell.fixed))
    out.update(vehicles_density=cell.density, vehicles_count=cell.vehicles, lanes_count=cell.lanes)
    if features:
        out["features"] = dict(out["features"], **dict(features))
    return out


def check_features(agent: Agent, features: Mapping[str, Any]) -> None:
    """An action shield reads the safety features, so evaluation features that differ from the
    agent's own would change its behaviour, not only its metrics: refused."""
    if agent.rule is not None or not SHIELDS.enabled(agent.config.get("shield")):
        return
    own = agent.config["env"]["features"]
    changed = sorted(k for k, v in features.items() if own.get(k) != v)
    if changed:
        raise EvaluationError(
            f"{agent.name} has an action shield, which reads the safety features: eval.features "
            f"would change its {changed}; set eval.features to its env.features"
        )


def check_cell_bounds(agent: Agent, grid: Mapping[str, Any]) -> None:
    """Every env an agent from a file is driven on stays within the loaded-config bounds: a grid
    cell scales the file's vehicle count by the density, so a tiny density in the file would
    make the cells' traffic huge."""
    if agent.rule is not None:
        return
    overrides, features = grid.get("env_overrides") or {}, grid.get("features")
    for cell in scenario_cells(grid) + grid_cells(grid, agent.config["env"]):
        env_cfg = cell_env_config(agent.config["env"], cell, overrides, features)
        try:
            check_env_bounds(env_cfg)
        except ConfigError as error:
            raise EvaluationError(f"{agent.name}: its {cell.scenario} env: {error}") from None


def build_policy(agent: Agent, env):
    """The agent's greedy policy on ``env`` (batched: one rule or peer policy per sub-env);
    checks the checkpoint fits the env."""
    if agent.rule is not None or agent.peer is not None:
        mask_key = action_mask_key(env)
        subs = sub_envs(env)
        if len(subs) == 1:
            return _own_policy(agent, env, mask_key)
        return RowPolicies(_own_policy(agent, sub, mask_key) for sub in subs)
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


def _own_policy(agent: Agent, env, mask_key: str | None):
    """A rule baseline's or a peer's policy, deciding for the one simulator under ``env``."""
    if agent.rule is not None:
        rule = RULE_POLICY_CLASSES[agent.rule](env)
        return rule if mask_key is None else ShieldedRulePolicy(rule, mask_key)
    return PeerPolicy(env, agent.peer, agent.config["observation"], name=agent.name)


def episode_values(last, table, seconds_per_step: float) -> dict[str, float]:
    """The metrics of an episode from its last step (float64, as floats)."""
    values = episode.compute(table, last, seconds_per_step, dtype=torch.float64)
    return {name: float(value) for name, value in values.items()}


def run_episode(env, policy, seed: int, max_steps: int, table, seconds_per_step: float):
    """One greedy episode seeded with ``seed``; its metrics."""
    return episode_values(greedy_episode(env, policy, seed, max_steps), table, seconds_per_step)


def run_episodes(env, policy, seeds, max_steps: int, table, seconds_per_step: float):
    """One greedy episode per seed: :func:`run_episode` one after the other, or together on a
    batched env with one sub-env per seed (the same metrics)."""
    lasts = greedy_episodes(env, policy, seeds, max_steps)
    return [episode_values(last, table, seconds_per_step) for last in lasts]


def make_cell_env(
    agent: Agent,
    env_cfg: dict,
    metrics_cfg,
    video: tuple[Path, int, str] | None,
    num_envs: int = 1,
    sub_env_cfgs: Sequence[Mapping[str, Any]] | None = None,
):
    """The agent's env for one cell, batching ``num_envs`` simulations (or one per
    ``sub_env_cfgs`` entry: cells that differ only in their traffic, ``make_env``'s
    :data:`~safelane.env.SUB_ENV_KEYS`); ``video=(folder, episodes, prefix)`` records the first
    ``episodes`` episodes (:mod:`~.video`; one simulation)."""
    shield = agent.config.get("shield")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium's env-checker chatter
        if video is None:
            return make_env(
                env_cfg,
                agent.config["reward"],
                metrics_cfg,
                shield_cfg=shield,
                num_envs=num_envs,
                sub_env_cfgs=sub_env_cfgs,
            )
        folder, episodes, prefix = video
        return make_video_env(
            env_cfg, agent.config["reward"], metrics_cfg, folder, episodes, prefix, shield
        )


def batch_key(env_cfg: Mapping[str, Any]) -> str:
    """Cells whose env configs have the same key run their episodes in the same batches: they
    differ only in :data:`~safelane.env.SUB_ENV_KEYS` (a grid column's densities, and a scenario
    whose other keys equal the training env's)."""
    return json.dumps(
        {k: v for k, v in env_cfg.items() if k not in SUB_ENV_KEYS}, sort_keys=True, default=str
    )


def run_batch(agent: Agent, env_cfgs, seeds, metrics_cfg, grid, table, video=None) -> list:
    """The metrics of one episode per seed: with one config, on one env, one after the other
    (recording with ``video``); with one config per seed, on one batched env of one simulation
    per episode, seed ``i`` on ``env_cfgs[i]`` (the same metrics either way)."""
    env_cfg = env_cfgs[0]
    if len(env_cfgs) == 1:
        env = make_cell_env(agent, env_cfg, metrics_cfg, video)
    else:
        env = make_cell_env(agent, env_cfg, metrics_cfg, None, sub_env_cfgs=env_cfgs)
    try:
        policy = build_policy(agent, env)
        return run_episodes(
            env, policy, list(seeds), int(grid["max_steps"]), table, step_duration(env_cfg)
        )
    finally:
        if not env.is_closed:  # a batched env that never started is closed already
            env.close()  # RecordVideo writes the last video on close


def evaluate_agents(
    cfg: Mapping[str, Any], agents: list[Agent], video_dir: Path | None = None, log=print
) -> list[dict]:
    """Every agent on every scenario and grid cell, seeded episodes: one row per episode.

    With ``video_dir`` and ``cfg["video"] = N > 0``, the first N episodes of each agent in the
    headline scenario are recorded into ``video_dir/<agent>/``; their rows name the file
    (``video``, relative to the report folder, which holds ``videos/``).

    ``cfg["workers"] = W > 1`` runs the agents' batches (:func:`agent_jobs`) in W processes (one
    torch thread each; ``auto``: :func:`worker_count`), the largest first, so that the processes
    finish together whatever each agent costs. An episode is a pure function of the agent and its
    seed, so the rows are the same, in the same order, as with one worker.
    """
    grid = cfg["eval"]
    check_disjoint_seeds(
        evaluation_seeds(grid), [(a.name, a.config) for a in agents if a.rule is None]
    )
    features = dict(grid.get("features") or {})
    for agent in agents:
        check_features(agent, features)  # every refusal before the first episode
        check_cell_bounds(agent, grid)
    per_agent = []
    plans = [agent_jobs(cfg, agent, video_dir) for agent in agents]
    # (agent, job): recording jobs first (one env, one episode after the other), then by size
    order = sorted(
        ((a, j) for a, (_, jobs) in enumerate(plans) for j in range(len(jobs))),
        key=lambda aj: (not plans[aj[0]][1][aj[1]].video, -len(plans[aj[0]][1][aj[1]].seeds)),
    )
    results: list[dict] = [{} for _ in agents]  # per agent: (cell index, seed) -> metrics
    left = [len(jobs) for _, jobs in plans]
    logged = 0
    workers = min(worker_count(cfg, agents), len(order))
    if workers <= 1:  # one process (or a single batch): no process to start
        for agent in agents:
            per_agent.append(evaluate_agent(cfg, agent, video_dir))
            log(f"evaluated {agent.name}: {len(per_agent[-1])} episodes")
        return [row for rows in per_agent for row in rows]
    fork = _can_fork()
    log(f"{len(order)} batches in {workers} processes ({'forked' if fork else 'fresh'})")

    def collect(done: tuple[int, int, list[dict]]) -> None:
        nonlocal logged
        a, j, episodes = done
        results[a].update(zip(plans[a][1][j].keys, episodes, strict=True))
        left[a] -= 1
        while logged < len(agents) and not left[logged]:  # in the agents' order
            per_agent.append(agent_rows(agents[logged], plans[logged][0], results[logged]))
            log(f"evaluated {agents[logged].name}: {len(per_agent[-1])} episodes")
            logged += 1

    _run_in_processes(workers, fork, (cfg, agents, plans), order, collect)
    return [row for rows in per_agent for row in rows]


#: What forked workers read their batches from (set before they are forked): ``(cfg, agents,
#: plans)``. Only each batch's ``(agent, job)`` indices travel to them, no agent is pickled.
_FORKED_WORK: tuple | None = None


def _run_forked(aj: tuple[int, int]) -> tuple[int, int, list[dict]]:
    cfg, agents, plans = _FORKED_WORK
    a, j = aj
    return a, j, run_job(cfg, agents[a], plans[a][1][j])


def _run_task(task) -> tuple[int, int, list[dict]]:
    a, j, cfg, agent, job = task
    return a, j, run_job(cfg, agent, job)


def _run_in_processes(workers: int, fork: bool, work, order, collect) -> None:
    """Every batch ``(a, j)`` of ``order`` (of ``work = (cfg, agents, plans)``) in ``workers``
    processes, dispatched in that order; ``collect`` gets each result as it completes. The
    processes are forked from this one (they start with its imports and agents, in
    milliseconds) or, with ``fork`` false, loky's fresh interpreters (~6 s of imports each,
    every batch sent with its agent). An error, a worker that dies or Ctrl-C stops them all at
    once."""
    global _FORKED_WORK
    if fork:
        _FORKED_WORK = work
        context = multiprocessing.get_context("fork")
        pool = ProcessPoolExecutor(workers, mp_context=context, initializer=_forked_worker)
        futures = []
        try:
            futures = [pool.submit(_run_forked, aj) for aj in order]
            for future in as_completed(futures):
                collect(future.result())
        except BaseException as error:
            for future in futures:
                future.cancel()
            for process in list((getattr(pool, "_processes", None) or {}).values()):
                process.terminate()  # a running batch too: the pool has no public way
            if isinstance(error, BrokenProcessPool):
                raise EvaluationError(
                    "an evaluation worker process died (killed, e.g. out of memory?); no report "
                    "written"
                ) from None
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
            _FORKED_WORK = None
        return
    cfg, agents, plans = work
    executor = get_reusable_executor(workers, initializer=_one_thread)
    futures = []
    try:
        futures = [
            executor.submit(_run_task, (a, j, cfg, agents[a], plans[a][1][j])) for a, j in order
        ]
        for future in as_completed(futures):
            collect(future.result())
    except BaseException as error:
        for future in futures:
            future.cancel()
        executor.shutdown(wait=True, kill_workers=True)
        if isinstance(error, TerminatedWorkerError):
            raise EvaluationError(
                "an evaluation worker process died (killed, e.g. out of memory?); no report written"
            ) from None
        raise


def _forked_worker() -> None:
    _one_thread()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops the pool


def _one_thread() -> None:
    torch.set_num_threads(1)  # as evaluate.py: small batches, one core per worker


def _can_fork() -> bool:
    """Whether this process runs no Python thread but its main one (as ``evaluate.py``): forking
    a process with other Python threads (a test runner's, a logger's) can copy a lock that one of
    them holds. The native pools (numpy's BLAS threads, torch's at one thread) are fork-aware."""
    if os.name != "posix" or "fork" not in multiprocessing.get_all_start_methods():
        return False
    return threading.active_count() == 1


#: ``workers: auto`` evaluates in parallel only when each agent has at least this many episodes:
#: a default-grid episode takes ~0.5 s (highway-v0, fast sim), a worker forked from evaluate.py
#: starts in milliseconds, a fresh one pays ~6 s of imports.
AUTO_WORKERS_MIN_EPISODES = 50


def worker_count(cfg: Mapping[str, Any], agents: Sequence[Agent]) -> int:
    """How many processes run the agents' batches: ``workers``, or for ``auto`` one per CPU core
    this process may use when every agent has :data:`AUTO_WORKERS_MIN_EPISODES` episodes (else
    1); one without agents."""
    workers = cfg.get("workers") or 1
    if workers == "auto":
        grid = cfg["eval"]
        episodes = len(scenario_cells(grid)) * episodes_in(grid, "scenario") + len(
            grid["densities"]
        ) * len(grid["lanes"]) * episodes_in(grid, None)
        workers = len(os.sched_getaffinity(0)) if episodes >= AUTO_WORKERS_MIN_EPISODES else 1
    return max(1, int(workers)) if agents else 1


@dataclass
class Job:
    """One batch of an agent's episodes (:func:`run_batch`): seed ``seeds[i]`` on
    ``env_cfgs[i]`` (or every seed on ``env_cfgs[0]``, one after the other, recording with
    ``video``); ``keys[i]``: the (cell index, seed) its result answers."""

    keys: list[tuple[int, int]]
    env_cfgs: list[dict]
    seeds: list[int]
    video: tuple[Path, int, str] | None = None


def agent_jobs(cfg: Mapping[str, Any], agent: Agent, video_dir: Path | None):
    """``(plans, jobs)``: the agent's cells (scenarios, then the grid) with their env configs
    and seeds, and the batches that run their episodes: ``batch_envs`` episodes at a time, as one
    batched env, across the cells that differ only in their traffic (a grid column's densities:
    fewer, fuller batches than one per cell); a recorded scenario on one env."""
    grid = cfg["eval"]
    features = dict(grid.get("features") or {})
    overrides = grid.get("env_overrides") or {}
    videos = int(cfg.get("video") or 0) if video_dir is not None else 0
    cells = scenario_cells(grid) + grid_cells(grid, agent.config["env"])
    batch = int(cfg.get("batch_envs") or 1)
    plans, jobs = [], []
    pending: dict[str, list[tuple[int, int]]] = {}  # batch key -> [(cell index, seed)]
    for index, cell in enumerate(cells):
        env_cfg = cell_env_config(agent.config["env"], cell, overrides, features)
        seeds = evaluation_seeds(
            grid, episodes_in(grid, None if cell.scenario == GRID else cell.scenario)
        )
        recorded = videos if cell.scenario == grid.get("headline") else 0
        folder = None if not recorded else Path(video_dir) / agent.slug
        plans.append((cell, env_cfg, seeds, recorded, folder))
        keys = [(index, s) for s in seeds]
        if recorded:  # one env, recording
            jobs.append(Job(keys, [env_cfg], list(seeds), (folder, recorded, cell.scenario)))
        elif batch == 1:  # one env per cell, its episodes one after the other
            jobs.append(Job(keys, [env_cfg], list(seeds)))
        else:
            pending.setdefault(batch_key(env_cfg), []).extend(keys)
    for keys in pending.values():
        for start in range(0, len(keys), batch):
            chunk = keys[start : start + batch]
            jobs.append(Job(chunk, [plans[i][1] for i, _ in chunk], [s for _, s in chunk]))
    return plans, jobs


def run_job(cfg: Mapping[str, Any], agent: Agent, job: Job) -> list[dict]:
    """The metrics of a :class:`Job`'s episodes, in its order."""
    grid, metrics_cfg = cfg["eval"], cfg["metrics"]
    table = [m for m in episode.episode_metrics(metrics_cfg) if m.label is not None]
    return run_batch(agent, job.env_cfgs, job.seeds, metrics_cfg, grid, table, job.video)


def evaluate_agent(cfg: Mapping[str, Any], agent: Agent, video_dir: Path | None) -> list[dict]:
    """One agent's episodes over every scenario and grid cell (:func:`evaluate_agents`)."""
    plans, jobs = agent_jobs(cfg, agent, video_dir)
    results = {}  # (cell index, seed) -> metrics
    for job in jobs:
        results.update(zip(job.keys, run_job(cfg, agent, job), strict=True))
    return agent_rows(agent, plans, results)


def agent_rows(agent: Agent, plans, results) -> list[dict]:
    """One row per episode of the agent, cell after cell (:func:`agent_jobs`' plans), from each
    episode's metrics (``results[cell index, seed]``)."""
    rows = []
    for index, (cell, env_cfg, seeds, recorded, folder) in enumerate(plans):
        for i, seed in enumerate(seeds):
            metrics = results[index, seed]
            if agent.rule is not None or agent.peer is not None:
                metrics[episode.SHAPED_RETURN] = math.nan  # no SafeLane reward of its own
            video = ""
            if i < recorded:
                path = folder / video_name(cell.scenario, i)
                if not path.is_file():
                    raise EvaluationError(f"video {path} of {agent.name} was not written")
                video = f"videos/{agent.slug}/{path.name}"
            rows.append(
                {
                    "group": agent.group,
                    "training_seed": agent.training_seed,
                    "checkpoint": "" if agent.checkpoint is None else str(agent.checkpoint),
                    "scenario": cell.scenario,
                    "env_id": env_cfg["id"],
                    "density": cell.density,
                    "vehicles": cell.vehicles,
                    "lanes": cell.lanes,
                    "eval_seed": seed,
                    **metrics,
                    "video": video,
                }
            )
    return rows
