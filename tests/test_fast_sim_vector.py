"""The vectorised substep (``safelane.sim.substep``) against stock highway-env, bit for bit.

``tests/test_fast_sim.py`` compares whole trajectories with the default settings. Here each
vectorised path is forced on and off (the MOBIL batch threshold), checked to be really taken, and
its pieces (neighbour search with ties, the collision separation filter) are compared with the
stock functions directly.
"""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import highway_env
import numpy as np
import pytest
from highway_env import utils
from highway_env.road.road import Road
from test_fast_sim import LATERAL, compare

from safelane.sim import fast_sim_exact, kernels, make_highway, substep, traffic
from safelane.sim import road as sim_road

# Only an unverified highway-env version skips these: the vectorised path must be exact on every
# CPU (substep.ROW_DOTS), so VECTOR_EXACT False is a failure (test_vector_exact_checks), not a skip.
pytestmark = pytest.mark.skipif(
    not fast_sim_exact(),
    reason=f"highway-env {highway_env.__version__}: the fast simulation is not verified for it",
)


@pytest.fixture(autouse=True)
def substep_by_substep(monkeypatch):
    """This file tests ``FastRoad``'s substep-by-substep path (``test_fast_sim_traffic.py`` the
    decision-long arrays of ``safelane.sim.traffic``, which the fast envs use by default)."""
    monkeypatch.setattr(traffic, "ENABLED", False)


class _Spy:
    """Count what the vectorised code paths did."""

    def __init__(self, monkeypatch):
        self.counts = {"act": 0, "mobil_rows": 0, "mobil_changes": 0, "separated": 0, "narrow": 0}
        act, mobil, separated = substep.act, substep._mobil_decisions, sim_road._surely_separated

        def spy_act(road):
            done = act(road)
            self.counts["act"] += bool(done)
            return done

        def spy_mobil(road, candidates, *args):
            out = mobil(road, candidates, *args)
            self.counts["mobil_rows"] += len(candidates)
            self.counts["mobil_changes"] += sum(t is not None for t in out.values())
            return out

        def spy_separated(*args):
            out = separated(*args)
            self.counts["separated"] += int(out.sum())
            self.counts["narrow"] += int((~out).sum())
            return out

        monkeypatch.setattr(substep, "act", spy_act)
        monkeypatch.setattr(substep, "_mobil_decisions", spy_mobil)
        monkeypatch.setattr(sim_road, "_surely_separated", spy_separated)


@pytest.mark.parametrize("batch_min", [1, 10**9], ids=["mobil-batch", "mobil-scalar"])
@pytest.mark.parametrize(
    "config, seed",
    [
        ({"vehicles_count": 60, "vehicles_density": 1.5}, 21),
        ({"vehicles_count": 70, "lanes_count": 5, "action": LATERAL}, 22),
        ({"vehicles_count": 50, "vehicles_density": 3, "lanes_count": 2, "duration": 20}, 23),
    ],
    ids=["60veh", "5lanes", "dense-2lanes"],
)
def test_vector_paths_identical(monkeypatch, batch_min, config, seed):
    monkeypatch.setattr(substep, "MOBIL_BATCH_MIN", batch_min)
    spy = _Spy(monkeypatch)
    compare("highway-fast-v0", config, seed, steps=16)
    c = spy.counts
    assert c["act"] > 0, "the vectorised act must be used"
    assert c["separated"] > 0 and c["narrow"] > 0, c
    if batch_min == 1:
        assert c["mobil_rows"] > 0 and c["mobil_changes"] > 0, c
    else:
        assert c["mobil_rows"] == 0


def test_idm_ego_with_mobil_batch(monkeypatch):
    monkeypatch.setattr(substep, "MOBIL_BATCH_MIN", 1)
    config = {"action": LATERAL, "vehicles_count": 40, "vehicles_density": 2.0}
    compare("highway-fast-v0", config, 24, steps=21, idm_target_speed=30.0)


def test_highway_v0_more_vehicles_mobil_batch(monkeypatch):
    """highway-v0's 15 substeps per action, more vehicles than the default, batch forced."""
    monkeypatch.setattr(substep, "MOBIL_BATCH_MIN", 1)
    compare("highway-v0", {"duration": 4, "vehicles_count": 70}, 25, steps=5)


