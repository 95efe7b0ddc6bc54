"""The env factory over the real highway-env: specs, ParallelEnv, reward bookkeeping."""

import functools

import numpy as np
import pytest
import torch
from conftest import kinematics
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs

from safelane.env import highway_config, make_env, make_transforms
from safelane.transforms import REWARD_TERM_KEYS, SAFETY_FEATURE_KEYS
from safelane.transforms.actions import KEEP_LANE

ENVS = ["highway", "highway_fast"]
REWARDS = ["adaptive", "static", "fixed_thresholds", "single_objective"]


@pytest.mark.parametrize("env_name", ENVS)
@pytest.mark.parametrize("reward_name", REWARDS)
def test_check_env_specs_for_every_env_and_reward(compose_config, env_name, reward_name):
    cfg = compose_config(f"env={env_name}", f"reward={reward_name}", "env.duration=3")
    env = make_env(cfg.env, cfg.reward, cfg.metrics, seed=0)
    check_env_specs(env, seed=0)
    env.close()


def test_observation_reaches_transforms_in_physical_units(compose_config):
    cfg = compose_config("env=highway_fast")
    config = highway_config(cfg.env)
    assert config["observation"]["normalize"] is False
    assert config["action"] == {
        "type": "DiscreteMetaAction",
        "longitudinal": False,
        "lateral": True,
    }
    env = make_env(cfg.env, cfg.reward, cfg.metrics, seed=0)
    td = env.reset()
    assert td["ego_speed"].item() == pytest.approx(25.0)  # highway-env's initial ego speed, m/s
    assert td["observation"].shape == (cfg.env.observation_vehicles, 5)
    assert td["observation"].abs().max() <= 1  # the network sees normalised rows, one per vehicle
    env.close()


def test_meta_actions_give_five_actions(compose_config):
    cfg = compose_config("env=highway_fast", "env.actions=meta")
    env = make_env(cfg.env, cfg.reward, cfg.metrics, seed=0)
    assert env.action_spec.shape[-1] == 5
    env.close()


def _plain(cfg):
    return OmegaConf.to_container(cfg, resolve=True)


def test_parallel_rollout_reward_is_sum_of_terms_and_crashes_are_penalised(compose_config):
    # Dense traffic and "keep lane" only: at the fixed target speed the ego cannot brake: it crashes.
    cfg = compose_config(
        "env=highway_fast",
        "env.vehicles_density=2.5",
        "env.vehicles_count=30",
        "env.duration=20",
        "env.longitudinal=fixed",
    )
    make = functools.partial(make_env, _plain(cfg.env), _plain(cfg.reward), _plain(cfg.metrics))
    env = ParallelEnv(2, make)
    try:
        env.set_seed(3)
        action = torch.zeros(2, 3, dtype=torch.int64)
        action[:, KEEP_LANE] = 1

        def keep_lane(td):
            return td.set("action", action)

        rollout = env.rollout(40, policy=keep_lane, break_when_any_done=False)
    finally:
        env.close()
    step = rollout["next"]
    for key in (*SAFETY_FEATURE_KEYS, *REWARD_TERM_KEYS, "env_reward", "crashed"):
        assert key in step.keys(), key  # noqa: SIM118 (TensorDict has no __contains__)
    terms = sum(step[key] for key in REWARD_TERM_KEYS)
    torch.testing.assert_close(step["reward"], terms)
    crashed = step["crashed"].squeeze(-1)
    assert crashed.any(), "the scenario is built to crash"
    collision_penalty = cfg.reward.collision_penalty
    assert (step["reward_safety"][crashed] <= -collision_penalty).all()
    assert (step["reward_safety"][~crashed] > -collision_penalty).all()
    # highway-env's own reward is kept, and differs from ours
    assert not torch.allclose(step["env_reward"], step["reward"])


