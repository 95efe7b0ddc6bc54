"""Accelerated road network and road for highway-env 1.12.1, bit-identical to the stock classes.

Two ideas carry most of the speed-up:

* **Axis-aligned straight lanes.** The highway road is made of :class:`StraightLane` objects whose
  direction is exactly ``(1, 0)``. For such a lane ``local_coordinates(p)`` is
  ``(dot(p - start, (1, 0)), dot(p - start, (-0, 1)))``. Whatever order or fused multiply-add numpy
  uses for the dot product, ``a * 1 + b * (±0)`` rounds to ``a`` exactly (``b * 0`` is a signed
  zero and ``a + ±0 == a``), so the coordinates are exactly ``(px - sx, py - sy)``; only the sign
  of a zero result may differ. Every fast path below uses the coordinates in sign-insensitive ways
  only (comparisons, ``abs``, sums with a non-zero term); the places where a sign of zero could
  leak into a result (e.g. ``lane_offset`` features) keep calling the stock method.
  :func:`axis_info` decides per lane whether the shortcut applies; any other lane takes the stock
  code path.
* **A per-substep neighbour index.** ``Road.neighbour_vehicles`` scans every vehicle for every
  query. During ``Road.act`` no position changes (vehicles only choose actions), so the result of
  a query only depends on the lane and on a sorted list of ``(s, list position)`` of the objects
  on that lane. :class:`FastRoad` builds that list lazily per lane for the duration of one
  ``act()`` call and answers queries by bisection, with the same tie-breaking as the stock loop
  (front: last object in list order among the smallest ``s >= s_ego``; rear: first object among
  the largest ``s < s_ego``).

Collisions: ``Road.step`` tests every pair with an exact but slow check that starts with a
"spherical pre-check" (``norm(d) > r``: nothing happens). :class:`FastRoad` runs a vectorised,
conservative version of that pre-check (with a relative margin of ``1e-9``, far above the few ulps
by which a vectorised squared distance can differ from ``np.linalg.norm``) and calls the unchanged
stock ``handle_collisions`` on the remaining pairs, in the stock order. Of these, the pairs whose
rectangles are apart by more than ``1e-6`` m (plus a ``1e-9`` relative margin) on the longitudinal
or lateral axis of the first vehicle, even when widened by the relative displacement over ``dt``,
are skipped as well (:func:`_surely_separated`): the stock separating-axis test checks these axes
and finds neither an intersection nor a future one. Skipped pairs are exactly those for which the
stock code would have returned without side effects.
"""

from __future__ import annotations

import contextlib
import math
from bisect import bisect_left, bisect_right

import numpy as np
from highway_env import utils
from highway_env.road.lane import StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import (
    AggressiveVehicle,
    DefensiveVehicle,
    IDMVehicle,
    LinearVehicle,
)
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark, Obstacle, RoadObject

__all__ = ["AxisLane", "FastRoad", "FastRoadNetwork", "axis_info"]

_MISSING = object()

# Relative and absolute safety margins of the vectorised broad phases. The vectorised squared
# distances differ from ``np.linalg.norm(...) ** 2`` by a few ulps (~1e-15 relative) at most.
_REL_MARGIN = 1e-9
_ABS_MARGIN = 1e-9
# Absolute margin (metres) of the narrow-phase separation test (see ``_surely_separated``).
_SEP_ABS_MARGIN = 1e-6


class AxisLane:
    """Precomputed constants of a :class:`StraightLane` whose direction is exactly ``(1, 0)``.

    Every attribute is computed with the same expression the stock lane methods use, so comparing
    exact local coordinates ``(px - sx, py - sy)`` against them reproduces the stock booleans.
    """

    __slots__ = (
        "after_end_threshold",
        "heading",
        "length",
        "on_lane_half_width_margin1",
        "on_lane_max_s",
        "on_lane_min_s",
        "sx",
        "sy",
    )

    def __init__(self, lane: StraightLane) -> None:
        self.sx = float(lane.start[0])
        self.sy = float(lane.start[1])
        self.length = float(lane.length)
        self.heading = lane.heading
        # AbstractLane.on_lane(..., margin=1)
        self.on_lane_half_width_margin1 = lane.width_at(0.0) / 2 + 1
        self.on_lane_min_s = -lane.VEHICLE_LENGTH
        self.on_lane_max_s = lane.length + lane.VEHICLE_LENGTH
        # AbstractLane.after_end
        self.after_end_threshold = lane.length - lane.VEHICLE_LENGTH / 2


