"""One simulation substep vectorised across vehicles, bit-identical to highway-env 1.12.1.

:class:`~safelane.sim.road.FastRoad` hands ``Road.act`` and the kinematic part of ``Road.step`` to
this module when every vehicle is of a fast class (:data:`VECTOR_TYPES`), every lane is an axis
lane (:func:`~safelane.sim.road.axis_info`) and the numpy build passed the import-time checks
(:data:`VECTOR_EXACT`). Otherwise the scalar fast paths run.

**Why the order of operations is unchanged.** ``Road.act`` calls ``act()`` of every vehicle in list
order and only then ``Road.step`` moves them, so during ``act`` no position, speed, heading or lane
changes. What an ``IDMVehicle.act`` writes is its own ``target_lane_index`` and ``timer`` (lane
decisions: ``follow_road`` and ``change_lane_policy``) and its own ``action``. The only state of
*other* vehicles that an ``act`` reads and that another ``act`` writes is ``target_lane_index``
(``change_lane_policy`` aborts a lane change when another vehicle targets the same lane), and no
``act`` reads another vehicle's ``action``. Hence :func:`act` runs in phases:

0. the MOBIL decisions (``change_lane_policy`` with the lane-change timer elapsed and no lane change
   in progress) of all vehicles concerned, as arrays, when there are at least
   :data:`MOBIL_BATCH_MIN` of them: a decision only reads kinematic state (neighbours, speeds,
   headings, lanes, target speeds), never another vehicle's decision;
1. in list order: each vehicle's lane decisions, i.e. the decision of phase 0 applied (``timer = 0``
   and the new target lane) or, where it is not a no-op, the scalar
   :class:`~safelane.sim.vehicles.FastIDMVehicle` method (the end of the lane; MOBIL below the
   batch threshold), or, for a lane change in progress, its abort test (it reads the other
   vehicles' target lanes, hence the order: the vehicles it looks at are selected from an array of
   target-lane ranks kept up to date along the loop, the distance test stays scalar); plus the
   whole ``act()`` of any vehicle that is not a plain ``FastIDMVehicle`` (the ego);
2. for all the IDM vehicles at once: steering control, front vehicle on the current and, while
   changing lane, target lane (one ``searchsorted`` per lane on the per-``act`` lane index of
   :class:`~safelane.sim.road.FastRoad`, with the stock tie-breaking), IDM accelerations.

Every vehicle sees the same values as in the stock loop, because phases 0 and 2 only read kinematic
state and each vehicle's own (final) ``target_lane_index``.

:func:`kinematic_step` moves all vehicles at once (``Vehicle.clip_actions``, ``Vehicle.step``, the
lane of ``on_state_update``); vehicles do not interact during ``Road.step`` before the collision
checks, which :class:`~safelane.sim.road.FastRoad` runs afterwards, pair by pair in the stock order.

**Why the floats are the same.** Each array expression is the stock scalar expression, operation for
operation, in the same order (IEEE ``+ - * /``, ``sqrt`` and ``abs`` are correctly rounded or exact,
in numpy arrays as in Python floats). Python's ``max``/``min``/``np.clip``/``utils.not_zero`` are
replaced by ``np.where`` on the same comparisons (so signed zeros and NaN come out the same; numpy's
``maximum``/``minimum`` kernels are not used). The transcendental functions (``sin``, ``cos``,
``tan``, ``arcsin``, ``arctan``), ``power``, the float remainder and the 2-vector ``np.dot`` are
called on arrays only when :func:`_check_vector_exact` found, at import, that the array call gives
the bits of the scalar call the stock code makes on a few thousand arguments, including signed zeros
and special values (numpy may use SIMD kernels for arrays; on the builds checked they are the same
code as for scalars). The 2-vector ``np.dot`` is the one call whose rounding differs between CPUs:
on some it is ``0.0 + a0*b0 + a1*b1``, on others (e.g. AVX-512 Xeons) BLAS fuses a multiply-add. So the
row-wise dot is chosen at import among array forms (:data:`ROW_DOTS`: the plain expression,
``np.vecdot``, a batched ``matmul``) as the first that gives ``np.dot``'s bits on every checked
pair (:data:`ROW_DOT`). If any check fails, or no form matches, :data:`VECTOR_EXACT` is False and
the scalar paths are used.

What stays scalar, and why: the ego's ``act`` (``ControlledVehicle``/``MDPVehicle`` code, one
vehicle); the gap test of a lane-change abort (a few vehicles, in list order); MOBIL below
:data:`MOBIL_BATCH_MIN` vehicles (numpy's per-call overhead exceeds the scalar cost); the polygon
test of ``handle_collisions`` on the pairs the broad phases of :mod:`safelane.sim.road` keep (rare,
and its separating-axis arithmetic with ``np.dot``/``@`` is not reproduced); impacts, NaNs, the
writes to each vehicle's Python attributes (position arrays are updated in place, as in
``Vehicle.step``).
"""

from __future__ import annotations

import math

import numpy as np
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

from safelane.sim import _exact, kernels
from safelane.sim.road import axis_info
from safelane.sim.vehicles import (
    FastIDMVehicle,
    FastMDPVehicle,
    has_stock_kinematics,
    projected_speed_difference,
)

__all__ = [
    "ROW_DOT",
    "VECTOR_EXACT",
    "VECTOR_TYPES",
    "act",
    "kinematic_step",
    "register_vector_type",
]

_PI = np.pi
_TWO_PI = 2 * np.pi

# ------------------------------------------------------------------ import-time exactness checks


def _same_bits(a, b) -> bool:
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


