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
``act`` reads another vehicle's ``action``. Hence :func:`act` runs in two phases:

1. in list order, the lane decisions, scalar (:class:`~safelane.sim.vehicles.FastIDMVehicle`
   methods), and only for the vehicles where they are not a no-op (a lane change in progress, the
   lane-change timer elapsed, the end of the lane reached), plus the whole ``act()`` of any vehicle
   that is not a plain ``FastIDMVehicle`` (the ego);
2. for all remaining IDM vehicles at once: steering control, neighbour search (front vehicle on the
   current and, while changing lane, target lane) and IDM accelerations, as numpy arrays.

Every vehicle sees the same values as in the stock loop, because phase 2 only reads kinematic state
and each vehicle's own (final) ``target_lane_index``.

**Why the floats are the same.** Each array expression is the stock scalar expression, operation for
operation, in the same order (IEEE ``+ - * /``, ``sqrt`` and ``abs`` are correctly rounded or exact,
in numpy arrays as in Python floats). Python's ``max``/``min``/``np.clip``/``utils.not_zero`` are
replaced by ``np.where`` on the same comparisons (so signed zeros and NaN come out the same; numpy's
``maximum``/``minimum`` kernels are not used). The transcendental functions (``sin``, ``cos``,
``tan``, ``arcsin``, ``arctan``), ``power``, the float remainder and the 2-vector ``np.dot`` are
called on arrays only when :func:`_check_vector_exact` found, at import, that the array call gives
the bits of the scalar call the stock code makes on a few thousand arguments, including signed zeros
and special values (numpy may use SIMD kernels for arrays; on the builds checked they are the same
code as for scalars, and ``np.dot`` of two 2-vectors is ``a0*b0 + a1*b1`` without a fused
multiply-add). If any check fails, :data:`VECTOR_EXACT` is False and the scalar paths are used.

