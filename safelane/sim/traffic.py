"""All the substeps of one decision on arrays, for one or more roads at once (highway-env 1.12.1).

:class:`~safelane.sim.road.FastRoad` vectorises each substep across vehicles, but it reads every
vehicle's state from its Python object at each ``Road.act`` and writes it back at each
``Road.step``: 15 times per decision in highway-v0, and that Python work costs more than the
arithmetic. :func:`simulate` reads the vehicles once, runs the substeps on arrays with the same
array cores (:mod:`safelane.sim.substep`, :mod:`safelane.sim.road`) and writes them back once.

**Several roads.** The arrays hold the vehicles of every road given, one after another. Every
operation is per vehicle, per pair of vehicles of one road, or per lane of one road (the
neighbour tables are keyed by road and lane), so a road's floats are the same alone or batched.

**What runs where.** For the IDM vehicles (:data:`IDM_ROW_TYPES`, whose ``act()`` is
``FastIDMVehicle.act``) each substep is: MOBIL (:func:`~safelane.sim.substep.mobil_accepts`) for
the vehicles whose lane-change timer elapsed; the abort test of the lane changes in progress, in
list order (it reads the target lanes that the vehicles before it in the list chose in this
substep, and those of the others from the last substep, as the stock loop does); steering and IDM
(:func:`~safelane.sim.substep.idm_actions`); then, for every vehicle, the kinematics and lane of
``Vehicle.step`` and the collision broad phase. The vehicles of :data:`SCALAR_ACT_TYPES` (the
``MDPVehicle`` ego: its ``act()`` reads only its own state) act on their own objects, written
before each ``act``.

**Where the arrays stop.** A road leaves the arrays, written back in the state the stock loop
would have, before a substep in which a vehicle reaches the end of its target lane
(``follow_road`` would act), and after the step of a substep in which a pair of its vehicles is
close enough for the narrow phase of the collision test (``FastRoad`` then runs the stock
``handle_collisions`` on them): :func:`simulate` returns how many substeps each road completed
and the caller runs the others with ``Road.act``/``Road.step``. A road it does not support
(:func:`_road_arrays` says which) completes none.
"""

from __future__ import annotations

import math

import numpy as np
from highway_env.vehicle.objects import RoadObject

from safelane.sim import kernels, substep
from safelane.sim.road import (
    _ABS_MARGIN,
    _REL_MARGIN,
    _SEP_ABS_MARGIN,
    FastRoad,
    FastRoadNetwork,
    pairs_close,
    separated_pairs,
)
from safelane.sim.substep import (
    _IDM_CONSTANTS,
    _STEP_CONSTANTS,
    _step_consts,
    closest_lanes,
    idm_actions,
    kinematics,
    lane_neighbours,
    mobil_accepts,
)
from safelane.sim.vehicles import FastIDMVehicle, FastMDPVehicle, has_stock_kinematics

__all__ = [
    "ENABLED",
    "IDM_ROW_TYPES",
    "LANE_DECIDER_TYPES",
    "SCALAR_ACT_TYPES",
    "register_idm_row_type",
    "register_lane_decider_type",
    "simulate",
]

#: Whether the fast environments run their substeps here (False: ``FastRoad`` substep by substep;
#: the tests run both).
ENABLED = True

#: Classes whose ``act()`` (with no action) is ``FastIDMVehicle.act`` with the class constants of
#: :class:`FastIDMVehicle` (but ``TIME_WANTED``, a column of the arrays): they run as IDM rows.
IDM_ROW_TYPES: set[type] = {FastIDMVehicle}
#: Classes whose ``act()`` (with no action) reads only the vehicle's own state and changes no
#: vehicle but itself: they act as objects, one by one.
SCALAR_ACT_TYPES: set[type] = {FastMDPVehicle}

