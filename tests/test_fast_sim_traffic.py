"""Decision-long array substeps (``safelane.sim.traffic``), alone and for several roads at once.

The fast envs run their substeps there by default, so ``tests/test_fast_sim.py`` compares them
with stock highway-env already; here the arrays are checked to be really used, each way of leaving
them is forced, and several roads stepped as one array program (``simulate_together``,
``HighwaySerialEnv``) are compared with stock envs stepped one by one, with resets at different
times.
"""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import doctest
import functools

import highway_env
import numpy as np
import pytest
import torch
from test_fast_sim import LATERAL, assert_same_state, compare
from torchrl.envs import SerialEnv

import safelane.torchrl_access
from safelane.env import make_base_env
from safelane.sim import fast_sim_exact, make_highway, simulate_together, traffic
from safelane.torchrl_access import HighwaySerialEnv

pytestmark = pytest.mark.skipif(
    not fast_sim_exact(),
    reason=f"highway-env {highway_env.__version__}: the fast simulation is not verified for it",
)


class _Spy:
    """Count the substeps run on arrays and why roads left them."""

    def __init__(self, monkeypatch):
        self.counts = {"roads": 0, "substeps": 0, "arrays": 0, "lane_end": 0}
        self.counts.update(narrow=0, collision=0)
        self.counts.update(mobil=0, abort=0)
        simulate = traffic.simulate
        lane_ends = traffic._lane_ends
        collide = traffic._collide
        abort = traffic._abort_lane_changes
        accepts = traffic.mobil_accepts

        def spy_simulate(roads, frames, dt):
            done = simulate(roads, frames, dt)
            self.counts["roads"] += len(roads)
            self.counts["substeps"] += frames * len(roads)
            self.counts["arrays"] += sum(done)
            return done

        def spy_lane_ends(t):
            out = lane_ends(t)
            self.counts["lane_end"] += len(out)
            return out

        def spy_collide(t, r, pairs, dt):
            out = collide(t, r, pairs, dt)
            self.counts["narrow"] += len(pairs)
            self.counts["collision"] += bool(out)
            return out

        def spy_abort(t, data, changing, target):
            before = target.copy()
            abort(t, data, changing, target)
            self.counts["abort"] += int((before != target).sum())

        def spy_accepts(*args):
            out = accepts(*args)
            self.counts["mobil"] += int(out.sum())
            return out

        monkeypatch.setattr(traffic, "simulate", spy_simulate)
        monkeypatch.setattr(traffic, "_lane_ends", spy_lane_ends)
        monkeypatch.setattr(traffic, "_collide", spy_collide)
        monkeypatch.setattr(traffic, "_abort_lane_changes", spy_abort)
        monkeypatch.setattr(traffic, "mobil_accepts", spy_accepts)


@pytest.mark.parametrize(
    "env_id, config, seed, steps, idm",
    [
        ("highway-v0", {"action": LATERAL, "duration": 8}, 31, 10, 30.0),
        ("highway-v0", {"duration": 6, "vehicles_count": 70}, 32, 8, None),
        ("highway-fast-v0", {"vehicles_count": 50, "vehicles_density": 2.5}, 33, 30, None),
    ],
    ids=["v0-idm-ego", "v0-70veh", "fast-dense"],
)
def test_decisions_run_on_arrays_and_match_stock(monkeypatch, env_id, config, seed, steps, idm):
    spy = _Spy(monkeypatch)
    compare(env_id, config, seed, steps=steps, idm_target_speed=idm)
    c = spy.counts
    assert c["roads"] >= steps, c  # every step of the fast env went through the arrays
    assert c["arrays"] >= 0.8 * c["substeps"], c
    assert c["mobil"] > 0, c
    if env_id == "highway-fast-v0":  # dense: pairs close enough for the narrow phase, crashes
        assert c["narrow"] > 0 and c["collision"] > 0 and c["abort"] > 0, c


def test_without_the_arrays_the_same_trajectories(monkeypatch):
    monkeypatch.setattr(traffic, "ENABLED", False)
    spy = _Spy(monkeypatch)
    compare("highway-v0", {"action": LATERAL, "duration": 4}, 34, steps=5, idm_target_speed=30.0)
    assert spy.counts["roads"] == 0