def _stacked(a0, a1):
    return np.stack([np.asarray(a0, dtype=np.float64), np.asarray(a1, dtype=np.float64)], axis=-1)


#: Array forms of ``np.dot`` of two 2-vectors, row by row: ``f(a0, a1, b0, b1)`` for the rows
#: ``(a0[i], a1[i])`` and ``(b0[i], b1[i])``, in order of preference (the cheapest first).
ROW_DOTS = {
    # a sum from +0.0 without fused multiply-adds (+ 0.0 makes a -0.0 sum +0.0, as from 0.0)
    "a0*b0 + a1*b1 + 0.0": lambda a0, a1, b0, b1: a0 * b0 + a1 * b1 + 0.0,
    "np.vecdot": lambda a0, a1, b0, b1: np.vecdot(_stacked(a0, a1), _stacked(b0, b1)),
    "matmul": lambda a0, a1, b0, b1: (_stacked(a0, a1)[:, None, :] @ _stacked(b0, b1)[:, :, None])[
        :, 0, 0
    ],
}


def _choose_row_dot() -> str | None:
    """The first of :data:`ROW_DOTS` that reproduces ``np.dot`` on IDM's ``desired_gap``
    arguments (a velocity difference and a unit direction), or None."""
    rng = np.random.default_rng(2024)
    a = np.concatenate([rng.normal(0, 5, (2000, 2)), rng.normal(0, 30, (1000, 2))])
    h = np.concatenate([rng.normal(0, 0.1, 2000), rng.uniform(-np.pi, np.pi, 1000)])
    a[:20] = [[0.0, 0.0], [-0.0, 0.0], [1.0, -1.0], [1e-300, 1e-300], [-5.0, 0.0]] * 4
    b = np.stack([np.cos(h), np.sin(h)], axis=1)
    dots = [np.dot(a[k], b[k]) for k in range(len(a))]
    for name, dot in ROW_DOTS.items():
        try:
            if _same_bits(dot(a[:, 0], a[:, 1], b[:, 0], b[:, 1]), dots):
                return name
        except (AttributeError, TypeError, ValueError):  # np.vecdot: numpy >= 2.0
            continue
    return None


ROW_DOT: str | None = _choose_row_dot()
"""The form of :data:`ROW_DOTS` that gives ``np.dot``'s bits on this CPU and numpy (None: none)."""
_row_dot = ROW_DOTS[ROW_DOT] if ROW_DOT else None


def _check_vector_exact() -> bool:
    """Do the array calls used below give the bits of the stock scalar calls?"""
    rng = np.random.default_rng(12345)
    special = [0.0, -0.0, 1e-300, -1e-300, 0.5, -0.5, 1.0, -1.0, math.pi, -math.pi]
    small = np.concatenate([rng.normal(0, 0.05, 1500), rng.normal(0, 1.0, 1500), special])
    big = np.concatenate([rng.uniform(-50, 50, 1000), rng.uniform(-1e4, 1e4, 1000), special])
    unit = np.clip(np.concatenate([rng.uniform(-1, 1, 2000), special]), -1, 1)
    for func, xs in (
        (np.sin, small),
        (np.sin, big),
        (np.cos, small),
        (np.cos, big),
        (np.tan, small),
        (np.arctan, small),
        (np.arctan, big),
        (np.arcsin, unit),
    ):
        xs = np.ascontiguousarray(xs, dtype=np.float64)
        if not _same_bits(func(xs), [func(x) for x in xs.tolist()]):
            return False
    # np.power(x, DELTA) with per-vehicle exponents, np.power(x, 2)
    base = np.abs(np.concatenate([rng.uniform(0, 2, 2000), rng.normal(0, 30, 1000), special]))
    expo = rng.uniform(3.5, 4.5, base.size)
    expo[:10] = 4.0
    if not _same_bits(
        np.power(base, expo),
        [np.power(b, e) for b, e in zip(base.tolist(), expo.tolist(), strict=True)],
    ):
        return False
    signed = np.concatenate([-base, base])
    if not _same_bits(np.power(signed, 2), [np.power(b, 2) for b in signed.tolist()]):
        return False
    # Python float % (utils.wrap_to_pi) vs np.remainder, on floats and np.float64
    angles = np.concatenate([small, big, small + math.pi, -small - math.pi])
    ref = [(x + math.pi) % _TWO_PI for x in angles.tolist()]
    ref64 = [(x + _PI) % _TWO_PI for x in angles]
    if not (_same_bits((angles + _PI) % _TWO_PI, ref) and _same_bits(ref, ref64)):
        return False
    if ROW_DOT is None:  # np.dot of two 2-vectors (IDMVehicle.desired_gap): see ROW_DOTS
        return False
    return bool(_exact.ZERO_SHORTCUTS_EXACT and _exact.CLIP_EXACT)


VECTOR_EXACT: bool = _check_vector_exact()
"""True when numpy's array kernels reproduce the stock scalar calls (checked at import)."""

# ------------------------------------------------------------------ scalar semantics on arrays

_where = np.where
_isnan = np.isnan


def _clip(x, lo, hi):
    """:func:`safelane.sim._exact.clip` (= ``np.clip`` on a scalar) element-wise, for bounds that
    are not NaN: ``x == x and not x >= lo`` is then ``x < lo``, and likewise for ``hi``."""
    x = _where(x < lo, lo, x)
    return _where(x > hi, hi, x)


def _clip_nan_bounds(x, lo, hi):
    """:func:`safelane.sim._exact.clip` element-wise, for any bounds (NaN included)."""
    notnan = x == x
    x = _where(notnan & ~(x >= lo), lo, x)
    return _where((x == x) & ~(x <= hi), hi, x)