def test_a_batched_env_of_different_traffic_steps_each_simulation_as_its_own_env(compose_config):
    """``make_env(sub_env_cfgs=...)``: one simulation per config, in order, each with its own
    traffic (the evaluation batches grid cells of several densities), each stepping as an env of
    its config alone; a config that differs in more than the traffic is refused."""
    from safelane.torchrl_access import gym_envs, sub_envs

    cfg = _plain(compose_config("env=highway_fast", "env.duration=6", "env.longitudinal=fixed"))
    traffic = [(0.5, 5), (2.0, 30)]
    cfgs = [dict(cfg["env"], vehicles_density=d, vehicles_count=n) for d, n in traffic]
    reward, metrics = cfg["reward"], cfg["metrics"]
    action = torch.zeros(3, dtype=torch.int64)
    action[KEEP_LANE] = 1

    def keep_lane(td):
        return td.set("action", action.expand(*td.batch_size, 3).clone())

    batched = make_env(cfg["env"], reward, metrics, sub_env_cfgs=cfgs)
    try:
        for sub, seed in zip(sub_envs(batched), (7, 8), strict=True):
            sub.set_seed(seed)
        together = batched.rollout(6, keep_lane, break_when_any_done=False)
        counts = [len(g.unwrapped.road.vehicles) for g in gym_envs(batched)]
    finally:
        batched.close()
    assert together.batch_size[0] == 2
    assert counts[0] < counts[1]  # each simulation made its own traffic
    for i, (sub_cfg, seed) in enumerate(zip(cfgs, (7, 8), strict=True)):
        alone = make_env(sub_cfg, reward, metrics, seed=seed)
        try:
            single = alone.rollout(6, keep_lane, break_when_any_done=False)
        finally:
            alone.close()
        for key in ("observation", "reward", "env_reward", "crashed"):
            torch.testing.assert_close(
                together["next", key][i], single["next", key], rtol=0, atol=0
            )
    with pytest.raises(
        ValueError, match=r"sub_env_cfgs\[1\] differs from env_cfg in \['lanes_count'\]"
    ):
        make_env(
            cfg["env"], reward, metrics, sub_env_cfgs=[cfg["env"], dict(cfg["env"], lanes_count=4)]
        )


def test_transforms_over_a_parallel_env_keep_per_env_state_across_partial_resets(compose_config):
    """The transforms outside ``ParallelEnv``: the collector resets only the envs that are done."""
    from torchrl.collectors import Collector
    from torchrl.envs import TransformedEnv

    from safelane.env import make_base_env, make_transforms

    cfg = compose_config(
        "env=highway_fast",
        "env.vehicles_density=2.5",
        "env.vehicles_count=30",
        "env.duration=15",
        "env.longitudinal=fixed",
    )
    base = ParallelEnv(2, functools.partial(make_base_env, _plain(cfg.env)))
    env = TransformedEnv(base, make_transforms(cfg.env, cfg.reward, cfg.metrics))
    try:
        env.set_seed(0)
        torch.manual_seed(0)
        collector = Collector(env, None, frames_per_batch=80, total_frames=80)
        data = next(iter(collector))
        collector.shutdown()
    finally:
        env.close(raise_if_closed=False)
    step = data["next"]
    done = step["done"].squeeze(-1)
    assert (done[0] != done[1]).any(), "one env ends while the other goes on"
    length = step["episode_length"].squeeze(-1)
    since = step["steps_since_lane_change"].squeeze(-1)
    changed = step["lane_change"].squeeze(-1)
    for i in range(2):
        for t in range(1, done.shape[1]):
            if done[i, t - 1]:  # this env was reset: its counters restart
                assert length[i, t] == 1
                assert since[i, t] == 1000
            else:  # the other env's reset did not touch it
                assert length[i, t] == length[i, t - 1] + 1
                assert since[i, t] == (1 if changed[i, t - 1] else min(since[i, t - 1] + 1, 1000))
    torch.testing.assert_close(step["reward"], sum(step[key] for key in REWARD_TERM_KEYS))


def _network_input(compose_config, lanes, observation):
    cfg = compose_config("env=highway_fast", f"env.lanes_count={lanes}")
    normalize = make_transforms(cfg.env, cfg.reward, cfg.metrics)[-1]
    return normalize(TensorDict(observation=observation))["observation"]


def test_the_same_scene_gives_the_same_network_input_on_3_and_4_lanes(compose_config):
    # ego in lane 1 at 25 m/s; a car 20 m ahead in lane 0, one 15 m behind in lane 2
    observation = kinematics(ego=(300.0, 4.0, 25.0), others=[(20.0, -4.0, -3.0), (-15.0, 4.0, 2.0)])
    three, four = (_network_input(compose_config, lanes, observation) for lanes in (3, 4))
    torch.testing.assert_close(three, four, rtol=0, atol=0)
    assert three[0, 2].item() == pytest.approx(4.0 / 16.0)  # y / env.observation_scales.y_scale


def test_the_same_live_scene_gives_the_same_network_input_on_3_and_4_lanes(compose_config):
    """highway-env observes one scene, placed on a 3- and a 4-lane road, the same way; so does
    the network."""
    from highway_env.vehicle.kinematics import Vehicle

    from safelane.sim import make_highway

    inputs = []
    for lanes in (3, 4):
        cfg = compose_config("env=highway_fast", f"env.lanes_count={lanes}")
        highway = make_highway(cfg.env.id, config=highway_config(cfg.env), fast_sim=False)
        highway.reset(seed=0)
        road, ego = highway.unwrapped.road, highway.unwrapped.vehicle
        ego.position, ego.heading, ego.speed = np.array([300.0, 4.0]), 0.0, 25.0
        others = [Vehicle(road, [320.0, 0.0], 0.0, 22.0), Vehicle(road, [285.0, 8.0], 0.0, 27.0)]
        road.vehicles = [ego, *others]
        observation = torch.as_tensor(highway.unwrapped.observation_type.observe())
        inputs.append(_network_input(compose_config, lanes, observation))
        highway.close()
    torch.testing.assert_close(inputs[0], inputs[1], rtol=0, atol=0)
    # the rows are sorted by distance: the car behind (15 m), then the one ahead (20 m)
    assert inputs[0][1:3, 1].tolist() == pytest.approx([-15.0 / 100.0, 20.0 / 100.0])
    assert inputs[0][1:3, 2].tolist() == pytest.approx([4.0 / 16.0, -4.0 / 16.0])


