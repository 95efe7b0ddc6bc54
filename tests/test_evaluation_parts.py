"""Parts of the evaluation that need no trained agent: run grouping and names, seed-level
intervals, named scenarios, the IDM + MOBIL reference driver, rule baselines per training env,
the infeasible-cell flag."""

import math
import warnings

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from highway_env.envs.highway_env import HighwayEnv, HighwayEnvFast
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.graphics import VehicleGraphics
from omegaconf import OmegaConf
from torchrl.envs.utils import step_mdp

from safelane.env import make_env
from safelane.evaluation.metrics import t_interval, wilson_interval
from safelane.evaluation.policies import KeepLanePolicy
from safelane.evaluation.runner import run_episode
from safelane.metrics import episode_metrics
from safelane.sim.idm_ego import FastIDMMobilEgo, IDMMobilEgo
from safelane.sim.vehicles import FastIDMVehicle
from safelane.torchrl_access import gym_env

METRICS = {"ttc_thresholds": [1.5, 3.0], "headway_thresholds": [1.0]}
TABLE = episode_metrics(METRICS)
REPORT = {"confidence": 0.95, "bootstrap_resamples": 2000, "bootstrap_seed": 0}


@pytest.fixture
def smoke_cfg(compose_config):
    return compose_config("experiment=smoke")