#: IDM constants that may differ from vehicle to vehicle here (class or instance attribute): a
#: column of the arrays, as ``DELTA`` (e.g. an ego that follows closer than the traffic).
_PER_VEHICLE = frozenset({"TIME_WANTED"})
_IDM_VALUES = sorted(
    name
    for name in _IDM_CONSTANTS - _PER_VEHICLE
    if not callable(getattr(FastIDMVehicle, name)) and name != "act"
)
_IDM_METHODS = sorted(set(_IDM_CONSTANTS) - set(_IDM_VALUES) - _PER_VEHICLE - {"act"})


def register_idm_row_type(cls: type) -> type:
    """Declare that ``cls.act()`` with no action is ``FastIDMVehicle.act`` (e.g. an ego whose
    ``act(action)`` only sets its target lane before calling it)."""
    IDM_ROW_TYPES.add(cls)
    _ROW_KIND.clear()
    _ROW_CLASS.clear()
    return cls


#: Ego classes whose ``act(meta_action)`` changes what ``decide(meta_action)`` changes, then
#: sets an action computed from the vehicle's state alone. In the stock loop's frame 0,
#: ``action_type.act(action)`` is followed by ``road.act()``, which calls the ego's ``act()``
#: on the same state and overwrites that action: the fast env runs only ``decide`` there.
LANE_DECIDER_TYPES: set[type] = set()


def register_lane_decider_type(cls: type) -> type:
    """Declare that ``cls.act(meta_action)`` is ``cls.decide(meta_action)`` plus an action
    (``self.action``) that depends on the vehicle's state alone and changes nothing else."""
    LANE_DECIDER_TYPES.add(cls)
    return cls


_ROW_KIND: dict[type, str | None] = {}
#: class -> ``(is an IDM row, its step constants but the timer)``, or None: not supported
_ROW_CLASS: dict[type, tuple | None] = {}
#: class constants that a vehicle must not override on itself (its ``__dict__``)
_INSTANCE_OVERRIDES = (_IDM_CONSTANTS - _PER_VEHICLE) | _STEP_CONSTANTS


def _row_class(v) -> tuple | None:
    """:data:`_ROW_CLASS` of ``type(v)``, filled on first sight."""
    cls = type(v)
    if cls not in _ROW_CLASS:
        kind = _row_kind(cls)
        ok = kind is not None and has_stock_kinematics(v)
        _ROW_CLASS[cls] = (kind == "idm", _step_consts(cls)[1:]) if ok else None
    return _ROW_CLASS[cls]


def _row_kind(cls: type) -> str | None:
    """``"idm"``, ``"scalar"`` or None (not supported) for a vehicle class."""
    if cls in _ROW_KIND:
        return _ROW_KIND[cls]
    kind = None
    stock_collisions = (
        cls.handle_collisions is RoadObject.handle_collisions
        and cls._is_colliding is RoadObject._is_colliding
        and cls.polygon is RoadObject.polygon
    )
    if stock_collisions and _step_consts(cls) is not None:
        if cls in IDM_ROW_TYPES and _step_consts(cls)[0]:
            same = all(getattr(cls, n) == getattr(FastIDMVehicle, n) for n in _IDM_VALUES)
            same &= all(getattr(cls, n) is getattr(FastIDMVehicle, n) for n in _IDM_METHODS)
            kind = "idm" if same else None
        elif cls in SCALAR_ACT_TYPES:
            kind = "scalar"
    _ROW_KIND[cls] = kind
    return kind