def test_observation_scales_are_saved_with_the_config_and_checked(compose_config):
    cfg = compose_config("env=highway", "env.observation_scales.y_scale=20")
    normalize = make_transforms(cfg.env, cfg.reward, cfg.metrics)[-1]
    assert normalize.scale.tolist() == [1.0, 100.0, 20.0, 40.0, 40.0]
    bad = compose_config("env=highway", "env.observation_scales.y_scale=0")
    with pytest.raises(ValueError, match="y_scale=0 is out of range"):
        make_transforms(bad.env, bad.reward, bad.metrics)
    old = {k: v for k, v in _plain(cfg.env).items() if k != "observation_scales"}
    with pytest.raises(ValueError, match="env.observation_scales is missing"):
        make_transforms(old, cfg.reward, cfg.metrics)


def _smoke_highway(compose_config, fast_sim, longitudinal, render_mode=None):
    from safelane.env import make_gym_env

    cfg = compose_config(
        "experiment=smoke", f"env.fast_sim={fast_sim}", f"env.longitudinal={longitudinal}"
    )
    assert cfg.env.actions == "lateral"
    return make_gym_env(cfg.env, render_mode=render_mode)


@pytest.mark.parametrize("fast_sim", [True, False])
@pytest.mark.parametrize("longitudinal", ["idm", "fixed"])
def test_the_ego_is_drawn_in_the_ego_colour_in_every_longitudinal_mode(
    compose_config, fast_sim, longitudinal
):
    """highway-env draws an ``IDMVehicle`` in the traffic's blue; the IDM ego keeps the ego's green,
    so it can be told apart in ``evaluate.py video=N`` (#21). Crashed, it turns red, as highway-env
    draws its own (MDP) ego and the traffic."""
    from highway_env.vehicle.graphics import VehicleGraphics

    highway = _smoke_highway(compose_config, fast_sim, longitudinal)
    highway.reset(seed=0)
    base = highway.unwrapped
    ego = base.vehicle
    expected = "LaneDecisionIDMVehicle" if longitudinal == "idm" else "MDPVehicle"
    assert type(ego).__name__.endswith(expected)
    assert VehicleGraphics.get_color(ego) == VehicleGraphics.EGO_COLOR
    others = [v for v in base.road.vehicles if v is not ego]
    assert others and all(VehicleGraphics.get_color(v) == VehicleGraphics.BLUE for v in others)
    ego.crashed = others[0].crashed = True
    assert VehicleGraphics.get_color(ego) == VehicleGraphics.RED
    assert VehicleGraphics.get_color(others[0]) == VehicleGraphics.RED
    ego.crashed = False
    assert VehicleGraphics.get_color(ego) == VehicleGraphics.EGO_COLOR
    highway.close()


@pytest.mark.parametrize("fast_sim", [True, False])
def test_a_rendered_frame_shows_the_idm_ego_in_the_ego_colour(compose_config, fast_sim):
    """The ``rgb_array`` frame a video records (highway-env's offscreen viewer, as
    :mod:`safelane.evaluation.video` sets it up) has the ego's green body, and a crashed ego's red
    one instead."""
    from highway_env.vehicle.graphics import VehicleGraphics

    from safelane.evaluation.video import headless_viewer

    highway = _smoke_highway(compose_config, fast_sim, "idm", render_mode="rgb_array")
    headless_viewer(highway)
    highway.reset(seed=0)
    ego = highway.unwrapped.vehicle

    def pixels(frame, color):
        return int((frame == np.array(color, dtype=frame.dtype)).all(axis=-1).sum())

    frame = highway.render()
    assert frame.ndim == 3 and frame.shape[-1] == 3
    assert pixels(frame, VehicleGraphics.EGO_COLOR) > 20
    assert pixels(frame, VehicleGraphics.BLUE) > 20  # the traffic, drawn the same way
    assert pixels(frame, VehicleGraphics.RED) == 0
    ego.crashed = True
    crashed = highway.render()
    assert pixels(crashed, VehicleGraphics.EGO_COLOR) == 0
    assert pixels(crashed, VehicleGraphics.RED) > 20
    highway.close()