def quiet_env(*args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return make_env(*args, **kwargs)


# -- which runs are one agent ---------------------------------------------------------------------
def test_group_names_add_the_keys_that_differ_within_an_experiment_name(compose_config):
    from safelane.evaluation.groups import agent_settings, distinct_names

    configs = [
        compose_config("experiment=smoke", "reward=adaptive"),
        compose_config("experiment=smoke", "reward=static"),
        compose_config("experiment=smoke", "reward=static", "agent.lr=0.01"),
        compose_config("experiment=baseline"),
    ]
    settings = [agent_settings(dict(c)) for c in configs]
    names = distinct_names([s["experiment_name"] for s in settings], settings)
    # reward.name stands for the reward group's other differing keys; lr differs on its own
    assert names == [
        "smoke [agent.lr=0.001, reward.name=adaptive]",
        "smoke [agent.lr=0.001, reward.name=static]",
        "smoke [agent.lr=0.01, reward.name=static]",
        "baseline",
    ]
    # keys that do not change the agent are not part of its identity
    same = agent_settings(dict(compose_config("experiment=smoke", "seed=3", "env.fast_sim=false")))
    assert same == settings[0]
    # a file saved before env.idm_time_gap existed is the agent of today's default (null)
    old_file = OmegaConf.to_container(compose_config("experiment=smoke"))
    del old_file["env"]["idm_time_gap"]
    assert agent_settings(old_file) == settings[0]
    assert agent_settings({"env": {"id": "highway-v0"}})["env.idm_time_gap"] is None
    closer = agent_settings(dict(compose_config("experiment=smoke", "env.idm_time_gap=1.0")))
    assert distinct_names(["smoke", "smoke"], [settings[0], closer])[1] == (
        "smoke [env.idm_time_gap=1]"
    )


# -- seed-level intervals --------------------------------------------------------------------------
def episodes_frame(rates_per_seed, episodes=20, group="agent"):
    rows = []
    for seed, rate in enumerate(rates_per_seed):
        crashes = round(rate * episodes)
        rows += [
            {"group": group, "training_seed": seed, "collision": float(i < crashes)}
            for i in range(episodes)
        ]
    frame = pd.DataFrame(rows)
    frame["training_seed"] = frame["training_seed"].astype("Int64")
    return frame


def test_seed_level_interval_is_a_t_interval_over_training_seeds():
    from safelane.evaluation.report import (
        collision_cells,
        seed_collision_rates,
        seed_level_interval,
    )

    # two seeds that disagree completely: 40 pooled episodes look precise, the seeds do not
    rows = episodes_frame([0.0, 1.0])
    assert seed_collision_rates(rows).tolist() == [0.0, 1.0]
    low, high = seed_level_interval(rows, REPORT)
    t_low, t_high = t_interval([0.0, 1.0], 0.95)  # 0.5 +- 12.7 * 0.5: far beyond [0, 1]
    assert t_low < 0.0 and t_high > 1.0
    assert low == 0.0 and high == 1.0  # clipped to the rates a rate can have
    rows = episodes_frame([0.3, 0.4, 0.5])
    assert seed_level_interval(rows, REPORT) == pytest.approx(t_interval([0.3, 0.4, 0.5]))
    rows = episodes_frame([0.0, 1.0])
    w_low, w_high = wilson_interval(20, 40)
    assert low < w_low and high > w_high  # the pooled interval is far too narrow here
    rate, per_seed, seed_level, wilson = collision_cells(rows, REPORT)
    assert (rate, per_seed) == ("0.50", "0.00, 1.00")
    assert seed_level == "**[0.00, 1.00]**" and not wilson.startswith("**")  # quote the seed level
    # one seed: only the pooled interval exists, and it is the one to quote
    one = episodes_frame([0.25])
    assert math.isnan(seed_level_interval(one, REPORT)[0])
    rate, per_seed, seed_level, wilson = collision_cells(one, REPORT)
    assert (rate, per_seed, seed_level) == ("0.25", "0.25", "n/a") and wilson.startswith("**")


# -- named scenarios -------------------------------------------------------------------------------
def test_scenarios_are_highway_envs_defaults_and_keep_the_agents_actions(compose_config, smoke_cfg):
    from safelane.evaluation.config import SCENARIO_KEYS
    from safelane.evaluation.runner import cell_env_config, scenario_cells

    grid = compose_config("eval=default", config_name="evaluate").eval
    assert grid.headline == "highway-v0"
    for name, env_class in (("highway-v0", HighwayEnv), ("highway-fast-v0", HighwayEnvFast)):
        defaults = env_class.default_config()
        assert {k: grid.scenarios[name][k] for k in SCENARIO_KEYS if k != "id"} == {
            k: defaults[k] for k in SCENARIO_KEYS if k != "id"
        }, name
    cells = scenario_cells(grid)
    assert [c.scenario for c in cells] == ["highway-v0", "highway-fast-v0"]  # the headline first
    # a highway-fast-v0 agent (smoke: 10 vehicles, 10 s, 5 Hz) on the stock highway-v0 traffic
    env_cfg = cell_env_config(smoke_cfg.env, cells[0], {"fast_sim": True}, grid.features)
    env = quiet_env(env_cfg, smoke_cfg.reward, METRICS)
    highway = gym_env(env).unwrapped
    assert isinstance(highway, HighwayEnv) and not isinstance(highway, HighwayEnvFast)
    stock = HighwayEnv.default_config()
    for key in ("lanes_count", "vehicles_count", "vehicles_density", "duration", "ego_spacing"):
        assert highway.config[key] == stock[key], key
    assert highway.config["simulation_frequency"] == 15 and highway.config["policy_frequency"] == 1
    assert env.action_spec.shape[-1] == 3  # the agent's own (lateral) action set
    assert highway.config["observation"]["vehicles_count"] == smoke_cfg.env.observation_vehicles
    env.close()


# -- the IDM + MOBIL reference driver --------------------------------------------------------------
def vehicle_states(highway):
    vehicles = highway.road.vehicles
    return (
        np.array([v.position for v in vehicles]).tobytes(),
        np.array([v.heading for v in vehicles], dtype=np.float64).tobytes(),
        np.array([v.speed for v in vehicles], dtype=np.float64).tobytes(),
        [v.lane_index for v in vehicles],
        [v.target_lane_index for v in vehicles],
        [bool(v.crashed) for v in vehicles],
    )


def stock_idm_ego_states(env_cfg, seed, steps):
    """highway-env alone, as its own traffic is driven: the ego replaced by
    ``IDMVehicle.create_from`` after the reset, the env forwarding no action to it."""
    from safelane.env import highway_config

    highway = gym.make(env_cfg["id"], config=dict(highway_config(env_cfg), manual_control=True))
    base = highway.unwrapped
    highway.reset(seed=seed)  # TorchRL's set_seed, then the rollout's reset
    highway.reset()
    ego = base.vehicle
    idm = IDMVehicle.create_from(ego)
    base.road.vehicles[base.road.vehicles.index(ego)] = idm
    base.controlled_vehicles = [idm]
    states, rewards = [], []
    for _ in range(steps):
        _, reward, terminated, truncated, _ = highway.step(1)
        states.append(vehicle_states(base))
        rewards.append(reward)
        if terminated or truncated:
            break
    highway.close()
    return states, rewards


@pytest.mark.parametrize("fast_sim", [False, True])
def test_idm_mobil_drives_the_ego_exactly_as_highway_env_drives_its_traffic(smoke_cfg, fast_sim):
    from safelane.evaluation.policies import IdmMobilPolicy

    env_cfg = dict(
        smoke_cfg.env,
        id="highway-v0",
        lanes_count=4,
        vehicles_count=25,
        simulation_frequency=15,
        duration=8,
        fast_sim=fast_sim,
    )
    env = quiet_env(env_cfg, smoke_cfg.reward, METRICS)
    policy = IdmMobilPolicy(env)
    for seed in (1_000_000, 1_000_003):
        expected, rewards = stock_idm_ego_states(env_cfg, seed, 8)
        env.set_seed(seed)
        td = env.reset()
        for t, (state, reward) in enumerate(zip(expected, rewards, strict=True)):
            td = env.step(policy(td))
            highway = gym_env(env).unwrapped
            assert vehicle_states(highway) == state, (seed, t)
            assert td["next", "env_reward"].item() == pytest.approx(reward, abs=1e-6)
            td = step_mdp(td)
        ego = highway.vehicle
        # the fast simulation drives the IDM ego with the class it uses for its IDM traffic
        traffic_class = FastIDMVehicle if fast_sim else IDMVehicle
        assert type(ego) is (FastIDMMobilEgo if fast_sim else IDMMobilEgo)
        assert issubclass(type(ego), traffic_class)
        others = [v for v in highway.road.vehicles if v is not ego]
        assert {type(v) for v in others} == {traffic_class}
        # drawn as highway-env draws its own ego (#21): green, red once crashed; traffic blue
        assert VehicleGraphics.get_color(others[0]) == VehicleGraphics.BLUE
        assert VehicleGraphics.get_color(ego) == (
            VehicleGraphics.RED if ego.crashed else VehicleGraphics.EGO_COLOR
        )
        ego.crashed = not ego.crashed
        assert VehicleGraphics.get_color(ego) == (
            VehicleGraphics.RED if ego.crashed else VehicleGraphics.EGO_COLOR
        )
    env.close()


def test_idm_mobil_keeps_the_env_ego_time_gap_and_exponent(smoke_cfg):
    """``env.idm_time_gap``, ``env.idm_acceleration_exponent``: the reference driver in such an
    env drives with that time gap and exponent (its rows are labelled by the env); the traffic
    keeps highway-env's."""
    from safelane.evaluation.policies import IdmMobilPolicy

    env_cfg = dict(
        smoke_cfg.env,
        actions="lateral",
        longitudinal="idm",
        idm_time_gap=0.8,
        idm_acceleration_exponent=8.0,
    )
    env = quiet_env(env_cfg, smoke_cfg.reward, METRICS)
    policy = IdmMobilPolicy(env)
    env.set_seed(3)
    td = env.reset()
    ego = gym_env(env).unwrapped.vehicle  # the env's IDM ego
    assert (vars(ego)["TIME_WANTED"], vars(ego)["DELTA"]) == (0.8, 8.0)
    env.step(policy(td))
    highway = gym_env(env).unwrapped
    assert type(highway.vehicle) in (IDMMobilEgo, FastIDMMobilEgo)
    assert (highway.vehicle.TIME_WANTED, highway.vehicle.DELTA) == (0.8, 8.0)
    others = [v for v in highway.road.vehicles if v is not highway.vehicle]
    assert {v.TIME_WANTED for v in others} == {1.5}
    assert all(3.5 <= v.DELTA <= 4.5 for v in others)
    env.close()


def test_idm_mobil_brakes_where_a_held_speed_crashes(smoke_cfg):
    """Dense traffic: keeping the lane at the held 25 m/s rear-ends a slower car (see
    test_evaluation.test_forced_collision_counts_once); the IDM ego brakes and drives the whole
    episode, far below 25 m/s."""
    from safelane.evaluation.policies import IdmMobilPolicy

    env_cfg = dict(
        smoke_cfg.env, vehicles_count=50, vehicles_density=3.0, duration=20, longitudinal="fixed"
    )
    env = quiet_env(env_cfg, smoke_cfg.reward, METRICS)
    seed = 1_000_002
    keep = run_episode(env, KeepLanePolicy(env), seed, 100, TABLE, 1.0)
    idm = run_episode(env, IdmMobilPolicy(env), seed, 100, TABLE, 1.0)
    assert keep["collision"] == 1.0 and keep["length"] < 20
    assert idm["collision"] == 0.0 and idm["length"] == 20
    assert idm["mean_speed"] < 15.0
    env.close()


def test_cells_where_the_reference_driver_crashes_are_flagged():
    from safelane.evaluation.report import cells_table

    def cell(scenario, density, reference_rate, agent_rate, episodes=10):
        rows = []
        for group, rate in (("rule_idm_mobil", reference_rate), ("full", agent_rate)):
            rows += [
                {
                    "group": group,
                    "training_seed": None if group.startswith("rule_") else 0,
                    "scenario": scenario,
                    "density": density,
                    "vehicles": round(20 * density),
                    "lanes": 3,
                    "collision": float(i < rate * episodes),
                }
                for i in range(episodes)
            ]
        return rows

    episodes = pd.DataFrame(
        cell("highway-v0", 1.0, 0.0, 0.3)
        + cell("grid", 1.0, 0.1, 0.5)
        + cell("grid", 2.0, 0.6, 0.9)
    )
    table, flagged = cells_table(episodes, dict(REPORT, infeasible_above=0.1))
    assert flagged == ["density 2, 3 lanes (40 vehicles)"]
    lines = table.splitlines()[2:]
    assert [line.split(" | ")[0] for line in lines] == [
        "| highway-v0 (20 vehicles)",  # scenarios first, then the grid
        "| density 1, 3 lanes (20 vehicles)",
        "| density 2, 3 lanes (40 vehicles)",
    ]
    assert "infeasible" in lines[-1] and "infeasible" not in "".join(lines[:-1])


# -- rule baselines per training env ---------------------------------------------------------------
def test_rule_baselines_are_built_per_distinct_training_env(compose_config):
    from safelane.evaluation.runner import Agent, rule_agents

    def trained(*overrides, seed=0):
        cfg = OmegaConf.to_container(compose_config("experiment=smoke", *overrides), resolve=True)
        return Agent(group="smoke", training_seed=seed, config=cfg)

    lateral, meta = trained("env.actions=lateral"), trained("env.actions=meta")
    same_env = trained(
        "env.fast_sim=false", "env.features.ttc_horizon=5.0", "env.num_envs=2", seed=1
    )
    rules = rule_agents(["keep_lane", "idm_mobil"], [lateral, meta, same_env])
    assert [r.group for r in rules] == [
        "rule_keep_lane [env.actions=lateral]",
        "rule_keep_lane [env.actions=meta]",
        "rule_idm_mobil [env.actions=lateral]",
        "rule_idm_mobil [env.actions=meta]",
    ]
    for rule in rules:
        env = quiet_env(rule.config["env"], rule.config["reward"], METRICS)
        assert env.action_spec.shape[-1] == (5 if "meta" in rule.group else 3)
        env.close()
    # one training env (fast_sim and features do not matter to a rule): plain names
    assert [r.group for r in rule_agents(["keep_lane"], [lateral, same_env])] == ["rule_keep_lane"]


def test_rule_baselines_under_a_shield_never_take_a_masked_action(compose_config):
    """``shield@rule_shield=ttc``: the rules that act through the env's actions get a second,
    shielded row; the unshielded rows never inherit a trained agent's shield; a shielded rule
    replaces a masked action by keep lane, live."""
    import doctest

    import safelane.evaluation.policies as policies
    from safelane.env import action_mask_key
    from safelane.evaluation.config import EvaluationError, validate_config
    from safelane.evaluation.policies import ShieldedRulePolicy, one_hot_action
    from safelane.evaluation.runner import Agent, build_policy, make_cell_env, rule_agents
    from safelane.transforms.actions import LANE_LEFT

    ttc = OmegaConf.to_container(compose_config("shield=ttc"), resolve=True)
    shielded_agent = Agent(group="full_shield", training_seed=0, config=ttc)
    rules = rule_agents(["keep_lane", "idm_mobil", "mobil"], [shielded_agent], shield=ttc["shield"])
    assert [r.group for r in rules] == [
        *("rule_keep_lane", "rule_idm_mobil", "rule_mobil"),
        *("rule_keep_lane+shield", "rule_mobil+shield"),  # idm_mobil drives itself
    ]
    assert [r.config["shield"] is None for r in rules] == [True] * 3 + [False] * 2
    assert rules[-1].config["shield"] == ttc["shield"]
    assert len(rule_agents(["mobil"], [shielded_agent], shield={"kind": "none"})) == 1

    # live: "always change to the left" reaches the leftmost lane, where the shield masks it
    env_cfg = {**ttc["env"], "id": "highway-fast-v0", "vehicles_count": 20, "duration": 15}
    env = quiet_env(env_cfg, ttc["reward"], ttc["metrics"], shield_cfg=ttc["shield"])
    mask_key = action_mask_key(env)
    assert isinstance(build_policy(rules[-1], env), ShieldedRulePolicy)
    plain = make_cell_env(rules[2], env_cfg, ttc["metrics"], None)  # rule_mobil: no shield
    assert action_mask_key(plain) is None and not isinstance(
        build_policy(rules[2], plain), ShieldedRulePolicy
    )
    plain.close()
    left = one_hot_action(env, LANE_LEFT)

    def always_left(tensordict):
        return tensordict.set("action", left.clone())

    env.set_seed(3)
    steps = env.rollout(15, ShieldedRulePolicy(always_left, mask_key), break_when_any_done=True)
    taken = steps["action"].bool()
    assert steps[mask_key][taken].all()  # never a masked action
    went_left = taken[:, LANE_LEFT]
    assert went_left.any() and not went_left.all()  # the shield replaced some, not every, left
    assert (~steps[mask_key][:, LANE_LEFT] == ~went_left).all()  # exactly where it was masked
    env.close()
    result = doctest.testmod(policies, raise_on_error=False, verbose=False)
    assert result.attempted >= 1 and result.failed == 0

    cfg = compose_config("sweep_dir=x", "shield@rule_shield=ttc", config_name="evaluate")
    cfg = OmegaConf.to_container(cfg, resolve=False)
    validate_config(cfg)
    with pytest.raises(EvaluationError, match="no rule baseline to shield"):
        validate_config({**cfg, "eval": {**cfg["eval"], "rule_policies": ["idm_mobil"]}})


def test_an_agent_whose_shield_reads_other_feature_settings_is_refused(compose_config):
    """A shield's mask reads the safety features: evaluation horizons other than the agent's own
    would change what it does, not only its metrics."""
    from safelane.evaluation.config import EvaluationError
    from safelane.evaluation.runner import Agent, check_features

    cfg = OmegaConf.to_container(compose_config("experiment=smoke"), resolve=True)
    check_features(Agent("plain", 0, cfg), {"ttc_horizon": 5.0})  # no shield: fine
    cfg["shield"] = {"kind": "test_structure.NeverLeft"}
    shielded = Agent("shielded", 0, cfg)
    check_features(shielded, {"ttc_horizon": cfg["env"]["features"]["ttc_horizon"]})
    with pytest.raises(EvaluationError, match=r"action shield.*\['ttc_horizon'\]"):
        check_features(shielded, {"ttc_horizon": 5.0})


def test_workers_evaluate_agents_in_parallel_with_the_same_rows(compose_config, monkeypatch):
    """``workers=2``: the agents' batches in two fresh processes (loky: this test runner has
    threads; the forked ones run in ``test_evaluation.py``'s batched-episodes test), the same
    episodes in the same order; also with a worker per batch."""
    from safelane.evaluation import runner
    from safelane.evaluation.config import EvaluationError, validate_config
    from safelane.evaluation.runner import Agent, evaluate_agents, rule_agents

    monkeypatch.setattr(runner, "_can_fork", lambda: False)

    cfg = compose_config("sweep_dir=x", "eval=smoke", config_name="evaluate")
    cfg = OmegaConf.to_container(cfg, resolve=False)
    cfg.pop("output_dir")
    trained = Agent(
        "smoke", 0, OmegaConf.to_container(compose_config("experiment=smoke"), resolve=True)
    )
    agents = rule_agents(["keep_lane", "mobil", "idm_mobil"], [trained])
    rows = evaluate_agents(cfg, agents, log=lambda _: None)
    logs = []
    parallel = evaluate_agents({**cfg, "workers": 2}, agents, log=logs.append)
    assert len(rows) == 3 * 6 and pd.DataFrame(parallel).equals(pd.DataFrame(rows))
    assert logs[0] == "9 batches in 2 processes (fresh)"  # 3 agents x 3 cells
    assert [line.split(":")[0] for line in logs[1:]] == [f"evaluated {a.name}" for a in agents]
    one_each = evaluate_agents({**cfg, "workers": 2}, agents[:1], log=logs.append)
    assert logs[-2] == "3 batches in 2 processes (fresh)"
    assert pd.DataFrame(one_each).equals(pd.DataFrame(rows[:6]))
    assert len({row["group"] for row in rows}) == 3
    for bad in (0, 1.5, "two"):
        with pytest.raises(EvaluationError, match=r"^workers=.* must be auto or an integer >= 1"):
            validate_config({**cfg, "workers": bad})


WORKER_FAULTS = """
import os, sys
from safelane.evaluation import runner
from safelane.evaluation.config import EvaluationError

def fake_job(cfg, agent, job):  # a batch's episodes, or a fault
    if job == "die":
        os._exit(3)  # as the out-of-memory killer would
    if job == "refuse":
        raise EvaluationError("refused")
    return [job]

runner.run_job = fake_job
assert runner._can_fork()  # a fresh interpreter runs one thread
for jobs in (["a", "b", "c"], ["a", "die", "c"], ["a", "refuse", "c"]):
    done = []
    work = (None, [None], [(None, jobs)])
    try:
        runner._run_in_processes(2, True, work, [(0, j) for j in range(3)], done.append)
        print(sorted(episodes for _, _, episodes in done))
    except EvaluationError as error:
        print("error:", error)
"""


def test_forked_workers_return_every_batch_and_stop_on_a_fault():
    """The forked pool (in a fresh, single-threaded interpreter, as evaluate.py's): every
    batch's result; a worker that dies or a batch that raises is one EvaluationError, not a
    hang or a traceback."""
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-c", WORKER_FAULTS], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == [
        "[['a'], ['b'], ['c']]",
        "error: an evaluation worker process died (killed, e.g. out of memory?); no report written",
        "error: refused",
    ]