def _is_axis_lane(lane) -> bool:
    if type(lane) is not StraightLane:
        return False
    d = lane.direction
    dl = lane.direction_lateral
    start = lane.start
    if not (
        isinstance(d, np.ndarray)
        and isinstance(dl, np.ndarray)
        and isinstance(start, np.ndarray)
        and d.shape == (2,)
        and dl.shape == (2,)
        and start.shape == (2,)
        and d.dtype == np.float64
        and dl.dtype == np.float64
    ):
        return False
    heading = lane.heading
    return (
        d[0] == 1.0
        and d[1] == 0.0
        and dl[0] == 0.0
        and dl[1] == 1.0
        and bool(np.isfinite(start).all())
        and isinstance(heading, (float, np.floating))
        and heading == 0.0
        # A +0.0 lane heading absorbs the sign of a zero heading command in steering_control.
        and math.copysign(1.0, heading) > 0
        and isinstance(lane.width, (int, float))
        and math.isfinite(lane.length)
    )


def axis_info(lane) -> AxisLane | None:
    """The :class:`AxisLane` constants of ``lane``, or ``None`` if the stock code must be used.

    The result is cached on the lane object (lanes of our road network are never mutated after
    construction, exactly as in highway-env).
    """
    d = getattr(lane, "__dict__", None)
    if d is None:
        return None
    info = d.get("_safelane_axis", _MISSING)
    if info is _MISSING:
        info = AxisLane(lane) if _is_axis_lane(lane) else None
        d["_safelane_axis"] = info
    return info


class FastRoadNetwork(RoadNetwork):
    """A :class:`RoadNetwork` with an exact fast ``get_closest_lane_index`` for axis lanes."""

    def add_lane(self, _from: str, _to: str, lane) -> None:
        super().add_lane(_from, _to, lane)
        self.__dict__.pop("_safelane_lanes", None)

    def _axis_lanes(self):
        """``[(lane_index, sx, sy, length, heading), ...]`` in graph order (``None``: some lane is not axis)."""
        lanes = self.__dict__.get("_safelane_lanes", _MISSING)
        if lanes is _MISSING:
            lanes = []
            for _from, to_dict in self.graph.items():
                for _to, lane_list in to_dict.items():
                    for _id, lane in enumerate(lane_list):
                        info = axis_info(lane)
                        if info is None:
                            lanes = None
                            break
                        lanes.append(
                            ((_from, _to, _id), info.sx, info.sy, info.length, info.heading)
                        )
                    if lanes is None:
                        break
                if lanes is None:
                    break
            if lanes is not None and not lanes:
                lanes = None
            self.__dict__["_safelane_lanes"] = lanes
        return lanes

    def get_closest_lane_index(self, position: np.ndarray, heading: float | None = None):
        """Stock ``get_closest_lane_index``, with the distances computed from exact coordinates.

        For each lane the stock code computes ``abs(r) + max(s - L, 0) + max(0 - s, 0)
        [+ 1.0 * angle]``; with ``s = px - sx`` and ``r = py - sy`` exact up to the sign of zero,
        which none of these terms is sensitive to (``abs``, ``max(±0 - L, 0)`` and
        ``0 - ±0 == +0``), the same expression in the same order gives the same floats. The angle
        term only depends on the lane heading, which is ``+0.0`` for every axis lane, so it is
        computed once with the stock :func:`utils.wrap_to_pi`. ``np.argmin`` returns the first
        minimum, as does the strict ``<`` scan; NaN distances (where argmin has special rules)
        fall back to the stock code.
        """
        lanes = self._axis_lanes()
        if lanes is None:
            return super().get_closest_lane_index(position, heading)
        px = float(position[0])
        py = float(position[1])
        # AbstractLane.local_angle + np.abs (the lane heading is +0.0 for every axis lane);
        # distance() has no angle term: adding 0 to a sum of non-negative terms changes nothing.
        angle = 0 if heading is None else abs(utils.wrap_to_pi(heading - lanes[0][4]))
        best_index = None
        best = None
        for index, sx, sy, length, _ in lanes:
            s = px - sx
            r = py - sy
            d = abs(r) + max(s - length, 0) + max(0 - s, 0) + 1.0 * angle
            if d != d:
                return super().get_closest_lane_index(position, heading)
            if best is None or d < best:
                best = d
                best_index = index
        return best_index