def test_neighbour_tables_match_stock_with_ties():
    """``_Neighbours`` (searchsorted on the lane index) gives the stock ``neighbour_vehicles``
    answers, also when several vehicles share the same longitudinal coordinate."""
    env = make_highway("highway-fast-v0", {"vehicles_count": 40})
    env.reset(seed=3)
    road = env.unwrapped.road
    vehicles = road.vehicles
    rng = np.random.default_rng(0)
    # create exact ties of x (same and other lanes), including with the querying vehicle
    for v in vehicles[1::3]:
        other = vehicles[int(rng.integers(len(vehicles)))]
        v.position[0] = other.position[0]
    for v in vehicles:
        v.on_state_update()
    road._sl_active = True
    try:
        lanes = road.network._axis_lanes()
        items = [v for v in vehicles + road.objects]
        road._sl_items = items
        positions = np.array([o.position for o in items], dtype=np.float64)
        data = substep._ItemData(items, vehicles, positions)
        nb = substep._Neighbours(road, lanes, data, len(vehicles))
        nb.need(range(len(lanes)))
        for j, lane in enumerate(lanes):
            for k, v in enumerate(vehicles):
                front, rear = Road.neighbour_vehicles(road, v, lane[0])
                got_f = nb.front[j, k]
                got_r = nb.rear[j, k]
                assert (items[got_f] if got_f >= 0 else None) is front, (j, k)
                assert (items[got_r] if got_r >= 0 else None) is rear, (j, k)
    finally:
        road._sl_active = False
        road._sl_items = None
        road._sl_entries = {}
    env.close()


def stock_neighbour_scan(x, y, road, n_veh, lane):
    """``Road.neighbour_vehicles`` of each of the first ``n_veh`` items on ``lane`` (sx, sy,
    half width + margin, min s, max s), the stock loop over every item of its road in list
    order: the front is the nearest at ``s_v >= s`` (the last such on a tie), the rear the
    nearest at ``s_v < s`` (the first)."""
    sx, sy, hw, min_s, max_s = lane
    answers = []
    for k in range(n_veh):
        s = x[k] - sx
        s_front = s_rear = None
        front = rear = -1
        for i in range(x.size):
            if i == k or (road is not None and road[i] != road[k]):
                continue
            s_v, lat_v = x[i] - sx, y[i] - sy
            if not (abs(lat_v) <= hw and min_s <= s_v and max_s > s_v):  # on_lane(margin=1)
                continue
            if s <= s_v and (s_front is None or s_v <= s_front):
                s_front, front = s_v, i
            if s_v < s and (s_rear is None or s_v > s_rear):
                s_rear, rear = s_v, i
        answers.append((front, rear))
    return answers


@pytest.mark.parametrize("compiled", [True, False], ids=["numba", "numpy"])
def test_lane_neighbours_answer_the_stock_scan_on_random_roads(monkeypatch, compiled):
    """``substep.lane_neighbours`` gives the stock scan's answers for every vehicle and lane:
    several roads in one call (in any order), objects after the vehicles, exact ties of x,
    rounding ties (distinct x, the same x - sx), signed zeros and non-finite positions; both the
    compiled scan (numba) and the numpy one (one sort of the items by road and x, cumulative
    counts)."""
    assert kernels.ENABLED  # numba is a dependency: the compiled path must run here
    monkeypatch.setattr(kernels, "ENABLED", compiled)
    resorts = []  # numpy: the objects sorted again (3 keys): a rounding tie put them out of order
    lexsort = np.lexsort
    monkeypatch.setattr(np, "lexsort", lambda keys: resorts.append(len(keys) == 3) or lexsort(keys))
    rng = np.random.default_rng(11)
    for trial in range(300):
        roads, lanes = int(rng.integers(1, 5)), int(rng.integers(1, 5))
        n_veh = int(rng.integers(0, 12)) * roads
        n = n_veh + int(rng.integers(0, 4))
        x = rng.uniform(-10, 300, n)
        if trial % 3 == 0:  # exact ties, signed zeros
            x = np.round(x / 20) * 20
            x[rng.random(n) < 0.1] = -0.0
        if trial % 5 == 0:  # rounding ties: x - sx equal for distinct x
            x = 1e16 + rng.integers(0, 6, n) * 1.0
        y = rng.integers(-1, lanes + 1, n) * 4.0 + rng.normal(0, 1.5, n) * (rng.random(n) < 0.3)
        if trial % 4 == 0:
            for values in (x, y):
                values[rng.random(n) < 0.05] = rng.choice([np.nan, np.inf, -np.inf])
        road = None
        if roads > 1 or trial % 2:
            road = rng.integers(0, roads, n).astype(np.int64)
        sx = rng.choice([0.0, 0.1, -3.3, 4.0], lanes) if trial % 5 else np.full(lanes, 3.0)
        sy = np.arange(lanes) * 4.0
        hw = np.full(lanes, 3.0)
        far = trial % 5 == 0 or rng.random() < 0.5  # the rounding ties' x (1e16) on the lanes
        min_s, max_s = np.full(lanes, -5.0), np.full(lanes, 2e16 if far else 250.0)
        front, rear = substep.lane_neighbours(x, y, road, n_veh, sx, sy, hw, min_s, max_s)
        for j in range(lanes):
            lane = (sx[j], sy[j], hw[j], min_s[j], max_s[j])
            expected = stock_neighbour_scan(x, y, road, n_veh, lane)
            got = list(zip(front[j].tolist(), rear[j].tolist(), strict=True))
            assert got == expected, (trial, j)
    if not compiled:
        assert any(resorts)  # the tie path ran