def _not_zero(x, eps=1e-2):
    """``utils.not_zero`` element-wise."""
    return _where(np.abs(x) > eps, x, _where(x >= 0, eps, -eps))


# ------------------------------------------------------------------ which vehicles

#: Vehicle classes whose ``act`` keeps the contract the two phases rely on (the fast classes and
#: the ones registered by :func:`register_vector_type`): it writes only the vehicle's own lane
#: decisions (``target_lane_index``, ``timer``) and ``action``; it changes no position, speed,
#: heading, lane or ``target_speed`` of any vehicle; it reads no other vehicle's ``action``.
#: Their ``lane_distance_to``/``direction``/``velocity`` are those of the fast vehicle classes.
VECTOR_TYPES: set[type] = {FastIDMVehicle, FastMDPVehicle}

# Vehicles whose step is ``_fast_kinematic_step`` (after ``timer += dt`` for IDM vehicles).
_KINEMATIC_STEP: dict[type, bool] = {}

# Class constants read by the vectorised code: an instance attribute of the same name sends the
# vehicle to the scalar path.
_IDM_CONSTANTS = frozenset(
    {
        "KP_LATERAL",
        "KP_HEADING",
        "LENGTH",
        "MAX_STEERING_ANGLE",
        "COMFORT_ACC_MAX",
        "COMFORT_ACC_MIN",
        "DISTANCE_WANTED",
        "TIME_WANTED",
        "ACC_MAX",
        "POLITENESS",
        "LANE_CHANGE_MIN_ACC_GAIN",
        "LANE_CHANGE_MAX_BRAKING_IMPOSED",
        "LANE_CHANGE_DELAY",
        "act",
        "steering_control",
        "acceleration",
        "desired_gap",
        "follow_road",
        "change_lane_policy",
        "mobil",
        "lane_distance_to",
    }
)
_STEP_CONSTANTS = frozenset(
    {"MAX_SPEED", "MIN_SPEED", "LENGTH", "step", "clip_actions", "on_state_update"}
)


def register_vector_type(cls: type) -> type:
    """Declare that ``cls`` (a subclass of a fast vehicle class) keeps the contract of
    :data:`VECTOR_TYPES`; its ``act`` runs scalar in phase 1 (its ``step`` is vectorised if it is
    the fast classes' one)."""
    if not issubclass(cls, (FastIDMVehicle, FastMDPVehicle)):
        raise TypeError(f"{cls!r} is not a subclass of a fast vehicle class")
    VECTOR_TYPES.add(cls)
    return cls


def _timer_step(cls: type):
    """``True``/``False``: ``cls.step`` is ``FastIDMVehicle.step``/``FastMDPVehicle.step``; ``None``: other."""
    known = _KINEMATIC_STEP.get(cls, 0)
    if known == 0:
        step = cls.step
        if step is FastIDMVehicle.step:
            known = True
        elif step is FastMDPVehicle.step:
            known = False
        else:
            known = None
        if known is not None and (
            cls.clip_actions is not Vehicle.clip_actions
            or cls.on_state_update is not Vehicle.on_state_update
        ):
            known = None
        _KINEMATIC_STEP[cls] = known
    return known


# ------------------------------------------------------------------ Road.act


#: Smallest number of vehicles deciding on a lane change in one substep for which the MOBIL
#: decisions are computed as arrays (below it, the scalar ``change_lane_policy`` runs; both give the
#: same result, the tests run both).
MOBIL_BATCH_MIN = 2


class _ItemData:
    """Data of all road items (vehicles, then non-landmark objects) read by the IDM and MOBIL
    models, gathered once per ``Road.act``: no ``act`` of a :data:`VECTOR_TYPES` vehicle changes
    positions, speeds, headings, lanes or target speeds. ``ok`` is False when some item is not
    supported (a vehicle off the axis lanes, a vehicle among the objects)."""

    def __init__(self, items, vehicles, positions):
        n = len(items)
        n_veh = len(vehicles)
        self.items = items
        self.x = positions[:, 0].copy()
        self.y = positions[:, 1].copy()
        self.speed = np.array([o.speed for o in items], dtype=np.float64)
        self.heading = np.array([o.heading for o in items], dtype=np.float64)
        self.cos = np.cos(self.heading)
        self.sin = np.sin(self.heading)
        self.is_vehicle = np.zeros(n, dtype=bool)
        self.is_vehicle[:n_veh] = True
        self.ok = not any(isinstance(o, Vehicle) for o in items[n_veh:])
        self.stock_kinematics = np.array([has_stock_kinematics(o) for o in items], dtype=bool)
        target_speed = [getattr(v, "target_speed", 0) for v in vehicles]
        lanes = [v.lane for v in vehicles]
        infos = [axis_info(lane) for lane in lanes]
        if any(info is None for info in infos):
            self.ok = False
            return
        limits = [lane.speed_limit for lane in lanes]
        pad = [0.0] * (n - n_veh)
        self.target_speed = np.array(target_speed + pad, dtype=np.float64)
        self.lane_sx = np.array([info.sx for info in infos] + pad, dtype=np.float64)
        self.has_limit = np.array([lim is not None for lim in limits] + pad, dtype=bool)
        self.limit = np.array(
            [0.0 if lim is None else lim for lim in limits] + pad, dtype=np.float64
        )


