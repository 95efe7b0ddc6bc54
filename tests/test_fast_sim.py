"""The fast simulation backend must reproduce stock highway-env bit for bit.

Each comparison runs a stock env (``make_highway(..., fast_sim=False)``) and a fast env side by
side with the same seed and the same random actions, and checks after every step the observation
bytes, reward, flags, info dict and the full state of every vehicle. Episodes keep going after
``terminated`` (the ego crashed) up to the step budget, so that crashed-vehicle dynamics and the
traffic around a wreck are compared as well.
"""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import itertools
import math
import multiprocessing
import pickle
import warnings

import gymnasium as gym
import highway_env
import numpy as np
import pytest
from highway_env.envs.common.observation import KinematicObservation
from highway_env.envs.highway_env import HighwayEnv, HighwayEnvFast
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import MDPVehicle

import safelane.sim
from safelane.sim import FAST_SIM_VERIFIED_VERSIONS, _exact, fast_sim_exact, make_highway
from safelane.sim.idm_ego import FastLaneDecisionIDMVehicle, LaneDecisionIDMVehicle
from safelane.sim.road import FastRoad
from safelane.sim.vehicles import FastIDMVehicle, FastMDPVehicle

pytestmark = pytest.mark.skipif(
    not fast_sim_exact(),
    reason=f"highway-env {highway_env.__version__} is not verified for the fast backend",
)

LATERAL = {"type": "DiscreteMetaAction", "longitudinal": False}


def vehicle_state(env: gym.Env) -> dict:
    vehicles = env.unwrapped.road.vehicles
    return {
        "position": np.array([v.position for v in vehicles]),
        "heading": np.array([v.heading for v in vehicles], dtype=np.float64),
        "speed": np.array([v.speed for v in vehicles], dtype=np.float64),
        "crashed": [bool(v.crashed) for v in vehicles],
        "lane_index": [tuple(v.lane_index) for v in vehicles],
        "target_lane_index": [tuple(getattr(v, "target_lane_index", ())) for v in vehicles],
        "target_speed": np.array([getattr(v, "target_speed", 0.0) for v in vehicles]),
        "timer": np.array([getattr(v, "timer", 0.0) for v in vehicles]),
        "action": [sorted(v.action.items()) for v in vehicles],
    }


def assert_same_state(stock: gym.Env, fast: gym.Env, where: str) -> None:
    a, b = vehicle_state(stock), vehicle_state(fast)
    for key in ("position", "heading", "speed", "target_speed", "timer"):
        # tobytes() also distinguishes the sign of zero
        assert a[key].tobytes() == b[key].tobytes(), f"{key} differs {where}"
    for key in ("crashed", "lane_index", "target_lane_index", "action"):
        assert a[key] == b[key], f"{key} differs {where}"


def compare(
    env_id: str,
    config: dict | None,
    seed: int,
    steps: int,
    extra_steps_after_done: int = 1000,
    idm_target_speed: float | None = None,
) -> dict:
    """Step stock and fast envs in lockstep; return a few counters for sanity checks."""
    stock = make_highway(env_id, config, fast_sim=False, idm_target_speed=idm_target_speed)
    fast = make_highway(env_id, config, fast_sim=True, idm_target_speed=idm_target_speed)
    assert type(fast.unwrapped) is not type(stock.unwrapped)
    # the accelerated classes are really in use (also after every reset)
    fast.reset(seed=seed)
    assert type(fast.unwrapped.road) is FastRoad
    ego_class = FastMDPVehicle if idm_target_speed is None else FastLaneDecisionIDMVehicle
    if config is None or "other_vehicles_type" not in config:
        assert {type(v) for v in fast.unwrapped.road.vehicles} == {FastIDMVehicle, ego_class}
    assert fast.unwrapped.config == stock.unwrapped.config
    assert fast.action_space == stock.action_space
    assert fast.observation_space == stock.observation_space

    obs_s, info_s = stock.reset(seed=seed)
    obs_f, info_f = fast.reset(seed=seed)
    assert obs_s.tobytes() == obs_f.tobytes()
    # The reset info holds ``action_space.sample()`` from a freshly created, unseeded action space
    # (highway-env recreates the spaces at every reset): it is random in stock highway-env too.
    info_s.pop("action")
    info_f.pop("action")
    assert info_s == info_f
    assert_same_state(stock, fast, "after reset")

    rng = np.random.default_rng(seed)
    n_actions = int(stock.action_space.n)
    counters = {"steps": 0, "crashed_steps": 0}
    after_done = 0
    for t in range(steps):
        action = int(rng.integers(n_actions))
        out_s = stock.step(action)
        out_f = fast.step(action)
        where = f"at step {t} (seed {seed}, {env_id}, {config})"
        assert out_s[0].dtype == out_f[0].dtype
        assert out_s[0].tobytes() == out_f[0].tobytes(), f"observation differs {where}"
        assert out_s[1] == out_f[1], f"reward differs {where}"
        assert out_s[2] == out_f[2], f"terminated differs {where}"
        assert out_s[3] == out_f[3], f"truncated differs {where}"
        assert out_s[4] == out_f[4], f"info differs {where}"
        assert_same_state(stock, fast, where)
        counters["steps"] += 1
        counters["crashed_steps"] += bool(out_s[4]["crashed"])
        if out_s[2] or out_s[3]:
            after_done += 1
            if after_done > extra_steps_after_done:
                break
    stock.close()
    fast.close()
    return counters