def _lockstep(stock_envs, fast_envs, seeds, steps, rng, edit=None):
    """Step stock envs one by one and fast envs together; compare everything after each step.
    An env whose episode ends is reset with the next seed (so resets come at different times)."""
    seeds = list(seeds)
    resets = 0
    for stock, fast in zip(stock_envs, fast_envs, strict=True):
        seed = seeds.pop(0)
        obs_s, _ = stock.reset(seed=seed)
        obs_f, _ = fast.reset(seed=seed)
        if edit is not None:
            edit(stock)
            edit(fast)
        assert obs_s.tobytes() == obs_f.tobytes()
    n_actions = int(fast_envs[0].action_space.n)
    for step in range(steps):
        actions = [int(a) for a in rng.integers(n_actions, size=len(fast_envs))]
        simulate_together(fast_envs, actions)
        for k, (stock, fast, action) in enumerate(zip(stock_envs, fast_envs, actions, strict=True)):
            out_s = stock.step(action)
            out_f = fast.step(action)
            where = f"env {k}, step {step}"
            assert out_s[0].tobytes() == out_f[0].tobytes(), f"observation differs at {where}"
            assert out_s[1:4] == out_f[1:4], f"reward or flags differ at {where}"
            assert out_s[4] == out_f[4], f"info differs at {where}"
            assert_same_state(stock, fast, where)
            if out_s[2] or out_s[3]:
                seed = seeds.pop(0)
                stock.reset(seed=seed)
                fast.reset(seed=seed)
                resets += 1
    return resets


@pytest.mark.parametrize("n", [1, 2, 8])
def test_roads_stepped_together_match_stock_one_by_one(n):
    config = {"action": LATERAL, "vehicles_count": 25, "vehicles_density": 1.5, "duration": 12}
    make = functools.partial(make_highway, "highway-fast-v0", config, idm_target_speed=30.0)
    stock = [make(fast_sim=False) for _ in range(n)]
    fast = [make(fast_sim=True) for _ in range(n)]
    rng = np.random.default_rng(n)
    resets = _lockstep(stock, fast, range(100 * n, 100 * n + 200), 16, rng)
    if n > 1:
        assert resets > 0  # some roads restarted while the others went on


def test_highway_v0_roads_stepped_together_match_stock():
    config = {"duration": 3}
    stock = [make_highway("highway-v0", config, fast_sim=False) for _ in range(2)]
    fast = [make_highway("highway-v0", config, fast_sim=True) for _ in range(2)]
    _lockstep(stock, fast, range(40, 60), 4, np.random.default_rng(2))


def test_a_road_at_its_lane_ends_leaves_the_arrays_and_matches_stock(monkeypatch):
    """Vehicles past the end of their lane: ``follow_road`` acts, so the road leaves the arrays
    before that substep (the stock loop runs it) while the other road stays on them."""

    def to_the_end(env):
        vehicles = env.unwrapped.road.vehicles
        shift = 9995.0 - max(float(v.position[0]) for v in vehicles)
        for v in vehicles:
            v.position[0] += shift

    spy = _Spy(monkeypatch)
    config = {"vehicles_count": 15, "duration": 10}
    stock = [make_highway("highway-fast-v0", config, fast_sim=False) for _ in range(2)]
    fast = [make_highway("highway-fast-v0", config, fast_sim=True) for _ in range(2)]
    edits = iter([to_the_end, to_the_end, None, None])

    def edit(env):
        f = next(edits)
        if f is not None:
            f(env)

    _lockstep(stock, fast, range(7, 30), 6, np.random.default_rng(3), edit=edit)
    assert spy.counts["lane_end"] > 0, spy.counts
    assert spy.counts["arrays"] > 0, spy.counts


def test_a_step_with_another_action_than_simulated_is_refused():
    env = make_highway("highway-fast-v0", {"vehicles_count": 10})
    env.reset(seed=0)
    simulate_together([env], [1])
    with pytest.raises(RuntimeError, match="simulated with action"):
        env.step(0)