def _idm_accelerations(data: _ItemData, ego, front, delta, time_wanted=None):
    """``IDMVehicle.acceleration(ego_vehicle=items[ego], front_vehicle=items[front])`` of a
    :class:`FastIDMVehicle` with exponent ``delta`` and time gap ``time_wanted`` (``TIME_WANTED``;
    ``None``: the class's), per row (``-1``: ``None``), as :meth:`FastIDMVehicle.acceleration`
    computes it (``0`` when the ego is not a vehicle)."""
    cls = FastIDMVehicle
    items = data.items
    valid = ego >= 0
    e = np.maximum(ego, 0)
    valid &= data.is_vehicle[e]
    sp = data.speed[e]
    ets = data.target_speed[e]
    ets = _where(data.has_limit[e], _clip_nan_bounds(ets, 0, data.limit[e]), ets)
    comfort = cls.COMFORT_ACC_MAX
    # (masked rows compute on the data of item 0: finite values, no division by zero)
    acc = comfort * (1 - np.power(_where(sp < 0, 0.0, sp) / np.abs(_not_zero(ets)), delta))
    has_front = valid & (front >= 0)
    if has_front.any():
        f = np.maximum(front, 0)
        # lane_distance_to on the ego's (axis) lane
        sx = data.lane_sx[e]
        d = (data.x[f] - sx) - (data.x[e] - sx)
        d = _where(np.abs(d) > 1e-2, d, _where(d >= 0, 1e-2, -1e-2))
        # desired_gap: np.dot(ego.velocity - front.velocity, ego.direction)
        ce = data.cos[e]
        sne = data.sin[e]
        so = data.speed[f]
        a = sp * ce - so * data.cos[f]
        b = sp * sne - so * data.sin[f]
        dv = _row_dot(a, b, ce, sne)
        odd = has_front & ~(data.stock_kinematics[e] & data.stock_kinematics[f])
        for q in np.flatnonzero(odd).tolist():
            dv[q] = projected_speed_difference(items[ego[q]], items[front[q]])
        ab = -cls.COMFORT_ACC_MAX * cls.COMFORT_ACC_MIN
        tau = cls.TIME_WANTED if time_wanted is None else time_wanted
        d_star = cls.DISTANCE_WANTED + sp * tau + sp * dv / (2 * math.sqrt(ab))
        acc = _where(has_front, acc - comfort * np.power(d_star / d, 2), acc)
    return _where(valid, acc, 0.0)


class _Neighbours:
    """Front and rear neighbours of every vehicle on every lane, as ``Road.neighbour_vehicles``
    finds them (``front[j, k]``, ``rear[j, k]``: item index, ``-1`` for none), for all lanes and
    vehicles at once (computed on first use; positions do not change during ``act``).

    As in :meth:`~safelane.sim.road.FastRoad._lane_entry`, the objects on lane ``j`` are those
    that pass ``on_lane(margin=1)`` on exact coordinates, ordered by ``s`` then by list position;
    each query gets the index ``bisect_left`` would give (a query before the objects of equal
    ``s``; :func:`lane_neighbours` counts them along one sort of the items). The front is the last
    object in list order among the smallest ``s >= s_q``, skipping the querying vehicle; the rear
    the first one among the largest ``s < s_q``. A NaN ``s_q`` has neither.
    """

    def __init__(self, road, lanes, data: _ItemData, n_veh: int):
        self.road = road
        self.lanes = lanes
        self.data = data
        self.n_veh = n_veh
        self.front = None
        self.rear = None

    def need(self, ranks=None) -> None:
        if self.front is None:
            self._compute()

    def _compute(self) -> None:
        network = self.road.network
        infos = [axis_info(network.get_lane(lane[0])) for lane in self.lanes]
        self.front, self.rear = lane_neighbours(
            self.data.x,
            self.data.y,
            None,
            self.n_veh,
            np.array([i.sx for i in infos], dtype=np.float64),
            np.array([i.sy for i in infos], dtype=np.float64),
            np.array([i.on_lane_half_width_margin1 for i in infos], dtype=np.float64),
            np.array([i.on_lane_min_s for i in infos], dtype=np.float64),
            np.array([i.on_lane_max_s for i in infos], dtype=np.float64),
        )