# --------------------------------------------------------------------------- exact helpers


def test_exact_scalar_helpers_match_numpy():
    assert _exact.ZERO_SHORTCUTS_EXACT and _exact.CLIP_EXACT
    values = [-0.0, 0.0, 0.25, -0.25, 1.0, -1.0, 3.0, math.inf, -math.inf, math.nan]
    for x, lo, hi in itertools.product(values, repeat=3):
        got, want = float(_exact.clip(x, lo, hi)), float(np.clip(x, lo, hi))
        assert (got != got and want != want) or (
            got == want and math.copysign(1, got) == math.copysign(1, want)
        ), (x, lo, hi)
    rng = np.random.default_rng(0)
    for x in [*rng.normal(0, 1, 200).tolist(), 0.0, -0.0]:
        for mine, ref in (
            (_exact.sin, np.sin),
            (_exact.cos, np.cos),
            (_exact.tan, np.tan),
            (_exact.arctan, np.arctan),
        ):
            assert np.float64(mine(x)).tobytes() == np.float64(ref(x)).tobytes()
        y = max(-1.0, min(1.0, x))
        assert np.float64(_exact.arcsin(y)).tobytes() == np.float64(np.arcsin(y)).tobytes()


# --------------------------------------------------------------------------- bit-identity


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_highway_v0_default_actions(seed):
    # 5 meta-actions; short episodes keep the stock env (~5 steps/s) affordable
    compare("highway-v0", {"duration": 10}, seed, steps=11)


@pytest.mark.parametrize("seed", [3, 4])
def test_highway_v0_lateral_actions(seed):
    compare("highway-v0", {"duration": 10, "action": LATERAL}, seed, steps=11)


@pytest.mark.parametrize("seed", range(6))
def test_highway_fast_v0(seed):
    actions = LATERAL if seed % 2 else {"type": "DiscreteMetaAction"}
    compare("highway-fast-v0", {"action": actions}, seed, steps=31)  # full 30 s episodes


@pytest.mark.parametrize(
    "env_id, config, seed",
    [
        ("highway-v0", {"duration": 10, "action": LATERAL}, 5),
        ("highway-fast-v0", {"action": LATERAL}, 6),
        ("highway-fast-v0", {"action": LATERAL, "vehicles_density": 2.5, "lanes_count": 2}, 7),
    ],
)
def test_idm_longitudinal_ego(env_id, config, seed):
    """env.longitudinal=idm: the IDM ego deciding lanes by the agent's actions, stock vs fast."""
    counters = compare(env_id, config, seed, steps=31, idm_target_speed=30.0)
    assert counters["steps"] > 5


def test_idm_ego_brakes_and_changes_lanes_on_command():
    """The IDM ego slows down behind slower traffic (the fixed-speed ego cannot) and takes the
    agent's lane changes."""
    config = {"action": LATERAL, "vehicles_density": 2.0, "vehicles_count": 30}
    env = make_highway("highway-fast-v0", config, fast_sim=True, idm_target_speed=30.0)
    env.reset(seed=11)
    ego = env.unwrapped.vehicle
    assert type(ego) is FastLaneDecisionIDMVehicle and ego.enable_lane_change is False
    speeds, lanes = [], [ego.lane_index[2]]
    for t in range(20):
        action = 1  # keep lane, except one lane change at t = 3, towards a lane that exists
        if t == 3:
            action = 0 if lanes[-1] > 0 else 2
        _, _, terminated, truncated, info = env.step(action)
        speeds.append(info["speed"])
        lanes.append(env.unwrapped.vehicle.lane_index[2])
        if terminated or truncated:
            break
    assert min(speeds) < 24.0 or max(speeds) > 26.0  # not held at the 25 m/s target of MDPVehicle
    assert lanes[:4] == [lanes[0]] * 4, "keep lane keeps the lane"
    assert abs(lanes[4] - lanes[3]) == 1, "the lane change command was taken"
    env.close()
    stock = make_highway("highway-fast-v0", config, fast_sim=False, idm_target_speed=30.0)
    stock.reset(seed=11)
    assert type(stock.unwrapped.vehicle) is LaneDecisionIDMVehicle
    stock.close()