def _serial_rollout(cls, env_cfg, seed, until_all_done=False):
    env = cls(3, functools.partial(make_base_env, env_cfg))
    env.set_seed(seed)
    torch.manual_seed(seed)
    data = env.rollout(40, break_when_any_done=False, break_when_all_done=until_all_done)
    env.close()
    return data


@pytest.mark.parametrize("until_all_done", [False, True], ids=["resets", "partial_steps"])
def test_highway_serial_env_gives_a_serial_envs_data(compose_config, monkeypatch, until_all_done):
    """SafeLane's batched env (``env.num_envs > 1``: roads stepped together, sub-envs read as
    one batch) against TorchRL's ``SerialEnv`` of the same envs: the same rollout, with the same
    keys, shapes and dtypes, whether the ended envs reset (partial resets) or stop while the
    others go on (partial steps, as the evaluation runs its episodes)."""
    reads = []
    read_together = HighwaySerialEnv._read_together
    monkeypatch.setattr(
        HighwaySerialEnv,
        "_read_together",
        lambda self, results: reads.append(len(results)) or read_together(self, results),
    )
    cfg = compose_config("env=highway_fast", "env.vehicles_count=25", "env.vehicles_density=2")
    env_cfg = dict(cfg.env)
    batched = _serial_rollout(HighwaySerialEnv, env_cfg, 11, until_all_done)
    serial = _serial_rollout(SerialEnv, env_cfg, 11, until_all_done)
    assert batched["next", "done"].sum() >= 2  # envs ended at different times
    assert min(reads) < 3 if until_all_done else set(reads) == {3}  # read as one batch
    assert set(batched.keys(True, True)) == set(serial.keys(True, True))
    for key in serial.keys(True, True):
        assert batched[key].dtype == serial[key].dtype, key
    assert batched.shape == serial.shape
    assert (batched == serial).all()


def test_highway_serial_env_docstring():
    runner = doctest.DocTestRunner(verbose=False)
    finder = doctest.DocTestFinder()
    for test in finder.find(
        HighwaySerialEnv, "HighwaySerialEnv", globs=dict(vars(safelane.torchrl_access))
    ):
        runner.run(test)
    assert runner.tries > 0 and runner.failures == 0


def test_the_pair_sweep_keeps_exactly_the_pairs_of_the_full_pre_check():
    """``traffic._close_pairs`` (vehicles against their next ones along x) keeps the pairs the
    all-pairs pre-check of ``FastRoad`` keeps, road by road, in the stock order."""
    from types import SimpleNamespace

    from safelane.sim.road import close_pairs, separated_pairs

    rng = np.random.default_rng(5)
    counts = [30, 1, 45, 12]
    road = np.repeat(np.arange(len(counts)), counts)
    n = road.size
    t = SimpleNamespace(
        road=road,
        x=np.round(rng.uniform(0, 120, n), 1),  # dense, with ties in x
        y=rng.choice([0.0, 4.0, 8.0, 12.0], n) + rng.normal(0, 0.5, n),
        speed=rng.uniform(-1, 35, n),
        heading=rng.normal(0, 0.05, n),
        diagonal=np.full(n, 5.385164807134504),
        half_length=np.full(n, 2.5),
        half_wid=np.full(n, 1.0),
    )
    got, unsafe = traffic._close_pairs(t, 1 / 15)
    assert unsafe == []
    want = {}
    start = 0
    for r, count in enumerate(counts):
        sel = slice(start, start + count)
        pos = np.stack([t.x[sel], t.y[sel]], axis=1)
        ii, jj = close_pairs(t.x[sel], t.y[sel], t.diagonal[sel], t.speed[sel], 1 / 15)
        sep = separated_pairs(
            pos, t.heading[sel], t.speed[sel], t.half_length[sel], t.half_wid[sel], ii, jj, 1 / 15
        )
        pairs = [(start + i, start + j) for i, j in zip(ii[~sep], jj[~sep], strict=True)]
        if pairs:
            want[r] = pairs
        start += count
    assert got == want
    assert sum(len(p) for p in want.values()) > 20