# Vehicle classes whose ``act()`` is known not to move any object nor to change the road's
# vehicle list (so that a neighbour index built at the start of ``Road.act`` stays valid).
_INDEX_SAFE_TYPES: set[type] = {
    Vehicle,
    ControlledVehicle,
    MDPVehicle,
    IDMVehicle,
    LinearVehicle,
    AggressiveVehicle,
    DefensiveVehicle,
}


def register_index_safe_type(cls: type) -> type:
    """Declare that ``cls.act()`` never moves objects nor edits the road's vehicle list."""
    _INDEX_SAFE_TYPES.add(cls)
    return cls


class _LaneEntry:
    """Objects on one lane during one ``Road.act``: longitudinal coordinates sorted, stable."""

    __slots__ = ("objs", "s")

    def __init__(self, s: list, objs: list) -> None:
        self.s = s
        self.objs = objs


def _surely_separated(vehicles, positions, speed, ii, jj, dt) -> np.ndarray:
    """For candidate pairs ``(i, j)``: does the stock narrow phase certainly find no collision?

    ``utils.are_polygons_intersecting`` projects both rectangles on the edge normals of both,
    i.e. (up to rounding) on the longitudinal and lateral axes of vehicle ``i``, among others. If on
    one of these two axes the projections are apart by more than ``tol``, even after widening the
    interval of ``i`` by the whole relative displacement ``(v_i - v_j) dt``, the stock loop sets both
    ``intersecting`` and ``will_intersect`` to ``False`` on that axis, and ``handle_collisions``
    does nothing. The gaps are computed here in exact geometry, in floating point: their rounding
    errors, and those of the stock vertices and normals, are of the order of ``1e-16`` times the
    coordinates, far below ``tol = 1e-6 + 1e-9 (|p_i| + |p_j|)`` metres. NaN or infinite values give
    ``False`` (the pair keeps the stock check).
    """
    from safelane.sim.vehicles import has_stock_kinematics

    m = ii.size
    sep = np.zeros(m, dtype=bool)
    ok = []
    for k in sorted(set(ii.tolist()) | set(jj.tolist())):
        v = vehicles[k]
        if type(v).polygon is not RoadObject.polygon or not has_stock_kinematics(v):
            return sep
        ok.append(k)
    heading = np.zeros(len(vehicles))
    half_len = np.zeros(len(vehicles))
    half_wid = np.zeros(len(vehicles))
    for k in ok:
        v = vehicles[k]
        heading[k] = v.heading
        half_len[k] = v.LENGTH / 2
        half_wid[k] = v.WIDTH / 2
    return separated_pairs(positions, heading, speed, half_len, half_wid, ii, jj, dt)


def separated_pairs(positions, heading, speed, half_len, half_wid, ii, jj, dt) -> np.ndarray:
    """The test of :func:`_surely_separated` on arrays (``half_len``/``half_wid``: ``LENGTH / 2``
    and ``WIDTH / 2`` of each vehicle, whose ``polygon`` and kinematics must be the stock ones)."""
    ha = heading[ii]
    hb = heading[jj]
    ca, sa = np.cos(ha), np.sin(ha)
    cb, sb = np.cos(hb), np.sin(hb)
    dx = positions[jj, 0] - positions[ii, 0]
    dy = positions[jj, 1] - positions[ii, 1]
    sd = np.abs(np.sin(hb - ha))
    cd = np.abs(np.cos(hb - ha))
    rvx = (speed[ii] * ca - speed[jj] * cb) * dt
    rvy = (speed[ii] * sa - speed[jj] * sb) * dt
    la, wa, lb, wb = half_len[ii], half_wid[ii], half_len[jj], half_wid[jj]
    gap_lat = np.abs(ca * dy - sa * dx) - wa - (lb * sd + wb * cd) - np.abs(ca * rvy - sa * rvx)
    gap_lon = np.abs(ca * dx + sa * dy) - la - (lb * cd + wb * sd) - np.abs(ca * rvx + sa * rvy)
    tol = _SEP_ABS_MARGIN + _REL_MARGIN * (
        np.abs(positions[ii]).sum(axis=1) + np.abs(positions[jj]).sum(axis=1)
    )
    sizes_ok = (la > 0) & (wa > 0) & (lb > 0) & (wb > 0)
    return sizes_ok & ((gap_lat > tol) | (gap_lon > tol))