class _Lanes:
    """The constants of a road's lanes (one edge of axis lanes), by lane id."""

    def __init__(self, network) -> None:
        lanes = network._axis_lanes()
        self.ok = lanes is not None and len(network.graph) == 1
        if not self.ok:
            return
        (edges,) = network.graph.values()
        self.ok = len(edges) == 1 and all(lane[0][2] == j for j, lane in enumerate(lanes))
        if not self.ok:
            return
        self.axis = lanes
        self.index = [lane[0] for lane in lanes]
        self.objs = [network.get_lane(index) for index in self.index]
        self.rank = {index: j for j, index in enumerate(self.index)}
        objs = self.objs
        infos = [lane._safelane_axis for lane in objs]
        f64 = np.float64
        self.sx = np.array([i.sx for i in infos], dtype=f64)
        self.sy = np.array([i.sy for i in infos], dtype=f64)
        self.heading = np.array([i.heading for i in infos], dtype=f64)
        self.hw = np.array([i.on_lane_half_width_margin1 for i in infos], dtype=f64)
        self.min_s = np.array([i.on_lane_min_s for i in infos], dtype=f64)
        self.max_s = np.array([i.on_lane_max_s for i in infos], dtype=f64)
        self.after_end = np.array([i.after_end_threshold for i in infos], dtype=f64)
        # AbstractLane.is_reachable_from: |lat| <= 2 * width_at(s), 0 <= s < length + VEHICLE_LENGTH
        self.reach_lat = np.array([2 * lane.width_at(0.0) for lane in objs], dtype=f64)
        self.reach_s = np.array([lane.length + lane.VEHICLE_LENGTH for lane in objs], dtype=f64)
        self.forbidden = np.array([bool(lane.forbidden) for lane in objs], dtype=bool)
        limits = [lane.speed_limit for lane in objs]
        self.has_limit = np.array([lim is not None for lim in limits], dtype=bool)
        self.limit = np.array([0.0 if lim is None else lim for lim in limits], dtype=f64)
        self.n = len(lanes)
        # roads batched together must have the same lanes (the arrays above are shared)
        self.key = (
            tuple(self.index),
            *(
                a.tobytes()
                for a in (
                    self.sx,
                    self.sy,
                    self.heading,
                    self.hw,
                    self.min_s,
                    self.max_s,
                    self.after_end,
                    self.reach_lat,
                    self.reach_s,
                    self.forbidden,
                    self.has_limit,
                    self.limit,
                )
            ),
        )


def _road_arrays(road):
    """``(lanes, rows)`` of a supported road: ``rows`` one tuple per vehicle; None otherwise."""
    if not (
        type(road) is FastRoad
        and isinstance(road.network, FastRoadNetwork)
        and not road.objects
        and not road.record_history
        and substep.VECTOR_EXACT
    ):
        return None
    lanes = road.__dict__.get("_sl_lanes")
    if lanes is None or lanes.network is not road.network:
        lanes = _Lanes(road.network)
        lanes.network = road.network
        road.__dict__["_sl_lanes"] = lanes
    if not lanes.ok:
        return None
    if road.neighbour_vehicles_connected_lanes and not road._connected_lanes_isolated(
        lanes.index[0]
    ):
        return None
    rank = lanes.rank
    objs = lanes.objs
    row_class = _ROW_CLASS
    rows = []
    for v in road.vehicles:
        info = row_class[type(v)] if type(v) in row_class else _row_class(v)
        if info is None:
            return None
        d = v.__dict__
        if not _INSTANCE_OVERRIDES.isdisjoint(d):
            return None
        impact = v.impact
        if impact is not None and not (
            isinstance(impact, np.ndarray) and impact.shape == (2,) and impact.dtype == np.float64
        ):
            return None
        if v.road is not road:
            return None
        j = rank.get(v.lane_index)
        t = rank.get(v.target_lane_index)
        if j is None or t is None or v.lane is not objs[j]:
            return None
        p = v.position
        if not (isinstance(p, np.ndarray) and p.shape == (2,) and p.dtype == np.float64):
            return None
        idm, step_consts = info
        lane_change = idm and bool(v.enable_lane_change)
        if lane_change and v.route and v.route[0][2] is not None:
            return None
        rows.append(
            (
                p[0],
                p[1],
                v.heading,
                v.speed,
                getattr(v, "target_speed", 0),
                v.DELTA if idm else 0.0,
                v.TIME_WANTED if idm else 0.0,
                v.timer if idm else 0.0,
                bool(v.crashed),
                idm,
                lane_change,
                j,
                t,
                v.diagonal,
                v.WIDTH / 2,
                *step_consts,
                impact is not None,
                0.0 if impact is None else impact[0],
                0.0 if impact is None else impact[1],
            )
        )
    return lanes, rows