def lane_neighbours(x, y, road, n_veh, sx, sy, hw, min_s, max_s):
    """``(front, rear)``: ``front[j, k]``/``rear[j, k]``, the item that ``Road.neighbour_vehicles``
    finds ahead of/behind vehicle ``k`` on lane ``j`` (``-1``: none), for items at ``(x, y)`` of
    which the first ``n_veh`` are the vehicles (see :class:`_Neighbours`).

    ``road`` (an int array, or None for one road) gives each item's road: the lanes ``sx ...
    max_s`` are those of every road, and an item only sees the items of its own road (the
    results of a road are the same as when it is alone).

    The answers of a stock scan: the objects of each lane are ordered by their s on it, then by
    position (a query comes before the objects at its own s), and each query counts the objects
    before it. One sort of the items by road and x gives both: s = x - sx never decreases along
    it (the rounding is monotone), so each lane's objects come in that order (by position where
    a rounding tie gives unequal x the same s: then sorted again), and a cumulative count along
    it gives each query's count (``tests/test_fast_sim_*``: identical to the stock scans).

    Where numba imports (:data:`safelane.sim.kernels.ENABLED`) the compiled scan of
    :func:`safelane.sim.kernels.lane_neighbours` answers instead (4-6x faster at 20 roads)."""
    if kernels.ENABLED:
        return kernels.lane_neighbours(x, y, road, n_veh, sx, sy, hw, min_s, max_s)
    k = sx.size
    n = x.size
    S = x[None, :] - sx[:, None]
    lat = y[None, :] - sy[:, None]
    on = (np.abs(lat) <= hw[:, None]) & (min_s[:, None] <= S) & (max_s[:, None] > S)
    n_roads = int(road.max()) + 1 if road is not None and road.size else 1
    n_keys = k * n_roads
    n_q = k * n_veh
    front = np.full(n_q, -1, dtype=np.int64)
    rear = np.full(n_q, -1, dtype=np.int64)
    if not (n_veh and on.any()):
        return front.reshape(k, n_veh), rear.reshape(k, n_veh)
    # The items by road and x (stable: by position among equal x). Along them each lane's s
    # (x - sx: the rounding is monotone) never decreases within a road.
    if road is None:
        order = np.argsort(x, kind="stable")
        item_road = np.zeros(n, dtype=np.int64)
    else:
        order = np.lexsort((x, road))
        item_road = road
    r_sorted = item_road[order]
    new_road = np.empty(n, dtype=bool)
    new_road[:1] = True
    new_road[1:] = r_sorted[1:] != r_sorted[:-1]
    on_sorted = on[:, order]
    s_sorted = S[:, order]
    # The objects on each lane key (lane-major: key = lane * roads + road) by s, then position:
    # the items' order, but where a rounding tie makes equal s of unequal x, by position.
    ej, at_sorted = np.nonzero(on_sorted)
    E_j = ej * n_roads + r_sorted[at_sorted]
    E_s = s_sorted[ej, at_sorted]
    E_p = order[at_sorted]
    same = (E_j[1:] == E_j[:-1]) & (E_s[1:] == E_s[:-1])
    if (same & (E_p[1:] < E_p[:-1])).any():
        ent = np.lexsort((E_p, E_s, E_j))
        E_j, E_s, E_p = E_j[ent], E_s[ent], E_p[ent]
        same = (E_j[1:] == E_j[:-1]) & (E_s[1:] == E_s[:-1])
    n_e = E_j.size
    lane_start = np.searchsorted(E_j, np.arange(n_keys + 1), "left")
    # g: the objects before each query (a query before the objects of its own s): those of the
    # keys before its own, and those of its key at a smaller s, i.e. at the items before its run
    # of equal s within its road
    pos = np.arange(n, dtype=np.int64)
    run = np.empty((k, n), dtype=bool)
    run[:, :1] = True
    run[:, 1:] = s_sorted[:, 1:] != s_sorted[:, :-1]
    run |= new_road
    run_start = np.maximum.accumulate(_where(run, pos, 0), axis=1)
    road_start = np.maximum.accumulate(_where(new_road, pos, 0))
    counts = np.zeros((k, n + 1), dtype=np.int64)
    np.cumsum(on_sorted, axis=1, out=counts[:, 1:])
    flat = counts.ravel()
    rows = (np.arange(k, dtype=np.int64) * (n + 1))[:, None]
    below_sorted = flat[run_start + rows] - flat[road_start[None, :] + rows]
    at = np.empty(n, dtype=np.int64)
    at[order] = pos
    p = at[:n_veh]
    q_k = np.tile(np.arange(n_veh, dtype=np.int64), k)
    q_j = (np.arange(k, dtype=np.int64) * n_roads)[:, None] + item_road[None, :n_veh]
    q_j = q_j.ravel()
    q_s = S[:, :n_veh].ravel()
    start = lane_start[q_j]
    end = lane_start[q_j + 1]
    g = start + below_sorted[:, p].ravel()
    gid = np.concatenate([[0], np.cumsum(~same)])
    g_last = np.searchsorted(gid, gid, "right") - 1
    g_first = np.searchsorted(gid, gid, "left")
    nan = _isnan(q_s)
    m = g_last[np.minimum(g, n_e - 1)]
    cand = E_p[m]
    prev = E_p[np.maximum(m - 1, 0)]
    nxt = E_p[g_last[np.minimum(m + 1, n_e - 1)]]
    front = _where(cand != q_k, cand, _where(m > g, prev, _where(m + 1 < end, nxt, -1)))
    front = _where((g < end) & ~nan, front, -1)
    rear = _where((g > start) & ~nan, E_p[g_first[np.maximum(g - 1, 0)]], -1)
    return front.reshape(k, n_veh), rear.reshape(k, n_veh)


def mobil_accepts(data, front, rear, me, j_new, j_old, delta, time_wanted=None):
    """``IDMVehicle.mobil(lane j_new)`` of vehicle ``me`` on lane ``j_old`` (no route), per row:
    its six IDM accelerations in one call (rows are independent). ``front``/``rear``: the
    neighbour tables of :func:`lane_neighbours`; ``delta``, ``time_wanted``: the deciding
    vehicle's ``DELTA`` and ``TIME_WANTED`` (``None``: the class's)."""
    cls = FastIDMVehicle
    m = me.size
    new_front = front[j_new, me]
    new_rear = rear[j_new, me]
    old_front = front[j_old, me]
    old_rear = rear[j_old, me]
    egos = np.concatenate([new_rear, new_rear, me, me, old_rear, old_rear])
    fronts = np.concatenate([new_front, me, new_front, old_front, me, old_front])
    tau = None if time_wanted is None else np.tile(time_wanted, 6)
    accs = _idm_accelerations(data, egos, fronts, np.tile(delta, 6), tau)
    (
        new_following_a,
        new_following_pred_a,
        self_pred_a,
        self_a,
        old_following_a,
        old_following_pred_a,
    ) = accs.reshape(6, m)
    unsafe = new_following_pred_a < -cls.LANE_CHANGE_MAX_BRAKING_IMPOSED
    jerk = (
        self_pred_a
        - self_a
        + cls.POLITENESS
        * (new_following_pred_a - new_following_a + old_following_pred_a - old_following_a)
    )
    return ~unsafe & ~(jerk < cls.LANE_CHANGE_MIN_ACC_GAIN)


