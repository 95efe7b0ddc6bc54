"""Parts of the evaluation that need no trained agent: run grouping and names, the IDM + MOBIL
reference driver."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from highway_env.vehicle.behavior import IDMVehicle
from torchrl.envs.utils import step_mdp

from safelane.env import make_env
from safelane.evaluation.policies import KeepLanePolicy
from safelane.evaluation.runner import run_episode
from safelane.metrics import episode_metrics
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
        assert type(ego) is (FastIDMVehicle if fast_sim else IDMVehicle)
        assert {type(v) for v in highway.road.vehicles} == {type(ego)}
    env.close()


def test_idm_mobil_brakes_where_a_held_speed_crashes(smoke_cfg):
    """Dense traffic: keeping the lane at the held 25 m/s rear-ends a slower car (see
    test_evaluation.test_forced_collision_counts_once); the IDM ego brakes and drives the whole
    episode, far below 25 m/s."""
    from safelane.evaluation.policies import IdmMobilPolicy

    env_cfg = dict(smoke_cfg.env, vehicles_count=50, vehicles_density=3.0, duration=20)
    env = quiet_env(env_cfg, smoke_cfg.reward, METRICS)
    seed = 1_000_002
    keep = run_episode(env, KeepLanePolicy(env), seed, 100, TABLE, 1.0)
    idm = run_episode(env, IdmMobilPolicy(env), seed, 100, TABLE, 1.0)
    assert keep["collision"] == 1.0 and keep["length"] < 20
    assert idm["collision"] == 0.0 and idm["length"] == 20
    assert idm["mean_speed"] < 15.0
    env.close()