class _Kinematic:
    """The fields of :class:`~safelane.sim.substep._ItemData` that the IDM cores read."""

    def __init__(self, t: _Traffic) -> None:
        n = t.x.size
        self.items = None  # every vehicle has the stock kinematics: never read
        self.x = t.x
        self.y = t.y
        self.speed = t.speed
        self.heading = t.heading
        self.cos = np.cos(t.heading)
        self.sin = np.sin(t.heading)
        self.is_vehicle = np.ones(n, dtype=bool)
        self.stock_kinematics = self.is_vehicle
        self.target_speed = t.target_speed
        lanes = t.lanes
        self.lane_sx = lanes.sx[t.lane]
        self.has_limit = lanes.has_limit[t.lane]
        self.limit = lanes.limit[t.lane]


class _Traffic:
    """The vehicles of several roads as arrays (rows road after road)."""

    #: One column per entry of :func:`_road_arrays`' rows, with its dtype.
    ROW_FIELDS = {
        "x": np.float64,
        "y": np.float64,
        "heading": np.float64,
        "speed": np.float64,
        "target_speed": np.float64,
        "delta": np.float64,
        "time_wanted": np.float64,
        "timer": np.float64,
        "crashed": bool,
        "idm": bool,
        "lane_change": bool,
        "lane": np.int64,
        "target": np.int64,
        "diagonal": np.float64,
        "half_wid": np.float64,
        "max_speed": np.float64,
        "min_speed": np.float64,
        "half_length": np.float64,
        "has_impact": bool,
        "impact_x": np.float64,
        "impact_y": np.float64,
    }
    FIELDS = (*ROW_FIELDS, "road", "row", "target0", "steer", "acc", "consts")

    def __init__(self, roads, lanes, rows_per_road) -> None:
        self.roads = roads
        self.lanes = lanes
        rows = [row for rows in rows_per_road for row in rows]
        n = len(rows)
        cols = list(zip(*rows, strict=True)) if n else [()] * len(self.ROW_FIELDS)
        for (name, dtype), col in zip(self.ROW_FIELDS.items(), cols, strict=True):
            setattr(self, name, np.array(col, dtype=dtype).reshape(n))
        counts = [len(rows) for rows in rows_per_road]
        self.road = np.repeat(np.arange(len(roads), dtype=np.int64), counts)
        self.row = np.arange(n, dtype=np.int64) - np.repeat(np.cumsum([0, *counts[:-1]]), counts)
        self.target0 = self.target.copy()  # written back only where it changed
        self.steer = np.zeros(n)
        self.acc = np.zeros(n)
        self.consts = np.stack([self.max_speed, self.min_speed, self.half_length], axis=1)

    def keep(self, mask) -> None:
        for name in self.FIELDS:
            setattr(self, name, getattr(self, name)[mask])

    def write_back(self, r: int, acted: bool) -> None:
        """Write road ``r``'s rows into its vehicle objects (``acted``: with their actions)."""
        road = self.roads[r]
        vehicles = road.vehicles
        lanes = road.__dict__["_sl_lanes"]
        index = lanes.index
        objs = lanes.objs
        sel = np.flatnonzero(self.road == r)
        cols = (
            self.row[sel].tolist(),
            self.x[sel].tolist(),
            self.y[sel].tolist(),
            self.heading[sel].tolist(),
            self.speed[sel].tolist(),
            self.timer[sel].tolist(),
            self.idm[sel].tolist(),
            self.crashed[sel].tolist(),
            self.has_impact[sel].tolist(),
            self.lane[sel].tolist(),
            self.target[sel].tolist(),
            self.target0[sel].tolist(),
            self.steer[sel].tolist(),
            self.acc[sel].tolist(),
        )
        for k, x, y, h, sp, timer, idm, crashed, pending, j, t, t0, st, ac in zip(
            *cols, strict=True
        ):
            v = vehicles[k]
            v.crashed = crashed
            if not pending:  # an impact applied here (a pending one is still the object's)
                v.impact = None
            p = v.position
            p[0] = x
            p[1] = y
            v.heading = h
            v.speed = sp
            v.lane_index = index[j]
            v.lane = objs[j]
            if idm:
                v.timer = timer
            if t != t0:
                v.target_lane_index = index[t]
            if acted:
                if idm and not crashed:
                    v.action = {"steering": st, "acceleration": ac}
                else:  # the ego's own dict, or a crashed vehicle's (clip_actions edits it)
                    v.action["steering"] = st
                    v.action["acceleration"] = ac