def _mobil_decisions(road, candidates, data: _ItemData, nb: _Neighbours, rank: dict):
    """The lane-change decision of ``IDMVehicle.change_lane_policy`` (timer elapsed, no lane change
    in progress, no route) of each ``(k, vehicle)`` of ``candidates``, all at once: ``{k: new
    target lane index or None}``. A decision only depends on kinematic state, which no ``act``
    changes; the caller applies it at the vehicle's turn in list order.
    """
    network = road.network
    get_lane = network.get_lane
    rows = []  # (k, vehicle, candidate lane index)
    xs = data.x
    ys = data.y
    for k, v in candidates:
        x = float(xs[k])
        y = float(ys[k])
        moving = not abs(v.speed) < 1
        for lane_index in network.side_lanes(v.lane_index):
            lane = get_lane(lane_index)
            info = axis_info(lane)
            # AbstractLane.is_reachable_from on exact local coordinates
            s_l = x - info.sx
            if lane.forbidden or not (
                abs(y - info.sy) <= 2 * lane.width_at(s_l)
                and 0 <= s_l < lane.length + lane.VEHICLE_LENGTH
            ):
                continue
            if moving:  # "Only change lane when the vehicle is moving"
                rows.append((k, v, lane_index))
    decisions = {k: None for k, _ in candidates}
    if not rows:
        return decisions
    me = np.array([k for k, _, _ in rows], dtype=np.int64)
    j_new = [rank[lane_index] for _, _, lane_index in rows]
    j_old = [rank[v.lane_index] for _, v, _ in rows]
    nb.need(j_new + j_old)
    delta = np.array([v.DELTA for _, v, _ in rows], dtype=np.float64)
    accept = mobil_accepts(
        data,
        nb.front,
        nb.rear,
        me,
        np.array(j_new, dtype=np.int64),
        np.array(j_old, dtype=np.int64),
        delta,
    )
    for (k, _, lane_index), ok in zip(rows, accept.tolist(), strict=True):
        if ok:  # the last accepted side lane wins, as in the stock loop
            decisions[k] = lane_index
    return decisions


def _abort_lane_change(v, k, vehicles, cur_rank, tgt_rank, rank) -> None:
    """``IDMVehicle.change_lane_policy`` of vehicle ``k`` with a lane change in progress.

    The stock loop looks, in list order, for another ``ControlledVehicle`` (every vehicle here)
    that targets the same lane without being on it, and aborts the lane change if it is ahead
    within the desired gap. The ranks of the current and target lanes (``tgt_rank`` up to date
    for the vehicles that already acted) select the same vehicles, in the same order; the
    distance test is the scalar one.
    """
    target = v.target_lane_index
    if v.lane_index[:2] != target[:2]:
        return
    t = rank[target]
    for j in np.flatnonzero((tgt_rank == t) & (cur_rank != t)).tolist():
        if j == k:
            continue
        other = vehicles[j]
        d = v.lane_distance_to(other)
        d_star = v.desired_gap(v, other)
        if 0 < d < d_star:
            v.target_lane_index = v.lane_index
            break


def idm_actions(data, front, r, jc, jt, delta, sy_t, h_t, time_wanted=None):
    """``(steering, acceleration)`` of ``FastIDMVehicle.act`` for the vehicles ``r`` on lanes
    ``jc`` with their (final) target lanes ``jt`` (axis lanes at ``y = sy_t``, heading ``h_t``):
    ``steering_control`` and its clip, IDM on the front vehicle of the current lane (``front``, a
    table of :func:`lane_neighbours`) and, while changing lane, the minimum with the target lane's.
    ``delta``, ``time_wanted``: each vehicle's ``DELTA`` and ``TIME_WANTED`` (``None``: the class's)."""
    n = r.size
    cls = FastIDMVehicle
    speed = data.speed[r]
    heading = data.heading[r]
    # -- steering_control (FastIDMVehicle.steering_control on axis lanes), then act()'s clip
    nz_speed = _not_zero(speed)
    lateral_speed_command = -cls.KP_LATERAL * (data.y[r] - sy_t)
    heading_command = np.arcsin(_clip(lateral_speed_command / nz_speed, -1, 1))
    heading_ref = h_t + _clip(heading_command, -np.pi / 4, np.pi / 4)
    heading_rate_command = cls.KP_HEADING * (((heading_ref - heading + _PI) % _TWO_PI) - _PI)
    slip_angle = np.arcsin(_clip(cls.LENGTH / 2 / nz_speed * heading_rate_command, -1, 1))
    steering_angle = np.arctan(2 * np.tan(slip_angle))
    max_angle = cls.MAX_STEERING_ANGLE
    steering = _clip(_clip(steering_angle, -max_angle, max_angle), -max_angle, max_angle)
    # -- IDM: front vehicle on the current lane and, while changing lane, on the target lane
    ch = np.flatnonzero(jt != jc)
    egos = np.concatenate([r, r[ch]])
    fronts = np.concatenate([front[jc, r], front[jt[ch], r[ch]]])
    tau = None if time_wanted is None else np.concatenate([time_wanted, time_wanted[ch]])
    acc = _idm_accelerations(data, egos, fronts, np.concatenate([delta, delta[ch]]), tau)
    acceleration = acc[:n]
    if ch.size:
        acc2 = acc[n:]
        current = acceleration[ch]
        acceleration[ch] = _where(acc2 < current, acc2, current)
    return steering, _clip(acceleration, -cls.ACC_MAX, cls.ACC_MAX)