def test_dense_traffic_with_crashes():
    # 90 vehicles, high density, fast ego: crashes happen, and stepping continues afterwards
    config = {
        "vehicles_count": 90,
        "vehicles_density": 2.5,
        "duration": 6,
        "lanes_count": 4,
    }
    crashed = 0
    for seed in (0, 1):
        crashed += compare("highway-v0", config, seed, steps=7)["crashed_steps"]
    assert crashed > 0, "the dense scenario is meant to exercise crashes"


def test_crashes_and_stepping_after_termination_fast_v0():
    config = {"vehicles_count": 40, "vehicles_density": 3, "lanes_count": 2, "duration": 25}
    crashed = 0
    for seed in range(4):
        crashed += compare("highway-fast-v0", config, seed, steps=26)["crashed_steps"]
    assert crashed > 0


@pytest.mark.parametrize(
    "config",
    [
        {"observation": {"type": "Kinematics", "normalize": False}},
        {"observation": {"type": "Kinematics", "absolute": True, "see_behind": True}},
        {"observation": {"type": "Kinematics", "vehicles_count": 8, "order": "shuffled"}},
        {
            "observation": {
                "type": "Kinematics",
                "features": ["presence", "x", "y", "vx", "vy", "heading", "cos_h", "sin_h"],
                "absolute": False,
            }
        },
        # features outside the fast set go through the stock to_dict()
        {"observation": {"type": "Kinematics", "features": ["x", "y", "long_off", "lat_off"]}},
        {"observation": {"type": "Kinematics", "features": ["presence", "vx"], "clip": False}},
        {"simulation_frequency": 10, "policy_frequency": 2, "lanes_count": 5},
        {"vehicles_count": 30, "vehicles_density": 1.5, "lanes_count": 2, "right_lane_reward": 0.3},
        {"neighbour_vehicles_connected_lanes": True, "lanes_count": 4},
        # a non-Kinematics observation simply stays stock
        {"observation": {"type": "TimeToCollision", "horizon": 5}},
    ],
    ids=lambda c: ",".join(sorted(c)),
)
def test_configs_fast_v0(config):
    compare("highway-fast-v0", config, seed=7, steps=25)


def test_other_vehicles_type_not_accelerated_still_identical():
    config = {"other_vehicles_type": "highway_env.vehicle.behavior.LinearVehicle"}
    compare("highway-fast-v0", config, seed=5, steps=20)


def test_reset_sequence_identical():
    stock = make_highway("highway-fast-v0", fast_sim=False)
    fast = make_highway("highway-fast-v0", fast_sim=True)
    for seed in (11, None, None):
        obs_s, _ = stock.reset(seed=seed)
        obs_f, _ = fast.reset(seed=seed)
        assert obs_s.tobytes() == obs_f.tobytes()
        for _ in range(5):
            out_s, out_f = stock.step(1), fast.step(1)
            assert out_s[0].tobytes() == out_f[0].tobytes()
            assert out_s[1:] == out_f[1:]
        assert_same_state(stock, fast, f"after reset({seed})")


def test_construction_builds_no_scene_and_the_first_seeded_reset_is_stock():
    """The fast env skips the unseeded reset that ``AbstractEnv.__init__`` ends with (its scene
    is never used): nothing is on the road until the first reset, which matches stock's."""
    fast = make_highway("highway-v0", {"duration": 5})
    assert fast.unwrapped.road is None and fast.unwrapped.vehicle is None
    with pytest.raises(gym.error.ResetNeeded):
        fast.step(1)
    stock = make_highway("highway-v0", {"duration": 5}, fast_sim=False)
    assert stock.unwrapped.road is not None  # stock builds one, and the seeded reset replaces it
    obs_s, info_s = stock.reset(seed=7)
    obs_f, info_f = fast.reset(seed=7)
    assert obs_s.tobytes() == obs_f.tobytes()
    assert info_s.keys() == info_f.keys()
    for _ in range(3):
        out_s, out_f = stock.step(2), fast.step(2)
        assert out_s[0].tobytes() == out_f[0].tobytes()
        assert out_s[1:4] == out_f[1:4]
    assert_same_state(stock, fast, "after the first seeded reset")