def simulate(roads, frames: int, dt: float) -> list[int]:
    """Run up to ``frames`` substeps (``road.act(); road.step(dt)``) of every road on arrays.

    :return: for each road, how many substeps it completed; its vehicle objects hold the state
        after them (the caller runs the remaining substeps with the stock loop).
    """
    done = [0] * len(roads)
    per_road = [_road_arrays(road) for road in roads]
    live = [r for r, arrays in enumerate(per_road) if arrays is not None]
    if not live or frames <= 0:
        return done
    lanes = per_road[live[0]][0]
    live = [r for r in live if per_road[r][0].key == lanes.key]
    t = _Traffic([roads[r] for r in live], lanes, [per_road[r][1] for r in live])
    road_of = live  # position in t.roads -> position in roads
    active = list(range(len(live)))
    for s in range(frames):
        active = _leave(t, active, _lane_ends(t), acted=s > 0, done=done, road_of=road_of, at=s)
        if not active:
            break
        _act(t)
        _step(t, dt)
        pairs, unsafe = _close_pairs(t, dt)
        leave = set(unsafe)
        for r, road_pairs in pairs.items():
            if r not in leave:
                _collide(t, r, road_pairs, dt)
        if leave:
            for r in sorted(leave):
                t.write_back(r, acted=True)
                done[road_of[r]] = s + 1
                if r in unsafe:  # the stock collision code, from the objects
                    t.roads[r]._collide(dt)
            active = [r for r in active if r not in leave]
            t.keep(~np.isin(t.road, sorted(leave)))
    for r in active:
        t.write_back(r, acted=frames > 0)
        done[road_of[r]] = frames
    return done


def _leave(t: _Traffic, active, roads, acted, done, road_of, at):
    """Write back and drop the ``roads`` (positions in ``t.roads``) before substep ``at``."""
    if not roads:
        return active
    for r in roads:
        t.write_back(r, acted=acted)
        done[road_of[r]] = at
    t.keep(~np.isin(t.road, roads))
    return [r for r in active if r not in roads]


def _lane_ends(t: _Traffic) -> list[int]:
    """Roads where a vehicle that acts is past the end of its target lane (``follow_road``)."""
    lanes = t.lanes
    acts = ~(t.idm & t.crashed)
    after = acts & ((t.x - lanes.sx[t.target]) > lanes.after_end[t.target])
    return sorted(set(t.road[after].tolist()))