def act(road) -> bool:
    """``Road.act`` for a road of :data:`VECTOR_TYPES` vehicles; ``False`` (nothing done) if not
    applicable. Must be called with the road's neighbour index active."""
    vehicles = road.vehicles
    network = road.network
    axis_lanes = getattr(network, "_axis_lanes", None)  # a FastRoadNetwork
    lanes = axis_lanes() if axis_lanes is not None else None
    if lanes is None:
        return False
    if road.neighbour_vehicles_connected_lanes and not all(
        road._connected_lanes_isolated(index) for index, *_ in lanes
    ):
        return False
    for v in vehicles:
        if type(v) not in VECTOR_TYPES:
            return False
    items = road._sl_items
    if items is None:
        items = [v for v in vehicles + road.objects if not isinstance(v, Landmark)]
        road._sl_items = items
    n_veh = len(vehicles)
    if len(items) < n_veh or any(items[k] is not vehicles[k] for k in range(n_veh)):
        return False
    positions = road._sl_positions
    if positions is None:
        positions = np.array([o.position for o in items], dtype=np.float64).reshape(len(items), 2)
        road._sl_positions = positions
    data = _ItemData(items, vehicles, positions)
    if not data.ok:
        return False
    rank = {lane[0]: j for j, lane in enumerate(lanes)}
    lane_sx = [lane[1] for lane in lanes]
    lane_thr = [axis_info(network.get_lane(lane[0])).after_end_threshold for lane in lanes]
    nb = _Neighbours(road, lanes, data, n_veh)
    xs = data.x.tolist()

    # Lane-change decisions of the IDM vehicles whose timer elapsed (MOBIL), computed together.
    decisions = {}
    candidates = []
    for k, v in enumerate(vehicles):
        if (
            type(v) is FastIDMVehicle
            and v.timer > v.LANE_CHANGE_DELAY
            and v.enable_lane_change
            and not v.crashed
            and v.lane_index == v.target_lane_index
            and not (v.route and v.route[0][2] is not None)
            and _IDM_CONSTANTS.isdisjoint(v.__dict__)
        ):
            j = rank[v.target_lane_index]
            if not xs[k] - lane_sx[j] > lane_thr[j]:  # else follow_road acts first: scalar
                candidates.append((k, v))
    if len(candidates) >= MOBIL_BATCH_MIN:
        decisions = _mobil_decisions(road, candidates, data, nb, rank)

    # Phase 1: lane decisions (and whole acts of other classes), in list order. ``tgt_rank``
    # follows every vehicle's target lane as the loop goes (the abort test reads them).
    cur_rank = np.array([rank[v.lane_index] for v in vehicles], dtype=np.int64)
    tgt_rank = np.array([rank[v.target_lane_index] for v in vehicles], dtype=np.int64)
    rows = []
    j_cur = []
    j_tgt = []
    delta = []
    for k, v in enumerate(vehicles):
        if type(v) is not FastIDMVehicle or not _IDM_CONSTANTS.isdisjoint(v.__dict__):
            v.act()
            tgt_rank[k] = rank[v.target_lane_index]
            continue
        if v.crashed:
            continue
        if k in decisions:  # IDMVehicle.change_lane_policy, decided above
            v.timer = 0
            target = decisions[k]
            if target is not None:
                v.target_lane_index = target
        else:
            j = rank[v.target_lane_index]
            if xs[k] - lane_sx[j] > lane_thr[j]:  # else FastIDMVehicle.follow_road is a no-op
                v.follow_road()
            if v.enable_lane_change:
                if v.lane_index != v.target_lane_index:
                    _abort_lane_change(v, k, vehicles, cur_rank, tgt_rank, rank)
                elif v.timer > v.LANE_CHANGE_DELAY:
                    v.change_lane_policy()  # MOBIL, scalar (below MOBIL_BATCH_MIN)
        jt_k = rank[v.target_lane_index]
        tgt_rank[k] = jt_k
        rows.append(k)
        j_cur.append(cur_rank[k])
        j_tgt.append(jt_k)
        delta.append(v.DELTA)
    if not rows:
        return True

    # Phase 2: steering, front vehicles and IDM accelerations of the IDM vehicles in ``rows``.
    r = np.array(rows, dtype=np.int64)
    jt = np.array(j_tgt, dtype=np.int64)
    jc = np.array(j_cur, dtype=np.int64)
    ch = np.flatnonzero(jt != jc)
    nb.need(j_cur + [j_tgt[c] for c in ch.tolist()])
    steering, acceleration = idm_actions(
        data,
        nb.front,
        r,
        jc,
        jt,
        np.array(delta, dtype=np.float64),
        np.array([lane[2] for lane in lanes], dtype=np.float64)[jt],
        np.array([lane[4] for lane in lanes], dtype=np.float64)[jt],
    )
    for k, st, ac in zip(rows, steering.tolist(), acceleration.tolist(), strict=True):
        vehicles[k].action = {"steering": st, "acceleration": ac}
    return True


# ------------------------------------------------------------------ Road.step (kinematics)


def _step_consts(cls: type):
    """``(timer, MAX_SPEED, MIN_SPEED, LENGTH / 2)`` for a class whose ``step`` is known, else None."""
    consts = _STEP_CLASS_CONSTS.get(cls, 0)
    if consts == 0:
        timer = _timer_step(cls)
        consts = None if timer is None else (timer, cls.MAX_SPEED, cls.MIN_SPEED, cls.LENGTH / 2)
        _STEP_CLASS_CONSTS[cls] = consts
    return consts


_STEP_CLASS_CONSTS: dict = {}