What stays scalar: lane decisions (MOBIL), ``handle_collisions`` on the pairs left by the broad phase
(see :mod:`safelane.sim.road`), vehicle impacts, anything with a NaN, the vehicles' own Python
attributes (each vehicle's position array is updated in place, as in ``Vehicle.step``).
"""

from __future__ import annotations

import math

import numpy as np
from highway_env import utils
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

from safelane.sim import _exact
from safelane.sim.road import axis_info
from safelane.sim.vehicles import (
    FastIDMVehicle,
    FastMDPVehicle,
    has_stock_kinematics,
    projected_speed_difference,
)

__all__ = ["VECTOR_EXACT", "VECTOR_TYPES", "act", "kinematic_step", "register_vector_type"]

_PI = np.pi
_TWO_PI = 2 * np.pi

# ------------------------------------------------------------------ import-time exactness checks


def _same_bits(a, b) -> bool:
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return a.shape == b.shape and a.tobytes() == b.tobytes()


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
    # np.dot of two 2-vectors (IDMVehicle.desired_gap) == a0 * b0 + a1 * b1
    a = rng.normal(0, 5, (2000, 2))
    h = rng.normal(0, 0.1, 2000)
    b = np.stack([np.cos(h), np.sin(h)], axis=1)
    dots = [np.dot(a[k], b[k]) for k in range(len(a))]
    if not _same_bits(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1], dots):
        return False
    return bool(_exact.ZERO_SHORTCUTS_EXACT and _exact.CLIP_EXACT)


VECTOR_EXACT: bool = _check_vector_exact()
"""True when numpy's array kernels reproduce the stock scalar calls (checked at import)."""

# ------------------------------------------------------------------ scalar semantics on arrays

_where = np.where
_isnan = np.isnan


def _clip(x, lo, hi):
    """:func:`safelane.sim._exact.clip` (= ``np.clip`` on a scalar) element-wise."""
    notnan = x == x
    x = _where(notnan & ~(x >= lo), lo, x)
    return _where(notnan & ~(x <= hi), hi, x)


def _not_zero(x, eps=1e-2):
    """``utils.not_zero`` element-wise."""
    return _where(np.abs(x) > eps, x, _where(x >= 0, eps, -eps))


# ------------------------------------------------------------------ which vehicles

#: Vehicle classes whose ``act``/``step`` this module knows (the stock fast classes and the ones
#: registered by :func:`register_vector_type`): ``act`` of any of them only writes the vehicle's own
#: lane decisions and action, and reads no other vehicle's ``action``.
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
_STEP_CONSTANTS = frozenset({"MAX_SPEED", "MIN_SPEED", "LENGTH", "step", "clip_actions"})


def register_vector_type(cls: type, kinematic_step: bool | None = None) -> type:
    """Declare that ``cls`` (a subclass of a fast vehicle class) keeps the contract of
    :data:`VECTOR_TYPES`; its ``act`` runs scalar in phase 1."""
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


def _lane_arrays(entry):
    arrays = entry.arrays
    if arrays is None:
        S = np.array(entry.s, dtype=np.float64)
        idx = np.array(entry.idx, dtype=np.int64)
        last = np.searchsorted(S, S, "right") - 1
        first = np.searchsorted(S, S, "left")
        arrays = entry.arrays = (S, idx, last, first)
    return arrays


def _front_indices(entry, s_q, iq):
    """Item indices of the front vehicles of queries ``(s_q, iq)`` on one lane (-1: none).

    Same result as :meth:`FastRoad.neighbour_vehicles` (itself the stock loop): the last object in
    list order among the smallest ``s >= s_q``, skipping the querying vehicle itself.
    """
    S, idx, last, _ = _lane_arrays(entry)
    n = S.size
    if n == 0:
        return np.full(s_q.shape, -1, dtype=np.int64)
    i = np.searchsorted(S, s_q, "left")
    ic = np.minimum(i, n - 1)
    m = last[ic]
    cand = idx[m]
    prev = idx[np.maximum(m - 1, 0)]
    nxt = idx[last[np.minimum(m + 1, n - 1)]]
    front = _where(cand != iq, cand, _where(m > i, prev, _where(m + 1 < n, nxt, -1)))
    return _where((i >= n) | _isnan(s_q), -1, front)


def _rear_indices(entry, s_q):
    """Item indices of the rear vehicles (-1: none): the first object in list order among the
    largest ``s < s_q`` (the querying vehicle has ``s == s_q`` and is never one)."""
    S, idx, _, first = _lane_arrays(entry)
    n = S.size
    if n == 0:
        return np.full(s_q.shape, -1, dtype=np.int64)
    i = np.searchsorted(S, s_q, "left")
    rear = idx[first[np.maximum(i - 1, 0)]]
    return _where((i > 0) & ~_isnan(s_q), rear, -1)


class _ItemData:
    """Kinematic data of the road items (vehicles and objects) used as IDM egos or leaders.

    Filled on demand (:meth:`need`); ``Road.act`` does not change any of it."""

    def __init__(self, items, positions):
        n = len(items)
        self.items = items
        self.x = positions[:, 0]
        self.speed = np.zeros(n)
        self.cos = np.ones(n)
        self.sin = np.zeros(n)
        self.target_speed = np.zeros(n)
        self.limit = np.zeros(n)
        self.has_limit = np.zeros(n, dtype=bool)
        self.lane_sx = np.zeros(n)
        self.is_vehicle = np.zeros(n, dtype=bool)
        self.stock_kinematics = np.zeros(n, dtype=bool)
        self.filled = np.zeros(n, dtype=bool)

    def need(self, indices) -> bool:
        """Fill the entries of ``indices`` (``-1`` ignored); ``False``: some item is not supported."""
        todo = np.unique(indices[indices >= 0])
        todo = todo[~self.filled[todo]].tolist()
        if not todo:
            return True
        heading = []
        for k in todo:
            o = self.items[k]
            self.speed[k] = o.speed
            heading.append(o.heading)
            if isinstance(o, Vehicle):
                if type(o) not in VECTOR_TYPES:
                    return False
                self.is_vehicle[k] = True
                self.target_speed[k] = getattr(o, "target_speed", 0)
                lane = o.lane
                info = axis_info(lane)
                if info is None:
                    return False
                self.lane_sx[k] = info.sx
                lim = lane.speed_limit
                if lim is not None:
                    self.has_limit[k] = True
                    self.limit[k] = lim
            self.stock_kinematics[k] = has_stock_kinematics(o)
        heading = np.array(heading, dtype=np.float64)
        self.cos[todo] = np.cos(heading)
        self.sin[todo] = np.sin(heading)
        self.filled[todo] = True
        return True


def _idm_accelerations(data: _ItemData, ego, front, delta):
    """``IDMVehicle.acceleration(ego_vehicle=items[ego], front_vehicle=items[front])`` of a
    :class:`FastIDMVehicle` with exponent ``delta``, per row (``-1``: ``None``), as
    :meth:`FastIDMVehicle.acceleration` computes it (``0`` when there is no vehicle ego)."""
    cls = FastIDMVehicle
    items = data.items
    valid = ego >= 0
    e = np.maximum(ego, 0)
    valid &= data.is_vehicle[e]
    sp = data.speed[e]
    ets = data.target_speed[e]
    ets = _where(data.has_limit[e], _clip(ets, 0, data.limit[e]), ets)
    comfort = cls.COMFORT_ACC_MAX
    with np.errstate(all="ignore"):
        acc = comfort * (1 - np.power(_where(sp < 0, 0.0, sp) / np.abs(_not_zero(ets)), delta))
        has_front = valid & (front >= 0)
        if has_front.any():
            f = np.maximum(front, 0)
            sx = data.lane_sx[e]
            d = (data.x[f] - sx) - (data.x[e] - sx)
            d = _where(np.abs(d) > 1e-2, d, _where(d >= 0, 1e-2, -1e-2))
            ce = data.cos[e]
            sne = data.sin[e]
            so = data.speed[f]
            a = sp * ce - so * data.cos[f]
            b = sp * sne - so * data.sin[f]
            dv = a * ce + b * sne
            odd = has_front & ~(data.stock_kinematics[e] & data.stock_kinematics[f])
            for q in np.flatnonzero(odd).tolist():
                dv[q] = projected_speed_difference(items[ego[q]], items[front[q]])
            ab = -cls.COMFORT_ACC_MAX * cls.COMFORT_ACC_MIN
            d_star = cls.DISTANCE_WANTED + sp * cls.TIME_WANTED + sp * dv / (2 * math.sqrt(ab))
            acc = _where(has_front, acc - comfort * np.power(d_star / d, 2), acc)
    return _where(valid, acc, 0.0)


def _mobil_decisions(road, items, candidates, data: _ItemData):
    """The lane-change decision of ``IDMVehicle.change_lane_policy`` (timer elapsed, no lane change
    in progress, no route) for each ``(k, vehicle)`` of ``candidates``, all at once.

    Returns ``{k: new target lane index or None}``, or ``None`` (use the scalar code) when some
    object involved is not supported. A decision only depends on kinematic state, which no
    ``act`` changes; the caller applies it at the vehicle's turn in list order.
    """
    cls = FastIDMVehicle
    network = road.network
    get_lane = network.get_lane
    rows = []  # (k, lane index)
    for k, v in candidates:
        x, y = v.position.tolist()
        moving = not abs(v.speed) < 1
        for lane_index in network.side_lanes(v.lane_index):
            lane = get_lane(lane_index)
            info = axis_info(lane)
            if info is None:
                return None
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
    m = len(rows)
    me = np.array([k for k, _, _ in rows], dtype=np.int64)
    delta = np.array([v.DELTA for _, v, _ in rows], dtype=np.float64)
    px = data.x[me]
    # neighbours on the candidate lane (new) and on the current lane (old)
    new_front = np.empty(m, dtype=np.int64)
    new_rear = np.empty(m, dtype=np.int64)
    old_front = np.empty(m, dtype=np.int64)
    old_rear = np.empty(m, dtype=np.int64)
    groups: dict = {}
    for r, (_, v, lane_index) in enumerate(rows):
        groups.setdefault(lane_index, ([], []))[0].append(r)
        groups.setdefault(v.lane_index, ([], []))[1].append(r)
    for lane_index, (new_rows, old_rows) in groups.items():
        lane = get_lane(lane_index)
        entry = road._lane_entry(lane)
        sx = axis_info(lane).sx
        for sel, fr, re in ((new_rows, new_front, new_rear), (old_rows, old_front, old_rear)):
            if sel:
                sel = np.array(sel, dtype=np.int64)
                s_q = px[sel] - sx
                fr[sel] = _front_indices(entry, s_q, me[sel])
                re[sel] = _rear_indices(entry, s_q)
    if not data.need(np.concatenate([me, new_front, new_rear, old_front, old_rear])):
        return None
    # IDMVehicle.mobil
    new_following_a = _idm_accelerations(data, new_rear, new_front, delta)
    new_following_pred_a = _idm_accelerations(data, new_rear, me, delta)
    unsafe = new_following_pred_a < -cls.LANE_CHANGE_MAX_BRAKING_IMPOSED
    self_pred_a = _idm_accelerations(data, me, new_front, delta)
    self_a = _idm_accelerations(data, me, old_front, delta)
    old_following_a = _idm_accelerations(data, old_rear, me, delta)
    old_following_pred_a = _idm_accelerations(data, old_rear, old_front, delta)
    jerk = (
        self_pred_a
        - self_a
        + cls.POLITENESS
        * (new_following_pred_a - new_following_a + old_following_pred_a - old_following_a)
    )
    accept = ~unsafe & ~(jerk < cls.LANE_CHANGE_MIN_ACC_GAIN)
    for (k, _, lane_index), ok in zip(rows, accept.tolist(), strict=True):
        if ok:  # the last accepted side lane wins, as in the stock loop
            decisions[k] = lane_index
    return decisions


def act(road) -> bool:
    """``Road.act`` for a road of :data:`VECTOR_TYPES` vehicles; ``False`` (nothing done) if not
    applicable. Must be called with the road's neighbour index active."""
    vehicles = road.vehicles
    network = road.network
    lanes = network._axis_lanes()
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
    get_lane = network.get_lane
    infos: dict = {}  # lane index -> AxisLane, for this call

    # Lane-change decisions of the IDM vehicles whose timer elapsed (MOBIL), computed together.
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
            tli = v.target_lane_index
            t = infos.get(tli)
            if t is None:
                t = infos[tli] = axis_info(get_lane(tli))
            if not float(v.position[0]) - t.sx > t.after_end_threshold:  # follow_road: no-op
                candidates.append((k, v))
    decisions = {}
    if candidates:
        data = _ItemData(items, positions)
        decisions = _mobil_decisions(road, items, candidates, data)
        if decisions is None:
            decisions = {}

    # Phase 1 (lane decisions, and whole acts of other classes) in list order; the data of
    # phase 2 is gathered in the same pass, after the vehicle's own decisions.
    rows = []
    rv = []
    xy = []
    speed = []
    heading = []
    target_speed = []
    delta = []
    sy_t = []
    h_t = []
    sx_c = []
    limit = []
    has_limit = []
    queries: dict = {}  # lane index -> [query, ...]
    changing = []
    n = 0
    for k, v in enumerate(vehicles):
        if type(v) is not FastIDMVehicle or not _IDM_CONSTANTS.isdisjoint(v.__dict__):
            v.act()
            continue
        if v.crashed:
            continue
        tli = v.target_lane_index
        t = infos.get(tli)
        if t is None:
            t = infos[tli] = axis_info(get_lane(tli))
        x, y = v.position.tolist()
        li = v.lane_index
        if k in decisions:  # IDMVehicle.change_lane_policy, decided above
            v.timer = 0
            target = decisions[k]
            if target is not None:
                v.target_lane_index = target
        else:
            if x - t.sx > t.after_end_threshold:  # else FastIDMVehicle.follow_road is a no-op
                v.follow_road()
            if v.enable_lane_change and (
                li != v.target_lane_index or v.timer > v.LANE_CHANGE_DELAY
            ):
                v.change_lane_policy()  # else a no-op
        tli = v.target_lane_index
        t = infos.get(tli)
        if t is None:
            t = infos[tli] = axis_info(get_lane(tli))
        rows.append(k)
        rv.append(v)
        xy.append((x, y))
        speed.append(v.speed)
        heading.append(v.heading)
        target_speed.append(getattr(v, "target_speed", 0))
        delta.append(v.DELTA)
        sy_t.append(t.sy)
        h_t.append(t.heading)
        lane = v.lane
        sx_c.append(axis_info(lane).sx)
        lim = lane.speed_limit
        has_limit.append(lim is not None)
        limit.append(0.0 if lim is None else lim)
        q = queries.get(li)
        if q is None:
            q = queries[li] = []
        q.append(n)
        if li != tli:
            changing.append(n)
            q = queries.get(tli)
            if q is None:
                q = queries[tli] = []
            q.append(-len(changing))  # resolved below: query n + len(changing) - 1
        n += 1
    if not rows:
        return True

    # Phase 2: steering, neighbours and IDM accelerations of the IDM vehicles in ``rows``.
    xy = np.array(xy, dtype=np.float64).reshape(n, 2)
    px = xy[:, 0]
    py = xy[:, 1]
    speed = np.array(speed, dtype=np.float64)
    heading = np.array(heading, dtype=np.float64)
    target_speed = np.array(target_speed, dtype=np.float64)
    delta = np.array(delta, dtype=np.float64)
    sy_t = np.array(sy_t, dtype=np.float64)
    h_t = np.array(h_t, dtype=np.float64)
    sx_c = np.array(sx_c, dtype=np.float64)
    limit = np.array(limit, dtype=np.float64)
    has_limit = np.array(has_limit, dtype=bool)

    cls = FastIDMVehicle
    # -- steering_control (FastIDMVehicle.steering_control on axis lanes), then act()'s clip
    nz_speed = _not_zero(speed)
    lateral_speed_command = -cls.KP_LATERAL * (py - sy_t)
    heading_command = np.arcsin(_clip(lateral_speed_command / nz_speed, -1, 1))
    heading_ref = h_t + _clip(heading_command, -np.pi / 4, np.pi / 4)
    heading_rate_command = cls.KP_HEADING * (((heading_ref - heading + _PI) % _TWO_PI) - _PI)
    slip_angle = np.arcsin(_clip(cls.LENGTH / 2 / nz_speed * heading_rate_command, -1, 1))
    steering_angle = np.arctan(2 * np.tan(slip_angle))
    max_angle = cls.MAX_STEERING_ANGLE
    steering = _clip(_clip(steering_angle, -max_angle, max_angle), -max_angle, max_angle)

    # -- front vehicles: one query per row on its lane, one more per lane-changing row
    n_q = n + len(changing)
    q_rows = np.arange(n_q)
    q_rows[n:] = changing
    front = np.full(n_q, -1, dtype=np.int64)
    rows_arr = np.array(rows, dtype=np.int64)
    for li, qs in queries.items():
        lane = get_lane(li)
        info = axis_info(lane)
        qs = np.array(qs, dtype=np.int64)
        qs = _where(qs < 0, n - 1 - qs, qs)
        r = q_rows[qs]
        s_q = px[r] - info.sx
        front[qs] = _front_indices(road._lane_entry(lane), s_q, rows_arr[r])

    # -- item arrays (front candidates: vehicles and objects)
    has_front = front >= 0
    f_idx = np.maximum(front, 0)
    used = np.unique(front[has_front]).tolist()
    item_speed = np.zeros(len(items))
    item_heading = np.zeros(len(items))
    odd_kinematics = []
    for k in used:
        o = items[k]
        item_speed[k] = o.speed
        item_heading[k] = o.heading
        if not has_stock_kinematics(o):
            odd_kinematics.append(k)

    # -- IDMVehicle.acceleration(ego=v, front), for each query
    sp = speed[q_rows]
    ets = target_speed[q_rows]
    ets = _where(has_limit[q_rows], _clip(ets, 0, limit[q_rows]), ets)
    nz = _not_zero(ets)
    comfort = cls.COMFORT_ACC_MAX
    base = _where(sp < 0, 0.0, sp) / np.abs(nz)
    acc = comfort * (1 - np.power(base, delta[q_rows]))
    if has_front.any():
        sx = sx_c[q_rows]
        d = (positions[f_idx, 0] - sx) - (px[q_rows] - sx)
        d = _where(np.abs(d) > 1e-2, d, _where(d >= 0, 1e-2, -1e-2))
        h_e = heading[q_rows]
        ce = np.cos(h_e)
        sne = np.sin(h_e)
        h_f = item_heading[f_idx]
        co = np.cos(h_f)
        sno = np.sin(h_f)
        so = item_speed[f_idx]
        a = sp * ce - so * co
        b = sp * sne - so * sno
        dv = a * ce + b * sne
        if odd_kinematics:
            for q in np.flatnonzero(has_front & np.isin(front, odd_kinematics)).tolist():
                dv[q] = projected_speed_difference(rv[q_rows[q]], items[front[q]])
        ab = -cls.COMFORT_ACC_MAX * cls.COMFORT_ACC_MIN
        d_star = cls.DISTANCE_WANTED + sp * cls.TIME_WANTED + sp * dv / (2 * math.sqrt(ab))
        acc = _where(has_front, acc - comfort * np.power(d_star / d, 2), acc)
    acceleration = acc[:n]
    if changing:
        acc2 = acc[n:]
        ch = np.array(changing, dtype=np.int64)
        current = acceleration[ch]
        acceleration[ch] = _where(acc2 < current, acc2, current)
    acceleration = _clip(acceleration, -cls.ACC_MAX, cls.ACC_MAX)

    for v, st, ac in zip(rv, steering.tolist(), acceleration.tolist(), strict=True):
        v.action = {"steering": st, "acceleration": ac}
    return True


# ------------------------------------------------------------------ Road.step (kinematics)


def kinematic_step(road, dt: float) -> None:
    """``vehicle.step(dt)`` for every vehicle of the road, vectorised where the class allows."""
    vehicles = road.vehicles
    network = road.network
    lanes = network._axis_lanes() if not road.record_history else None
    rows = []
    if lanes is not None and VECTOR_EXACT:
        for v in vehicles:
            timer = _timer_step(type(v))
            if timer is None or not _STEP_CONSTANTS.isdisjoint(v.__dict__):
                v.step(dt)
            else:
                rows.append(v)
    else:
        for v in vehicles:
            v.step(dt)
        return
    if not rows:
        return
    n = len(rows)
    speed = []
    heading = []
    steer = []
    acc = []
    crashed = []
    consts = []
    for v in rows:
        cls = type(v)
        if _timer_step(cls):
            v.timer += dt
        speed.append(v.speed)
        heading.append(v.heading)
        if v.crashed:
            crashed.append(True)
            steer.append(0.0)  # clip_actions overwrites a crashed vehicle's commands
            acc.append(0.0)
        else:
            crashed.append(False)
            # clip_actions: float() of the commands
            action = v.action
            steer.append(float(action["steering"]))
            acc.append(float(action["acceleration"]))
        consts.append((v.MAX_SPEED, v.MIN_SPEED, v.LENGTH / 2))
    speed = np.array(speed, dtype=np.float64)
    heading = np.array(heading, dtype=np.float64)
    steer = np.array(steer, dtype=np.float64)
    acc = np.array(acc, dtype=np.float64)
    crashed = np.array(crashed, dtype=bool)
    consts = np.array(consts, dtype=np.float64).reshape(n, 3)
    max_speed = consts[:, 0]
    min_speed = consts[:, 1]
    half_length = consts[:, 2]
    position = np.array([v.position for v in rows], dtype=np.float64).reshape(n, 2)

    # Vehicle.clip_actions
    steer = _where(crashed, 0.0, steer)
    acc = _where(crashed, -1.0 * speed, acc)
    over = speed > max_speed
    cap = 1.0 * (max_speed - speed)
    acc = _where(over & (cap < acc), cap, acc)
    floor = 1.0 * (min_speed - speed)
    acc = _where(~over & (speed < min_speed) & (floor > acc), floor, acc)
    # Vehicle.step
    beta = np.arctan(1 / 2 * np.tan(steer))
    hb = heading + beta
    new_x = position[:, 0] + (speed * np.cos(hb)) * dt
    new_y = position[:, 1] + (speed * np.sin(hb)) * dt
    new_heading = heading + speed * np.sin(beta) / half_length * dt
    new_speed = speed + acc * dt

    impacted = []
    for r, (v, st, ac, x, y, h, s) in enumerate(
        zip(
            rows,
            steer.tolist(),
            acc.tolist(),
            new_x.tolist(),
            new_y.tolist(),
            new_heading.tolist(),
            new_speed.tolist(),
            strict=True,
        )
    ):
        action = v.action
        action["steering"] = st
        action["acceleration"] = ac
        p = v.position
        p[0] = x
        p[1] = y
        if v.impact is not None:
            p += v.impact
            v.crashed = True
            v.impact = None
            impacted.append(r)
        v.heading = h
        v.speed = s
    if impacted:
        for r in impacted:
            new_x[r] = rows[r].position[0]
            new_y[r] = rows[r].position[1]

    # Vehicle.on_state_update: FastRoadNetwork.get_closest_lane_index, for all rows at once
    lane_sx = np.array([lane[1] for lane in lanes])
    lane_sy = np.array([lane[2] for lane in lanes])
    lane_len = np.array([lane[3] for lane in lanes])
    s = new_x[:, None] - lane_sx[None, :]
    r_ = new_y[:, None] - lane_sy[None, :]
    t1 = s - lane_len[None, :]
    t2 = 0.0 - s
    angle = np.abs(((new_heading - lanes[0][4] + _PI) % _TWO_PI) - _PI)
    dist = np.abs(r_) + _where(t1 < 0, 0.0, t1) + _where(t2 < 0, 0.0, t2) + (1.0 * angle)[:, None]
    best = np.argmin(dist, axis=1).tolist()
    bad = _isnan(dist).any(axis=1).tolist()
    get_lane = network.get_lane
    for v, k, nan in zip(rows, best, bad, strict=True):
        if nan:
            v.lane_index = network.get_closest_lane_index(v.position, v.heading)
        else:
            v.lane_index = lanes[k][0]
        v.lane = get_lane(v.lane_index)


_ = utils  # highway_env.utils: the stock helpers reproduced above (not_zero, wrap_to_pi)