def _act(t: _Traffic) -> None:
    """``Road.act``: the lane decisions, steering and accelerations of every vehicle."""
    lanes = t.lanes
    data = _Kinematic(t)
    front, rear = lane_neighbours(
        t.x, t.y, t.road, t.x.size, lanes.sx, lanes.sy, lanes.hw, lanes.min_s, lanes.max_s
    )
    acting = t.idm & ~t.crashed
    target = t.target.copy()
    # MOBIL, for the IDM vehicles whose lane-change timer elapsed (IDMVehicle.change_lane_policy)
    cls = FastIDMVehicle
    decide = np.flatnonzero(
        acting & t.lane_change & (t.lane == t.target) & (t.timer > cls.LANE_CHANGE_DELAY)
    )
    if decide.size:
        t.timer[decide] = 0.0
        moving = ~(np.abs(t.speed[decide]) < 1)
        j = t.lane[decide]
        me_rows = []
        lane_rows = []
        for side in (j - 1, j + 1):  # network.side_lanes: left, then right
            ok = moving & (side >= 0) & (side < lanes.n)
            sj = np.where(ok, side, 0)
            s_l = t.x[decide] - lanes.sx[sj]
            ok &= ~lanes.forbidden[sj]
            ok &= np.abs(t.y[decide] - lanes.sy[sj]) <= lanes.reach_lat[sj]
            ok &= (s_l >= 0) & (s_l < lanes.reach_s[sj])
            me_rows.append(decide[ok])
            lane_rows.append(sj[ok])
        me = np.concatenate(me_rows)
        j_new = np.concatenate(lane_rows)
        if me.size:
            accept = mobil_accepts(
                data, front, rear, me, j_new, t.lane[me], t.delta[me], t.time_wanted[me]
            )
            # the last accepted side lane wins (right after left, as in the stock loop)
            target[me[accept]] = j_new[accept]
    # Lane changes in progress: abort when another vehicle is changing into the same lane ahead
    # within the desired gap, in list order (see the module docstring).
    changing = np.flatnonzero(acting & t.lane_change & (t.lane != t.target))
    if changing.size:
        _abort_lane_changes(t, data, changing, target)
    t.target = target
    # Steering and IDM accelerations
    steer = np.zeros(t.x.size)
    acc = np.zeros(t.x.size)
    r = np.flatnonzero(acting)
    if r.size:
        jt = target[r]
        st, ac = idm_actions(
            data,
            front,
            r,
            t.lane[r],
            jt,
            t.delta[r],
            lanes.sy[jt],
            lanes.heading[jt],
            t.time_wanted[r],
        )
        steer[r] = st
        acc[r] = ac
    for k in np.flatnonzero(~t.idm).tolist():
        steer[k], acc[k] = _scalar_act(t, k)
    t.steer = steer
    t.acc = acc


def _abort_lane_changes(t: _Traffic, data: _Kinematic, changing, target) -> None:
    """The stock loop's aborts (``IDMVehicle.change_lane_policy``), vehicle after vehicle in list
    order: ``k`` aborts (its target back to its lane) when a vehicle ``j`` of its road, not on
    ``k``'s goal lane, is seen changing into it (``j``'s target: this substep's for ``j < k``,
    already decided, else the last substep's) ahead of ``k`` within IDM's desired gap.

    Every pair at once, then the order: an abort sets ``j``'s target to its own lane, so ``j``
    is no longer seen changing into ``k``'s goal; only such pairs (``j < k``, ``j`` aborted)
    are dropped, walking the pairs by ``k``. The same floats, elementwise, as one ``k`` at a time.
    """
    cls = FastIDMVehicle
    before = t.target  # the targets of the last substep
    # Only a vehicle heading off its lane (by either target) can be seen changing into a goal.
    heading_off = np.flatnonzero((before != t.lane) | (target != t.lane))
    goal = before[changing][:, None]
    k = changing[:, None]
    j = heading_off[None, :]
    seen = np.where(j < k, target[heading_off][None, :], before[heading_off][None, :])
    pair = (
        (t.road[heading_off][None, :] == t.road[changing][:, None])
        & (seen == goal)
        & (t.lane[heading_off][None, :] != goal)
        & (j != k)
    )
    ci, hi = np.nonzero(pair)  # by k, then j
    if not ci.size:
        return
    ks = changing[ci]
    js = heading_off[hi]
    sx = t.lanes.sx[t.lane[ks]]
    d = (t.x[js] - sx) - (t.x[ks] - sx)
    sp = t.speed[ks]
    ce = data.cos[ks]
    sne = data.sin[ks]
    a = sp * ce - t.speed[js] * data.cos[js]
    b = sp * sne - t.speed[js] * data.sin[js]
    dv = substep._row_dot(a, b, ce, sne)
    two_sqrt_ab = 2 * math.sqrt(-cls.COMFORT_ACC_MAX * cls.COMFORT_ACC_MIN)
    d_star = cls.DISTANCE_WANTED + sp * t.time_wanted[ks] + sp * dv / two_sqrt_ab
    close = (d > 0) & (d < d_star)
    aborted: set[int] = set()
    for kk, jj in zip(ks[close].tolist(), js[close].tolist(), strict=True):
        if kk not in aborted and not (jj < kk and jj in aborted):
            aborted.add(kk)
    if aborted:
        rows = np.fromiter(sorted(aborted), dtype=np.int64)
        target[rows] = t.lane[rows]