def linear_parameters(vehicle) -> bytes | None:
    """A ``LinearVehicle``'s randomised behaviour (None for other vehicles)."""
    params = getattr(vehicle, "ACCELERATION_PARAMETERS", None)
    return None if params is None else np.asarray(params).tobytes()


@pytest.mark.parametrize("env_id", ["highway-v0", "highway-fast-v0"])
@pytest.mark.parametrize(
    "config",
    [
        None,
        {"vehicles_count": 80, "vehicles_density": 2.0, "lanes_count": 5},
        {"controlled_vehicles": 2, "vehicles_count": 30},
        # the second ego, placed behind traffic with a zero offset, takes the stock expression
        {"ego_spacing": 0.0, "controlled_vehicles": 2, "vehicles_count": 20},
        {"other_vehicles_type": "highway_env.vehicle.behavior.LinearVehicle"},
    ],
    ids=lambda c: "default" if c is None else ",".join(sorted(c)),
)
def test_the_transcribed_vehicle_placement_builds_the_stock_scene(monkeypatch, env_id, config):
    """The fast env places its vehicles with :mod:`safelane.sim.scene` (x0 linear in the vehicle
    count): over several seeded resets, the same vehicles, the same behaviour draws, the same
    collision flags, and the generator left in the same state as stock's."""
    from safelane.sim import scene

    used = []
    transcription = scene.create_vehicles
    monkeypatch.setattr(scene, "create_vehicles", lambda env: (used.append(1), transcription(env)))
    stock = make_highway(env_id, config, fast_sim=False)
    fast = make_highway(env_id, config, fast_sim=True)
    for seed in (3, 4, 5):
        obs_s, _ = stock.reset(seed=seed)
        obs_f, _ = fast.reset(seed=seed)
        assert obs_s.tobytes() == obs_f.tobytes()
        assert_same_state(stock, fast, f"after reset({seed})")
        a, b = stock.unwrapped.road.vehicles, fast.unwrapped.road.vehicles
        assert [v.check_collisions for v in a] == [v.check_collisions for v in b]
        assert [getattr(v, "DELTA", None) for v in a] == [getattr(v, "DELTA", None) for v in b]
        assert [linear_parameters(v) for v in a] == [linear_parameters(v) for v in b]
        assert stock.unwrapped.np_random.random() == fast.unwrapped.np_random.random()
    assert len(used) == 3


class OwnPlacement(IDMVehicle):
    """Traffic with its own ``create_random`` (the default: stock placement, counted)."""

    placed = 0

    @classmethod
    def create_random(cls, road, **kwargs):
        cls.placed += 1
        return super().create_random(road, **kwargs)


def test_own_vehicle_creation_or_placement_runs_its_own_code():
    """The transcription runs only where it is the stock code: an env class with its own
    ``_create_vehicles`` below the fast mixin, or other vehicles with their own ``create_random``,
    run theirs."""
    from safelane.sim import scene
    from safelane.sim.fast import FastHighwayEnv, _FastSimMixin

    created = []

    class Custom(HighwayEnv):
        def _create_vehicles(self):
            created.append(1)
            super()._create_vehicles()

    class FastCustom(_FastSimMixin, Custom):
        pass

    OwnPlacement.placed = 0
    assert scene.transcribed(FastHighwayEnv(), _FastSimMixin)
    custom = FastCustom()
    assert not scene.transcribed(custom, _FastSimMixin)
    custom.reset(seed=1)
    assert created == [1]
    own = FastHighwayEnv({"other_vehicles_type": f"{__name__}.OwnPlacement", "vehicles_count": 5})
    assert not scene.transcribed(own, _FastSimMixin)
    own.reset(seed=1)
    assert OwnPlacement.placed == 5


# --------------------------------------------------------------------------- isolation / API