def pairs_close(xi, yi, xj, yj, diagonal_i, diagonal_j, speed_i, dt):
    """Whether the stock spherical pre-check of vehicle ``i`` against ``j``, ``norm(p_j - p_i) >
    (diag_i + diag_j) / 2 + speed_i * dt``, might fail: a vectorised, conservative test,
    element-wise (a NaN coordinate is never close)."""
    dx = xi - xj
    dy = yi - yj
    d2 = dx * dx + dy * dy
    radius = (diagonal_i + diagonal_j) / 2 + speed_i * dt
    bound = np.maximum(radius, 0.0) * (1.0 + _REL_MARGIN) + _ABS_MARGIN
    return d2 <= bound * bound


def close_pairs(x, y, diagonal, speed, dt):
    """The pairs ``i < j`` (row-major, i.e. in the stock order) that :func:`pairs_close` keeps, as
    ``np.nonzero`` indices."""
    n = x.shape[-1]
    close = pairs_close(
        x[:, None],
        y[:, None],
        x[None, :],
        y[None, :],
        diagonal[:, None],
        diagonal[None, :],
        speed[:, None],
        dt,
    )
    return np.nonzero(np.triu(np.ones((n, n), dtype=bool), 1) & close)


class FastRoad(Road):
    """A :class:`Road` with an indexed ``neighbour_vehicles`` and a vectorised collision broad phase.

    All results are identical to :class:`Road`; see the module docstring for why.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._safelane_init()

    def _safelane_init(self) -> None:
        """Initialise the acceleration state (also used after swapping a stock road's class)."""
        self._sl_active = False
        self._sl_items = None
        self._sl_positions = None
        self._sl_entries = {}
        self._sl_isolated = {}

    # ------------------------------------------------------------------ act / neighbours

    def act(self) -> None:
        """Stock ``Road.act`` with a neighbour index valid for the duration of the loop."""
        vehicles = self.vehicles
        if not self.index_safe():
            return super().act()
        with self.neighbour_index():
            from safelane.sim import substep

            if not (substep.VECTOR_EXACT and substep.act(self)):
                for vehicle in vehicles:
                    vehicle.act()

    def index_safe(self) -> bool:
        """Whether no vehicle's ``act()`` moves an object or edits the vehicle list."""
        return all(type(v) in _INDEX_SAFE_TYPES for v in self.vehicles)

    @contextlib.contextmanager
    def neighbour_index(self):
        """``neighbour_vehicles`` answered from a lane index inside the block, in which no object
        may move (the vehicles only decide: :meth:`index_safe`)."""
        self._sl_active = True
        try:
            yield
        finally:
            self._sl_active = False
            self._sl_items = None
            self._sl_positions = None
            self._sl_entries = {}

    def _connected_lanes_isolated(self, lane_index) -> bool:
        """Would the stock connected-lanes search only look at ``lane_index`` itself?"""
        key = (lane_index[0], lane_index[1])
        isolated = self._sl_isolated.get(key)
        if isolated is None:
            _from, _to = key
            graph = self.network.graph
            has_next = any(next_lanes for next_lanes in graph.get(_to, {}).values())
            has_prev = any(to_dict[_from] for to_dict in graph.values() if _from in to_dict)
            isolated = not has_next and not has_prev
            self._sl_isolated[key] = isolated
        return isolated

    def _lane_entry(self, lane) -> _LaneEntry:
        entry = self._sl_entries.get(id(lane))
        if entry is not None:
            return entry
        items = self._sl_items
        if items is None:
            # Same iteration order as the stock ``self.vehicles + self.objects`` loop.
            items = [v for v in self.vehicles + self.objects if not isinstance(v, Landmark)]
            self._sl_items = items
        info = axis_info(lane)
        if info is not None:
            positions = self._sl_positions
            if positions is None:
                positions = np.array([o.position for o in items], dtype=np.float64).reshape(
                    len(items), 2
                )
                self._sl_positions = positions
            s_all = positions[:, 0] - info.sx
            lat = positions[:, 1] - info.sy
            # AbstractLane.on_lane(position, s, lat, margin=1) on exact coordinates
            mask = (
                (np.abs(lat) <= info.on_lane_half_width_margin1)
                & (info.on_lane_min_s <= s_all)
                & (s_all < info.on_lane_max_s)
            )
            idx = np.flatnonzero(mask).tolist()
            s_sel = s_all[idx].tolist()
        else:
            idx = []
            s_sel = []
            for k, o in enumerate(items):
                s_v, lat_v = lane.local_coordinates(o.position)
                if lane.on_lane(o.position, s_v, lat_v, margin=1):
                    idx.append(k)
                    s_sel.append(s_v)
        # Stable sort on s only: ties keep list order (Python's sort uses ``<``, like the stock
        # comparisons, so -0.0 and 0.0 tie as well).
        order = sorted(range(len(s_sel)), key=s_sel.__getitem__)
        entry = _LaneEntry([s_sel[k] for k in order], [items[idx[k]] for k in order])
        self._sl_entries[id(lane)] = entry
        return entry

    def neighbour_vehicles(self, vehicle, lane_index=None):
        """Stock ``Road.neighbour_vehicles``, answered from the per-``act`` lane index.

        Outside of ``act()`` (or when the connected-lanes search would look at other lane
        segments) the stock scan is used.
        """
        if not self._sl_active:
            return super().neighbour_vehicles(vehicle, lane_index)
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        if self.neighbour_vehicles_connected_lanes and not self._connected_lanes_isolated(
            lane_index
        ):
            return super().neighbour_vehicles(vehicle, lane_index)
        lane = self.network.get_lane(lane_index)
        info = axis_info(lane)
        if info is not None:
            s = float(vehicle.position[0]) - info.sx
        else:
            s = lane.local_coordinates(vehicle.position)[0]
        if s != s:  # NaN: every stock comparison is False
            return None, None
        entry = self._lane_entry(lane)
        svals = entry.s
        objs = entry.objs
        n = len(svals)
        i = bisect_left(svals, s)
        # Front: smallest s_v >= s; the stock loop keeps the *last* such object in list order.
        v_front = None
        j = i
        while j < n:
            k = bisect_right(svals, svals[j], j)
            for m in range(k - 1, j - 1, -1):
                o = objs[m]
                if o is not vehicle:
                    v_front = o
                    break
            if v_front is not None:
                break
            j = k
        # Rear: largest s_v < s; the stock loop keeps the *first* such object in list order.
        # ``vehicle`` itself has s_v == s, so it cannot be a rear candidate.
        v_rear = None
        if i > 0:
            v_rear = objs[bisect_left(svals, svals[i - 1], 0, i)]
        return v_front, v_rear

    # ------------------------------------------------------------------ step / collisions

    def step(self, dt: float) -> None:
        """Stock ``Road.step``: move every vehicle, then handle collisions pair by pair.

        Pairs whose distance certainly exceeds the stock spherical pre-check radius are skipped;
        all other pairs go through the unchanged ``handle_collisions`` in the stock order.
        """
        from safelane.sim import substep

        substep.kinematic_step(self, dt)
        self._collide(dt)

    def _collide(self, dt: float) -> None:
        """The collision part of ``Road.step``: ``handle_collisions`` of every pair in the stock
        order, except those the broad phases rule out."""
        vehicles = self.vehicles
        candidates = self._collision_candidates(dt)
        objects = self.objects
        for i, vehicle in enumerate(vehicles):
            if candidates is None:
                for other in vehicles[i + 1 :]:
                    vehicle.handle_collisions(other, dt)
            else:
                for j in candidates[i]:
                    vehicle.handle_collisions(vehicles[j], dt)
            for other in objects:
                vehicle.handle_collisions(other, dt)

    def _collision_candidates(self, dt: float):
        """For each vehicle ``i``, the ``j > i`` whose pre-check might pass; ``None``: all pairs."""
        vehicles = self.vehicles
        n = len(vehicles)
        if n < 2:
            return None
        for v in vehicles:
            cls = type(v)
            if (
                cls.handle_collisions is not RoadObject.handle_collisions
                or cls._is_colliding is not RoadObject._is_colliding
            ):
                return None
        positions = np.array([v.position for v in vehicles], dtype=np.float64)
        if positions.shape != (n, 2):
            return None
        diagonal = np.array([v.diagonal for v in vehicles], dtype=np.float64)
        speed = np.array([v.speed for v in vehicles], dtype=np.float64)
        if not (
            np.isfinite(positions).all()
            and np.isfinite(diagonal).all()
            and np.isfinite(speed).all()
            and math.isfinite(dt)
        ):
            return None
        ii, jj = close_pairs(positions[:, 0], positions[:, 1], diagonal, speed, dt)
        candidates = [[] for _ in range(n)]
        if ii.size:
            keep = ~_surely_separated(vehicles, positions, speed, ii, jj, dt)
            ii = ii[keep]
            jj = jj[keep]
        for i, j in zip(ii.tolist(), jj.tolist(), strict=True):
            candidates[i].append(j)
        return candidates

    # ------------------------------------------------------------------ observation helpers

    def close_objects_to(
        self,
        vehicle,
        distance: float,
        count: int | None = None,
        see_behind: bool = True,
        sort: bool = True,
        vehicles_only: bool = False,
    ) -> object:
        """Stock ``Road.close_objects_to`` with a vectorised, exact distance filter.

        The filter ``np.linalg.norm(v.position - vehicle.position) < distance`` is decided from a
        vectorised squared distance when it is farther than a ``1e-9`` relative margin from the
        threshold, and by the stock expression otherwise. The remaining conditions, the order,
        the sort key and the truncation are the stock ones.
        """
        try:
            dist = float(distance)
        except (TypeError, ValueError):
            return super().close_objects_to(
                vehicle, distance, count, see_behind, sort, vehicles_only
            )
        if not (math.isfinite(dist) and dist > 0):
            return super().close_objects_to(
                vehicle, distance, count, see_behind, sort, vehicles_only
            )

        origin = vehicle.position
        length = vehicle.LENGTH

        def within(objs):
            if not objs:
                return []
            pos = np.array([o.position for o in objs], dtype=np.float64).reshape(len(objs), -1)
            if pos.shape[1] != 2:
                return [np.linalg.norm(o.position - origin) < distance for o in objs]
            dx = pos[:, 0] - origin[0]
            dy = pos[:, 1] - origin[1]
            d2 = dx * dx + dy * dy
            d2max = dist * dist
            sure_in = (d2 < d2max * (1.0 - _REL_MARGIN)).tolist()
            sure_out = (d2 > d2max * (1.0 + _REL_MARGIN)).tolist()
            result = []
            for o, a, b in zip(objs, sure_in, sure_out, strict=True):
                if a:
                    result.append(True)
                elif b:
                    result.append(False)
                else:
                    result.append(bool(np.linalg.norm(o.position - origin) < distance))
            return result

        vehicles = [
            v
            for v, near in zip(self.vehicles, within(self.vehicles), strict=True)
            if near
            and v is not vehicle
            and (see_behind or -2 * length < vehicle.lane_distance_to(v))
        ]
        obstacles = [
            o
            for o, near in zip(self.objects, within(self.objects), strict=True)
            if near and -2 * length < vehicle.lane_distance_to(o)
        ]
        objects_ = vehicles if vehicles_only else vehicles + obstacles
        if sort:
            objects_ = sorted(objects_, key=lambda o: abs(vehicle.lane_distance_to(o)))
        if count:
            objects_ = objects_[:count]
        return objects_


def is_index_safe(obj) -> bool:
    """Whether ``obj``'s class is known not to move objects during ``act()``."""
    return type(obj) in _INDEX_SAFE_TYPES


# Obstacles and landmarks never act, but may be in ``road.objects``; they are always index-safe.
_INDEX_SAFE_TYPES.update({Obstacle, Landmark})