def _scalar_act(t: _Traffic, k: int) -> tuple[float, float]:
    """``act()`` of a :data:`SCALAR_ACT_TYPES` vehicle, on its object brought up to date."""
    road = t.roads[int(t.road[k])]
    v = road.vehicles[int(t.row[k])]
    lanes = road.__dict__["_sl_lanes"]
    p = v.position
    p[0] = t.x[k]
    p[1] = t.y[k]
    v.heading = float(t.heading[k])
    v.speed = float(t.speed[k])
    j = int(t.lane[k])
    v.lane_index = lanes.index[j]
    v.lane = lanes.objs[j]
    v.act()
    if lanes.rank.get(v.target_lane_index) != t.target[k]:
        raise RuntimeError("safelane.sim.traffic: a scalar act changed its target lane")
    action = v.action
    return float(action["steering"]), float(action["acceleration"])


def _step(t: _Traffic, dt: float) -> None:
    """``Vehicle.step`` of every vehicle (``IDMVehicle.step`` adds ``dt`` to the timer first)."""
    steer = np.where(t.crashed, 0.0, t.steer)  # clip_actions; kinematics sets the acceleration
    acc, x, y, heading, speed = kinematics(
        t.speed, t.heading, t.x, t.y, steer, t.acc, t.crashed, t.consts, dt
    )
    t.timer = np.where(t.idm, t.timer + dt, t.timer)
    if t.has_impact.any():  # Vehicle.step: position += v * dt, then += impact; crashed
        x = np.where(t.has_impact, x + t.impact_x, x)
        y = np.where(t.has_impact, y + t.impact_y, y)
        t.crashed = t.crashed | t.has_impact
        t.has_impact = np.zeros_like(t.has_impact)
    best, bad = closest_lanes(x, y, heading, t.lanes.axis)
    if bad.any():
        for k in np.flatnonzero(bad).tolist():
            network = t.roads[int(t.road[k])].network
            index = network.get_closest_lane_index(np.array([x[k], y[k]]), float(heading[k]))
            best[k] = t.lanes.rank[index]
    t.steer = steer
    t.acc = acc
    t.x = x
    t.y = y
    t.heading = heading
    t.speed = speed
    t.lane = best


def _close_pairs(t: _Traffic, dt: float):
    """``({road: [(row_i, row_j), ...]}, unsafe roads)``: the pairs of each road that the stock
    collision test must look at, in its order, and the roads with non-finite values (there the
    stock code decides everything).

    The pre-check (:func:`~safelane.sim.road.pairs_close`) runs on the pairs of vehicles of one
    road that are near along x (sorted by road and x, each vehicle against the next ones while
    any is within the largest pre-check radius, with a margin): the others cannot pass it. Then
    the pairs surely separated (:func:`~safelane.sim.road.separated_pairs`) are dropped. Where
    numba imports, :func:`safelane.sim.kernels.collision_candidates` runs the three tests."""
    n = t.x.size
    finite = np.isfinite(t.x) & np.isfinite(t.y) & np.isfinite(t.speed) & np.isfinite(t.diagonal)
    unsafe = sorted(set(t.road[~finite].tolist()))
    rows = np.flatnonzero(~np.isin(t.road, unsafe)) if unsafe else np.arange(n)
    if rows.size < 2:
        return {}, unsafe
    if kernels.ENABLED:
        columns = (t.x, t.y, t.road, t.speed, t.diagonal, t.heading, t.half_length, t.half_wid)
        if unsafe:  # the kernel sees the other roads' rows only
            columns = tuple(a[rows] for a in columns)
        gi, gj = kernels.collision_candidates(
            *columns, dt, _REL_MARGIN, _ABS_MARGIN, _SEP_ABS_MARGIN
        )
        if unsafe:
            gi, gj = rows[gi], rows[gj]
    else:
        gi, gj = _candidates(t, rows, dt)
    pairs: dict[int, list] = {}
    for i, j in zip(gi.tolist(), gj.tolist(), strict=True):
        pairs.setdefault(int(t.road[i]), []).append((i, j))
    return pairs, unsafe