def kinematics(speed, heading, x, y, steer, acc, crashed, consts, dt):
    """``Vehicle.clip_actions`` then ``Vehicle.step`` (before ``on_state_update``) as arrays:
    ``(acceleration, x, y, heading, speed)`` after the step. ``steer``/``acc``: the commands
    (those of crashed vehicles already ``0.0``); ``consts``: ``(MAX_SPEED, MIN_SPEED, LENGTH / 2)``
    per row."""
    max_speed = consts[:, 0]
    min_speed = consts[:, 1]
    half_length = consts[:, 2]
    # Vehicle.clip_actions
    acc = _where(crashed, -1.0 * speed, acc)
    over = speed > max_speed
    cap = 1.0 * (max_speed - speed)
    acc = _where(over & (cap < acc), cap, acc)
    floor = 1.0 * (min_speed - speed)
    acc = _where(~over & (speed < min_speed) & (floor > acc), floor, acc)
    # Vehicle.step
    beta = np.arctan(1 / 2 * np.tan(steer))
    hb = heading + beta
    new_x = x + (speed * np.cos(hb)) * dt
    new_y = y + (speed * np.sin(hb)) * dt
    new_heading = heading + speed * np.sin(beta) / half_length * dt
    new_speed = speed + acc * dt
    return acc, new_x, new_y, new_heading, new_speed


def closest_lanes(x, y, heading, lanes):
    """``FastRoadNetwork.get_closest_lane_index`` of every row, as ranks in ``lanes``
    (``FastRoadNetwork._axis_lanes``), and whether a row has a NaN distance (then the rank is
    not meaningful: the scalar method must decide). Compiled where numba imports
    (:func:`safelane.sim.kernels.closest_lanes`: the same sums, bit for bit)."""
    lane_sx = np.array([lane[1] for lane in lanes])
    lane_sy = np.array([lane[2] for lane in lanes])
    lane_len = np.array([lane[3] for lane in lanes])
    angle = 1.0 * np.abs(((heading - lanes[0][4] + _PI) % _TWO_PI) - _PI)
    if kernels.ENABLED:
        return kernels.closest_lanes(x, y, angle, lane_sx, lane_sy, lane_len)
    s = x[:, None] - lane_sx[None, :]
    r_ = y[:, None] - lane_sy[None, :]
    t1 = s - lane_len[None, :]
    t2 = 0.0 - s
    dist = np.abs(r_) + _where(t1 < 0, 0.0, t1) + _where(t2 < 0, 0.0, t2) + angle[:, None]
    return np.argmin(dist, axis=1), _isnan(dist).any(axis=1)


def kinematic_step(road, dt: float) -> None:
    """``vehicle.step(dt)`` for every vehicle of the road, as arrays when every vehicle's ``step``
    is :meth:`FastIDMVehicle.step`/:meth:`FastMDPVehicle.step` (``timer += dt``, then
    ``Vehicle.step``); otherwise each vehicle steps on its own, in list order."""
    vehicles = road.vehicles
    network = road.network
    axis_lanes = getattr(network, "_axis_lanes", None)  # a FastRoadNetwork
    lanes = None
    if axis_lanes is not None and VECTOR_EXACT and not road.record_history:
        lanes = axis_lanes()
    consts = None
    if lanes is not None:
        consts = [_step_consts(type(v)) for v in vehicles]
        if None in consts or not all(_STEP_CONSTANTS.isdisjoint(v.__dict__) for v in vehicles):
            consts = None
    if consts is None:
        for v in vehicles:
            v.step(dt)
        return
    n = len(vehicles)
    if not n:
        return
    consts = np.array([c[1:] for c in consts], dtype=np.float64).reshape(n, 3)
    speed = np.array([v.speed for v in vehicles], dtype=np.float64)
    heading = np.array([v.heading for v in vehicles], dtype=np.float64)
    crashed = np.array([bool(v.crashed) for v in vehicles], dtype=bool)
    actions = [v.action for v in vehicles]
    # clip_actions: float() of the commands (those of a crashed vehicle are overwritten first)
    steer = np.array(
        [
            0.0 if c else float(a["steering"])
            for a, c in zip(actions, crashed.tolist(), strict=True)
        ],
        dtype=np.float64,
    )
    acc = np.array(
        [
            0.0 if c else float(a["acceleration"])
            for a, c in zip(actions, crashed.tolist(), strict=True)
        ],
        dtype=np.float64,
    )
    position = np.array([v.position for v in vehicles], dtype=np.float64).reshape(n, 2)

    acc, new_x, new_y, new_heading, new_speed = kinematics(
        speed, heading, position[:, 0], position[:, 1], steer, acc, crashed, consts, dt
    )
    best, bad = closest_lanes(new_x, new_y, new_heading, lanes)
    best = best.tolist()
    bad = bad.tolist()
    lane_objs = [network.get_lane(lane[0]) for lane in lanes]

    timers = [_STEP_CLASS_CONSTS[type(v)][0] for v in vehicles]
    rows = zip(
        vehicles,
        timers,
        actions,
        steer.tolist(),
        acc.tolist(),
        new_x.tolist(),
        new_y.tolist(),
        new_heading.tolist(),
        new_speed.tolist(),
        best,
        bad,
        strict=True,
    )
    for v, timer, action, st, ac, x, y, h, sp, k, nan in rows:
        if timer:
            v.timer += dt  # IDMVehicle.step
        action["steering"] = st
        action["acceleration"] = ac
        p = v.position
        p[0] = x
        p[1] = y
        v.heading = h
        v.speed = sp
        if v.impact is not None:
            p += v.impact
            v.crashed = True
            v.impact = None
            nan = True  # the lane depends on the moved position: scalar
        if nan:
            v.lane_index = network.get_closest_lane_index(p, h)
            v.lane = network.get_lane(v.lane_index)
        else:
            v.lane_index = lanes[k][0]
            v.lane = lane_objs[k]