def test_stock_env_unaffected_after_fast_env():
    fast = make_highway("highway-v0", {"duration": 2})
    fast.reset(seed=0)
    fast.step(1)
    assert type(fast.unwrapped.road).__module__.startswith("safelane.")

    for env in (
        gym.make("highway-v0", config={"duration": 2}),
        make_highway("highway-fast-v0", fast_sim=False),
    ):
        env.reset(seed=0)
        env.step(1)
        u = env.unwrapped
        assert type(u) in (HighwayEnv, HighwayEnvFast)
        assert type(u.road) is Road
        assert type(u.road.network) is RoadNetwork
        assert type(u.observation_type) is KinematicObservation
        assert {type(v) for v in u.road.vehicles} == {IDMVehicle, MDPVehicle}
        for lane in u.road.network.lanes_list():
            assert "_safelane_axis" not in lane.__dict__
        env.close()

    # highway-env's classes themselves are untouched
    for cls in (Road, RoadNetwork, IDMVehicle, MDPVehicle, KinematicObservation, HighwayEnv):
        for name, attr in vars(cls).items():
            func = getattr(attr, "__func__", attr)
            module = getattr(func, "__module__", None)
            if callable(func) and module is not None:
                assert module.startswith("highway_env"), (cls, name, module)


def test_make_highway_api():
    assert "1.12.1" in FAST_SIM_VERIFIED_VERSIONS
    assert isinstance(FAST_SIM_VERIFIED_VERSIONS, tuple)
    with pytest.raises(ValueError, match="intersection-v0"):
        make_highway("intersection-v0")
    env = make_highway("highway-fast-v0", {"lanes_count": 2}, render_mode=None)
    assert env.unwrapped.config["lanes_count"] == 2
    assert env.unwrapped.config["simulation_frequency"] == 5  # highway-fast-v0 default kept
    assert isinstance(env.unwrapped, HighwayEnvFast)
    stock = make_highway("highway-v0", fast_sim=False)
    assert type(stock.unwrapped) is HighwayEnv
    assert safelane.sim.make_highway is make_highway


def test_unverified_version_warns_and_returns_stock(monkeypatch):
    monkeypatch.setattr(highway_env, "__version__", "0.0.0-unverified")
    assert not fast_sim_exact()
    with pytest.warns(UserWarning, match="not a verified version"):
        env = make_highway("highway-fast-v0")
    assert type(env.unwrapped) is HighwayEnvFast
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert type(make_highway("highway-fast-v0", fast_sim=False).unwrapped) is HighwayEnvFast


def test_pickle_roundtrip():
    env = make_highway("highway-fast-v0")
    env.reset(seed=3)
    env.step(0)
    clone = pickle.loads(pickle.dumps(env))
    for action in (1, 2, 3, 0):
        a, b = env.step(action), clone.step(action)
        assert a[0].tobytes() == b[0].tobytes()
        assert a[1:] == b[1:]


def _rollout_in_child(env_id: str, seed: int, actions: list[int]) -> list[bytes]:
    env = make_highway(env_id, {"duration": 5})
    obs, _ = env.reset(seed=seed)
    out = [obs.tobytes()]
    for a in actions:
        out.append(env.step(a)[0].tobytes())
    return out


def test_constructible_in_spawned_subprocess():
    actions = [1, 0, 2, 3, 4]
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(1) as pool:
        child = pool.apply(_rollout_in_child, ("highway-fast-v0", 4, actions))
    stock = make_highway("highway-fast-v0", {"duration": 5}, fast_sim=False)
    obs, _ = stock.reset(seed=4)
    expected = [obs.tobytes()] + [stock.step(a)[0].tobytes() for a in actions]
    assert child == expected


def test_the_vector_path_has_an_exact_row_dot_on_this_cpu():
    """The vectorised substep runs on every CPU the suite runs on: one array form of
    ``np.dot(velocity difference, direction)`` gives ``np.dot``'s bits here (which one depends
    on whether BLAS fuses multiply-adds), checked on pairs the import-time choice never saw,
    signed zeros included (``np.dot`` sums from +0.0)."""
    from safelane.sim import substep

    assert substep.ROW_DOT is not None and substep.VECTOR_EXACT
    rng = np.random.default_rng(99)
    a = rng.normal(0, 10, (50_000, 2)) * rng.choice([1e-3, 1.0, 1e2], (50_000, 1))
    a[:100] = [[-0.0, 0.0], [-0.0, -0.0], [0.0, -0.0], [3.0, -3.0]] * 25
    h = rng.uniform(-np.pi, np.pi, 50_000)
    b = np.stack([np.cos(h), np.sin(h)], axis=1)
    dots = np.array([np.dot(a[k], b[k]) for k in range(len(a))])
    row_dot = substep.ROW_DOTS[substep.ROW_DOT]
    assert row_dot(a[:, 0], a[:, 1], b[:, 0], b[:, 1]).tobytes() == dots.tobytes()