def _aborts_one_by_one(t, data, changing, target, in_order=True):
    """The stock loop's aborts, one changing vehicle at a time (``in_order=False``: every
    vehicle judged on the last substep's targets alone, ignoring the aborts before it)."""
    cls = traffic.FastIDMVehicle
    two_sqrt_ab = 2 * np.sqrt(-cls.COMFORT_ACC_MAX * cls.COMFORT_ACC_MIN)
    idx = np.arange(t.x.size)
    before = t.target
    decided = target.copy()
    for k in changing.tolist():
        goal = before[k]
        seen = np.where(idx < k, target if in_order else decided, before)
        js = np.flatnonzero((t.road == t.road[k]) & (seen == goal) & (t.lane != goal) & (idx != k))
        if not js.size:
            continue
        sx = t.lanes.sx[t.lane[k]]
        d = (t.x[js] - sx) - (t.x[k] - sx)
        sp, ce, sne = t.speed[k], data.cos[k], data.sin[k]
        a = sp * ce - t.speed[js] * data.cos[js]
        b = sp * sne - t.speed[js] * data.sin[js]
        ones = np.ones(js.size)
        dv = traffic.substep._row_dot(a, b, ce * ones, sne * ones)
        d_star = cls.DISTANCE_WANTED + sp * t.time_wanted[k] + sp * dv / two_sqrt_ab
        if ((d > 0) & (d < d_star)).any():
            target[k] = t.lane[k]


@pytest.mark.skipif(traffic.substep._row_dot is None, reason="no exact row dot on this CPU")
def test_lane_change_aborts_at_once_are_the_one_by_one_aborts():
    """Dense random lane changes on 3 roads: the pairwise aborts give the targets of the
    vehicle-by-vehicle loop, including where an earlier abort spares a later vehicle."""
    from types import SimpleNamespace

    rng = np.random.default_rng(7)
    lanes = SimpleNamespace(sx=np.array([0.0, -3.5, 2.25, 10.0]))
    order_mattered = 0
    for _ in range(300):
        n = int(rng.integers(2, 60))
        road = np.sort(rng.integers(0, 3, n))
        lane = rng.integers(0, 4, n)
        before = np.where(rng.random(n) < 0.5, rng.integers(0, 4, n), lane)
        heading = rng.normal(0.0, 0.05, n)
        t = SimpleNamespace(
            road=road,
            lane=lane,
            target=before,
            x=rng.uniform(0.0, 80.0, n),
            speed=rng.uniform(15.0, 30.0, n),
            time_wanted=rng.choice([1.5, 0.7], n),  # each vehicle its own (env.idm_time_gap)
            lanes=lanes,
        )
        data = SimpleNamespace(cos=np.cos(heading), sin=np.sin(heading))
        target = before.copy()  # this substep's MOBIL decisions, for vehicles on their target
        mobil = (before == lane) & (rng.random(n) < 0.3)
        target[mobil] = rng.integers(0, 4, int(mobil.sum()))
        changing = np.flatnonzero(lane != before)
        expected = target.copy()
        _aborts_one_by_one(t, data, changing, expected)
        unordered = target.copy()
        _aborts_one_by_one(t, data, changing, unordered, in_order=False)
        order_mattered += int((unordered != expected).any())
        got = target.copy()
        traffic._abort_lane_changes(t, data, changing, got)
        np.testing.assert_array_equal(got, expected)
    assert order_mattered > 0  # the cases where the order of the loop decides were met