def test_separation_filter_never_skips_a_stock_collision():
    """Pairs that ``_surely_separated`` skips are pairs where the stock polygon test finds neither
    an intersection nor a future intersection."""
    env = make_highway("highway-fast-v0", {"vehicles_count": 2})
    env.reset(seed=0)
    a, b = env.unwrapped.road.vehicles[:2]
    rng = np.random.default_rng(1)
    dt = 1 / 5
    skipped = 0
    for _ in range(3000):
        a.position = np.array([rng.uniform(0, 300), rng.choice([0.0, 4.0, 8.0])])
        b.position = a.position + np.array([rng.uniform(-8, 8), rng.uniform(-5, 5)])
        a.heading, b.heading = rng.normal(0, 0.15, 2).tolist()
        a.speed, b.speed = rng.uniform(0, 35, 2).tolist()
        positions = np.array([a.position, b.position])
        speed = np.array([a.speed, b.speed])
        sep = sim_road._surely_separated(
            [a, b], positions, speed, np.array([0]), np.array([1]), dt
        )[0]
        if sep:
            skipped += 1
            inter, will, _ = utils.are_polygons_intersecting(
                a.polygon(), b.polygon(), a.velocity * dt, b.velocity * dt
            )
            assert not inter and not will
    assert skipped > 500
    env.close()


def test_vector_exact_checks():
    assert substep.VECTOR_EXACT
    assert substep._check_vector_exact()


def test_array_helpers_match_scalar_semantics():
    """``_clip``/``_clip_nan_bounds``/``_not_zero`` reproduce the scalar helpers, signed zeros
    and NaN included."""
    import itertools
    import math

    from safelane.sim import _exact

    def same(a, b):
        return np.float64(a).tobytes() == np.float64(b).tobytes() or (a != a and b != b)

    values = [-0.0, 0.0, 0.25, -0.25, 1.0, -1.0, 3.0, -3.0, 1e-3, -1e-3, math.inf, -math.inf]
    xs = np.array([*values, math.nan])
    for lo, hi in itertools.product(values, repeat=2):
        got = substep._clip(xs, lo, hi)
        for x, g in zip(xs.tolist(), got.tolist(), strict=True):
            assert same(g, _exact.clip(x, lo, hi)), (x, lo, hi)
    for lo, hi in itertools.product([*values, math.nan], repeat=2):
        got = substep._clip_nan_bounds(xs, lo, hi)
        for x, g in zip(xs.tolist(), got.tolist(), strict=True):
            assert same(g, _exact.clip(x, lo, hi)), (x, lo, hi)
    for x, g in zip(xs.tolist(), substep._not_zero(xs).tolist(), strict=True):
        assert same(g, utils.not_zero(x)), x


def test_compiled_closest_lanes_are_the_numpy_ones(monkeypatch):
    """``kernels.closest_lanes`` (numba) gives ``substep.closest_lanes``' numpy answers: the
    first lane of the smallest distance (ties between lanes included), and the same NaN rows."""
    assert kernels.ENABLED
    rng = np.random.default_rng(3)
    for trial in range(200):
        k, n = int(rng.integers(1, 6)), int(rng.integers(0, 80))
        lanes = [((0, 1, j), float(rng.choice([0.0, -2.5])), 4.0 * j, 300.0, 0.0) for j in range(k)]
        x = rng.uniform(-20.0, 330.0, n)
        y = rng.uniform(-3.0, 4.0 * k + 3.0, n)
        if trial % 3 == 0:  # exact ties: halfway between two lanes, signed zeros, lane ends
            y = np.round(y / 2.0) * 2.0
            x = rng.choice([-0.0, 0.0, 300.0, 297.5, 150.0], n)
        heading = rng.normal(0.0, 0.3, n) if trial % 2 else rng.uniform(-7.0, 7.0, n)
        if trial % 4 == 0 and n:
            for values in (x, y, heading):
                values[rng.random(n) < 0.05] = rng.choice([np.nan, np.inf, -np.inf])
        results = []
        for compiled in (True, False):
            monkeypatch.setattr(kernels, "ENABLED", compiled)
            with np.errstate(invalid="ignore"):  # the remainder of an infinite heading
                results.append(substep.closest_lanes(x, y, heading, lanes))
        (best_c, bad_c), (best_n, bad_n) = results
        np.testing.assert_array_equal(bad_c, bad_n)
        np.testing.assert_array_equal(best_c[~bad_c], best_n[~bad_n])