def test_auto_workers_are_one_per_core_for_a_long_evaluation_only(compose_config):
    """``workers: auto`` (the default): one per core for an evaluation of many episodes per
    agent (a single agent too: its batches run in parallel), one for a short one."""
    import os

    from omegaconf import OmegaConf

    from safelane.evaluation.runner import AUTO_WORKERS_MIN_EPISODES, worker_count

    cores = len(os.sched_getaffinity(0))
    default = OmegaConf.to_container(compose_config("sweep_dir=x", config_name="evaluate"))
    smoke = OmegaConf.to_container(
        compose_config("sweep_dir=x", "eval=smoke", config_name="evaluate")
    )
    assert default["workers"] == "auto"
    assert worker_count(default, [None] * 8) == cores  # 140 episodes per agent
    assert worker_count(default, [None]) == cores
    assert worker_count(default, []) == 1
    assert worker_count(smoke, [None] * 8) == 1  # 12 episodes per agent
    assert AUTO_WORKERS_MIN_EPISODES > 12
    assert worker_count({**smoke, "workers": 3}, [None] * 8) == 3


def test_the_table_1_analogue_gives_returns_and_collision_rates_per_block_with_the_seed_range():
    """Per block of episodes: the mean over seeds of each run's block mean, and the range of
    those run means, for the shaped and native returns and the collision rate."""
    from safelane.evaluation.report import block_table

    def run(collisions, native):
        n = len(collisions)
        return pd.DataFrame(
            {
                "episode": range(n),
                "collision": collisions,
                "env_return": native,
                "shaped_return": [2 * v for v in native],
            }
        )

    logs = {
        "full": [run([1, 1, 0, 0], [10, 20, 30, 30]), run([1, 0, 0, 0], [20, 20, 40, 40])],
        "baseline": [run([1, 1, 1, 0], [5, 5, 5, 5])],
    }
    text, table = block_table(logs, block=2)
    lines = text.splitlines()
    assert "full collision rate" in lines[0] and "baseline collision rate" in lines[0]
    first = dict(zip(lines[0].strip("|").split("|"), lines[2].strip("|").split("|"), strict=True))
    first = {k.strip(): v.strip() for k, v in first.items()}
    assert first["training episodes"] == "1-2"
    assert first["full collision rate"].startswith("0.75 [0.50, 1.00] (n=2)")
    assert first["full native"].startswith("17.50 [15.00, 20.00] (n=2)")
    assert first["baseline collision rate"] == "1.00 (n=1)"  # one seed: no range
    second = table[(table["group"] == "full") & (table["block"] == 1)].iloc[0]
    assert second["collision"] == 0 and second["native"] == 35 and second["shaped"] == 70