def test_compiled_collision_broad_phase_keeps_the_numpy_pairs(monkeypatch):
    """``kernels.collision_candidates`` (numba) keeps the pairs the numpy broad phases keep, in
    the stock order, on dense random roads: overlapping and touching vehicles, any heading,
    standing and reversing vehicles, zero sizes, and a road with a non-finite value (left to the
    stock code)."""
    from types import SimpleNamespace

    from safelane.sim import kernels

    assert kernels.ENABLED  # numba is a dependency: the compiled path must run here
    rng = np.random.default_rng(5)
    kept = 0
    for trial in range(300):
        n = int(rng.integers(0, 70))
        road = np.sort(rng.integers(0, 4, n))
        heading = rng.normal(0.0, 0.1, n) if trial % 2 else rng.uniform(-np.pi, np.pi, n)
        t = SimpleNamespace(
            x=rng.uniform(0.0, 40.0 if trial % 3 else 400.0, n),
            y=rng.integers(0, 4, n) * 4.0 + rng.normal(0.0, 0.8, n),
            road=road,
            speed=rng.uniform(-5.0, 35.0, n) * (rng.random(n) < 0.9),
            heading=heading,
            diagonal=np.full(n, np.hypot(5.0, 2.0)),
            half_length=np.where(rng.random(n) < 0.05, 0.0, 2.5),
            half_wid=np.full(n, 1.0),
        )
        if trial % 7 == 0 and n:
            t.x[rng.integers(0, n)] = rng.choice([np.nan, np.inf])
        results = []
        for compiled in (True, False):
            monkeypatch.setattr(kernels, "ENABLED", compiled)
            results.append(traffic._close_pairs(t, 1 / 15))
        assert results[0] == results[1], trial
        kept += sum(len(p) for p in results[0][0].values())
    assert kept > 300  # many pairs reached the stock collision test


@pytest.mark.parametrize("n", [1, 2])
def test_an_ego_with_its_own_time_gap_stays_on_the_arrays_and_matches_stock(monkeypatch, n):
    """``env.idm_time_gap``, ``env.idm_acceleration_exponent``: the ego's ``TIME_WANTED`` and
    ``DELTA`` (instance attributes; the traffic keeps 1.5 s) are columns of the arrays: the roads
    stay on them, bit-identical."""
    spy = _Spy(monkeypatch)
    config = {"action": LATERAL, "vehicles_count": 25, "vehicles_density": 1.5, "duration": 12}
    make = functools.partial(
        make_highway,
        "highway-fast-v0",
        config,
        idm_target_speed=30.0,
        idm_time_gap=0.6,
        idm_acceleration_exponent=8.0,
    )
    stock = [make(fast_sim=False) for _ in range(n)]
    fast = [make(fast_sim=True) for _ in range(n)]
    _lockstep(stock, fast, range(300 * n, 300 * n + 100), 16, np.random.default_rng(n))
    assert spy.counts["arrays"] >= 0.8 * spy.counts["substeps"], spy.counts
    for env in fast:
        ego = env.unwrapped.vehicle
        assert (vars(ego)["TIME_WANTED"], vars(ego)["DELTA"]) == (0.6, 8.0)
        assert all(
            "TIME_WANTED" not in vars(v) for v in env.unwrapped.road.vehicles if v is not ego
        )


def test_the_ego_time_gap_changes_how_close_it_follows():
    """The knob is used: on the same episode and actions, the ego at 0.6 s closes up on its
    leader (shorter gaps) where the one at highway-env's 1.5 s does not."""

    def gaps(time_gap):
        env = make_highway(
            "highway-v0",
            {"action": LATERAL, "duration": 20},
            idm_target_speed=30.0,
            idm_time_gap=time_gap,
        )
        env.reset(seed=5)
        out = []
        for _ in range(20):
            env.step(1)  # keep lane
            road, ego = env.unwrapped.road, env.unwrapped.vehicle
            front, _ = road.neighbour_vehicles(ego, ego.lane_index)
            out.append(ego.lane_distance_to(front) if front is not None else np.inf)
        return np.array(out)

    close, default = gaps(0.6), gaps(None)
    assert np.isfinite(close).all() and np.isfinite(default).all()
    assert close[-5:].mean() < 0.8 * default[-5:].mean()


def test_the_ego_exponent_changes_how_it_speeds_up():
    """The knob is used: on an empty road the ego at exponent 8 gains more speed towards its
    desired 30 m/s than the one at highway-env's 4 (IDM's free term a (1 - (v / v0) ** delta))."""

    def speeds(exponent):
        env = make_highway(
            "highway-v0",
            {"action": LATERAL, "vehicles_count": 0, "duration": 10},
            idm_target_speed=30.0,
            idm_acceleration_exponent=exponent,
        )
        env.reset(seed=2)
        out = [env.step(1)[-1]["speed"] for _ in range(4)]  # keep lane
        env.close()
        return np.array(out)

    brisk, default = speeds(8.0), speeds(None)
    assert (brisk > default).all() and (brisk < 30).all()