def _candidates(t: _Traffic, rows, dt: float):
    """The broad phases of :func:`_close_pairs` on numpy arrays: ``(i, j)``, sorted."""
    reach = t.diagonal[rows].max() + max(float((t.speed[rows] * dt).max()), 0.0)
    limit = 1.01 * reach + 1.0  # far above the pre-check's own margins
    order = rows[np.lexsort((t.x[rows], t.road[rows]))]
    xs = t.x[order]
    rs = t.road[order]
    firsts, seconds = [], []
    for d in range(1, order.size):  # sorted: once no pair at offset d is near, none further is
        near = (rs[d:] == rs[:-d]) & (xs[d:] - xs[:-d] <= limit)
        if not near.any():
            break
        firsts.append(order[:-d][near])
        seconds.append(order[d:][near])
    none = np.empty(0, dtype=np.int64)
    if not firsts:
        return none, none
    a = np.concatenate(firsts)
    b = np.concatenate(seconds)
    gi = np.minimum(a, b)  # rows are in list order, road after road: i < j as in the stock loop
    gj = np.maximum(a, b)
    close = pairs_close(
        t.x[gi], t.y[gi], t.x[gj], t.y[gj], t.diagonal[gi], t.diagonal[gj], t.speed[gi], dt
    )
    gi = gi[close]
    gj = gj[close]
    if not gi.size:
        return none, none
    stock_order = np.lexsort((gj, gi))
    gi = gi[stock_order]
    gj = gj[stock_order]
    positions = np.stack([t.x, t.y], axis=1)
    sep = separated_pairs(positions, t.heading, t.speed, t.half_length, t.half_wid, gi, gj, dt)
    return gi[~sep], gj[~sep]


def _collide(t: _Traffic, r: int, pairs, dt: float) -> int:
    """The stock ``handle_collisions`` of road ``r``'s close ``pairs`` (rows of ``t``), in order,
    on the objects of the vehicles involved brought up to date; their crash flags and impacts
    (applied at the next step) are read back. Returns how many vehicles it crashed or pushed."""
    vehicles = t.roads[r].vehicles
    involved = sorted({k for pair in pairs for k in pair})
    for k in involved:
        v = vehicles[int(t.row[k])]
        p = v.position
        p[0] = t.x[k]
        p[1] = t.y[k]
        v.heading = float(t.heading[k])
        v.speed = float(t.speed[k])
        v.crashed = bool(t.crashed[k])
        v.impact = None  # right after a step every impact is applied (and stale on the object)
    for i, j in pairs:
        vehicles[int(t.row[i])].handle_collisions(vehicles[int(t.row[j])], dt)
    hits = 0
    for k in involved:
        v = vehicles[int(t.row[k])]
        impact = v.impact
        crashed = bool(v.crashed)
        if impact is not None:
            t.has_impact[k] = True
            t.impact_x[k] = impact[0]
            t.impact_y[k] = impact[1]
        hits += impact is not None or crashed != t.crashed[k]
        t.crashed[k] = crashed
    return hits
