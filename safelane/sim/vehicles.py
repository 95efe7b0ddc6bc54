"""Vehicle subclasses with exact, cheaper scalar paths (highway-env 1.12.1).

The subclasses add no state of their own: :class:`safelane.sim.fast.FastHighwayEnv` lets the stock
code build the stock vehicles (so that the random number generator is consumed identically) and
then swaps the class of each vehicle it owns. Every overridden method is a transcription of the
stock method with the same floating-point operations in the same order; only these substitutions
are made, each exact:

* ``np.clip`` on a scalar -> :func:`safelane.sim._exact.clip` (same value and sign of zero);
* ``np.sin``/``np.tan``/``np.arcsin``/``np.arctan``/``np.cos`` -> the same numpy functions, skipped
  for a ``±0`` argument (result checked against numpy at import);
* ``lane.local_coordinates`` on an axis-aligned straight lane -> ``(px - sx, py - sy)``, exact up
  to the sign of zero (see :mod:`safelane.sim.road`), used only where that sign cannot matter;
* ``np.dot(ego.velocity - other.velocity, ego.direction)`` -> its first product when the ego
  direction is exactly ``(1, ±0)`` (see :func:`projected_speed_difference`);
* ``cos``/``sin`` of a heading are cached per object while the heading object is unchanged.
"""

from __future__ import annotations

import math

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import RoadObject

from safelane.sim import _exact
from safelane.sim.road import axis_info, register_index_safe_type

__all__ = [
    "FAST_VEHICLE_CLASSES",
    "FastIDMVehicle",
    "FastMDPVehicle",
    "cos_sin",
    "has_stock_kinematics",
    "projected_speed_difference",
]

_clip = _exact.clip
_sin = _exact.sin
_cos = _exact.cos
_tan = _exact.tan
_arcsin = _exact.arcsin
_arctan = _exact.arctan
_np_power = np.power
_np_dot = np.dot
_np_array = np.array
_PI = np.pi
_TWO_PI = 2 * np.pi
_PI_4 = np.pi / 4
_NEG_PI_4 = -np.pi / 4

# ``direction``/``velocity`` implementations known to be ``[cos(h), sin(h)]`` and
# ``speed * direction`` (filled in below with the fast classes' own, equivalent properties).
_KNOWN_DIRECTIONS: list = [RoadObject.direction]
_KNOWN_VELOCITIES: list = [Vehicle.velocity, RoadObject.velocity]
_KINEMATICS_CACHE: dict[type, bool] = {}


def cos_sin(obj) -> tuple[float, float]:
    """``(np.cos(obj.heading), np.sin(obj.heading))``, cached while the heading object is unchanged.

    Headings are immutable floats that are replaced (never mutated) by ``Vehicle.step``, so the
    identity of the heading object is a sound cache key.
    """
    h = obj.heading
    d = obj.__dict__
    cached = d.get("_safelane_cs")
    if cached is not None and cached[0] is h:
        return cached[1], cached[2]
    c = _cos(h)
    s = _sin(h)
    if type(h) is float or type(h) is np.float64:
        d["_safelane_cs"] = (h, c, s)
    return c, s


def has_stock_kinematics(obj) -> bool:
    """Whether ``obj.direction``/``obj.velocity`` are ``[cos(h), sin(h)]``/``speed * direction``."""
    cls = type(obj)
    known = _KINEMATICS_CACHE.get(cls)
    if known is None:
        direction = getattr(cls, "direction", None)
        velocity = getattr(cls, "velocity", None)
        known = any(direction is p for p in _KNOWN_DIRECTIONS) and any(
            velocity is p for p in _KNOWN_VELOCITIES
        )
        _KINEMATICS_CACHE[cls] = known
    return known


def projected_speed_difference(ego, other):
    """``np.dot(ego.velocity - other.velocity, ego.direction)``, exactly.

    ``velocity`` is ``speed * direction`` and ``direction`` is ``[cos(h), sin(h)]``, so the
    operands are ``[se*ce - so*co, se*sne - so*sno]`` and ``[ce, sne]``. When ``(ce, sne)`` is
    ``(1, ±0)``, ``a * 1 + b * (±0)`` is exactly ``a`` for any evaluation order, fused or not, as long
    as ``b`` is finite (only the sign of a zero result can differ; callers multiply it by a speed and
    add it to a non-zero gap, where the sign vanishes). Otherwise ``np.dot`` is called on the same
    arrays the stock code builds.
    """
    if not (has_stock_kinematics(ego) and has_stock_kinematics(other)):
        return _np_dot(ego.velocity - other.velocity, ego.direction)
    ce, sne = cos_sin(ego)
    co, sno = cos_sin(other)
    se = ego.speed
    so = other.speed
    a = se * ce - so * co
    b = se * sne - so * sno
    if ce == 1.0 and sne == 0.0 and a - a == 0 and b - b == 0:
        return a
    return _np_dot(_np_array([a, b]), _np_array([ce, sne]))


class _FastVehicleMixin(Vehicle):
    """Exact fast paths shared by the fast IDM and MDP vehicles.

    It derives from :class:`Vehicle` and adds no slots, so that the fast classes keep the memory
    layout of the stock classes (required to swap ``__class__`` of stock instances).
    """

    __slots__ = ()

    def _fast_kinematic_step(self, dt: float) -> None:
        """``Vehicle.step`` with scalar arithmetic.

        Stock: ``v = speed * [cos(h + beta), sin(h + beta)]; position += v * dt``, i.e. per
        component ``p + (speed * c) * dt``, which is what is computed here, in place.
        """
        self.clip_actions()
        action = self.action
        delta_f = action["steering"]
        beta = _arctan(1 / 2 * _tan(delta_f))
        speed = self.speed
        hb = self.heading + beta
        vx = speed * _cos(hb)
        vy = speed * _sin(hb)
        position = self.position
        position[0] = position[0] + vx * dt
        position[1] = position[1] + vy * dt
        if self.impact is not None:
            self.position += self.impact
            self.crashed = True
            self.impact = None
        self.heading += self.speed * _sin(beta) / (self.LENGTH / 2) * dt
        self.speed += action["acceleration"] * dt
        self.on_state_update()

    def lane_distance_to(self, other, lane=None) -> float:
        """``RoadObject.lane_distance_to``; ``(ox - sx) - (px - sx)`` on an axis lane.

        Each difference is the exact longitudinal coordinate (up to the sign of zero), and the
        stock code subtracts the two Python floats in the same order.
        """
        if not other:
            return np.nan
        if not lane:
            lane = self.lane
        info = axis_info(lane)
        if info is None:
            return super().lane_distance_to(other, lane)
        sx = info.sx
        return (float(other.position[0]) - sx) - (float(self.position[0]) - sx)

    def follow_road(self) -> None:
        """``ControlledVehicle.follow_road``; the ``after_end`` test is exact on axis lanes."""
        lane = self.road.network.get_lane(self.target_lane_index)
        info = axis_info(lane)
        if info is not None:
            s = float(self.position[0]) - info.sx
            # AbstractLane.after_end computes the coordinate itself when it is falsy; same value.
            if not s > info.after_end_threshold:
                return
        super().follow_road()

    def steering_control(self, target_lane_index) -> float:
        """``ControlledVehicle.steering_control`` with exact scalar primitives.

        On an axis lane the lateral coordinate is ``py - sy`` (exact up to the sign of zero); a
        signed zero there only changes the sign of a zero ``heading_command``, which is then added
        to the lane heading ``+0.0`` and vanishes. ``heading_at`` of a straight lane is its heading.
        ``utils.not_zero`` and ``utils.wrap_to_pi`` are inlined with the same operations.
        """
        target_lane = self.road.network.get_lane(target_lane_index)
        info = axis_info(target_lane)
        if info is None:
            return super().steering_control(target_lane_index)
        speed = self.speed
        # utils.not_zero(speed)
        if abs(speed) > 1e-2:
            nz_speed = speed
        elif speed >= 0:
            nz_speed = 1e-2
        else:
            nz_speed = -1e-2
        # Lateral position control
        lateral_speed_command = -self.KP_LATERAL * (float(self.position[1]) - info.sy)
        # Lateral speed to heading
        heading_command = _arcsin(_clip(lateral_speed_command / nz_speed, -1, 1))
        heading_ref = info.heading + _clip(heading_command, _NEG_PI_4, _PI_4)
        # Heading control: KP_HEADING * utils.wrap_to_pi(heading_ref - heading)
        heading_rate_command = self.KP_HEADING * (
            ((heading_ref - self.heading + _PI) % _TWO_PI) - _PI
        )
        # Heading rate to steering angle
        slip_angle = _arcsin(_clip(self.LENGTH / 2 / nz_speed * heading_rate_command, -1, 1))
        steering_angle = _arctan(2 * _tan(slip_angle))
        max_angle = self.MAX_STEERING_ANGLE
        return float(_clip(steering_angle, -max_angle, max_angle))

    @property
    def direction(self) -> np.ndarray:
        c, s = cos_sin(self)
        return np.array([c, s])

    @property
    def velocity(self) -> np.ndarray:
        return self.speed * self.direction


class FastMDPVehicle(_FastVehicleMixin, MDPVehicle):
    """:class:`MDPVehicle` (the ego vehicle of ``DiscreteMetaAction``) with exact fast paths."""

    def step(self, dt: float) -> None:
        """``Vehicle.step`` (MDPVehicle does not override it)."""
        self._fast_kinematic_step(dt)


class FastIDMVehicle(_FastVehicleMixin, IDMVehicle):
    """:class:`IDMVehicle` with exact fast paths for IDM, MOBIL helpers, steering and kinematics."""

    def act(self, action: dict | str = None):
        """Transcription of ``IDMVehicle.act`` with :func:`_exact.clip` for ``np.clip``."""
        if self.crashed:
            return
        action = {}
        # Lateral: MOBIL
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        action["steering"] = self.steering_control(self.target_lane_index)
        action["steering"] = _clip(
            action["steering"], -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE
        )

        # Longitudinal: IDM
        front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.lane_index)
        action["acceleration"] = self.acceleration(
            ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle
        )
        # When changing lane, check both current and target lanes
        if self.lane_index != self.target_lane_index:
            front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.target_lane_index)
            target_idm_acceleration = self.acceleration(
                ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle
            )
            action["acceleration"] = min(action["acceleration"], target_idm_acceleration)
        action["acceleration"] = _clip(action["acceleration"], -self.ACC_MAX, self.ACC_MAX)
        # Skip ControlledVehicle.act(), or the command will be overridden.
        Vehicle.act(self, action)

    def step(self, dt: float):
        """``IDMVehicle.step``: advance the lane-change timer, then ``Vehicle.step``."""
        self.timer += dt
        self._fast_kinematic_step(dt)

    def acceleration(
        self,
        ego_vehicle: ControlledVehicle,
        front_vehicle: Vehicle = None,
        rear_vehicle: Vehicle = None,
    ) -> float:
        """Transcription of ``IDMVehicle.acceleration`` (``np.power`` kept: it is not ``x * x``).

        ``utils.not_zero`` is inlined with the same comparisons.
        """
        if not ego_vehicle or not isinstance(ego_vehicle, Vehicle):
            return 0
        ego_target_speed = getattr(ego_vehicle, "target_speed", 0)
        lane = ego_vehicle.lane
        if lane and lane.speed_limit is not None:
            ego_target_speed = _clip(ego_target_speed, 0, lane.speed_limit)
        # utils.not_zero(ego_target_speed)
        if abs(ego_target_speed) > 1e-2:
            nz = ego_target_speed
        elif ego_target_speed >= 0:
            nz = 1e-2
        else:
            nz = -1e-2
        comfort = self.COMFORT_ACC_MAX
        acceleration = comfort * (1 - _np_power(max(ego_vehicle.speed, 0) / abs(nz), self.DELTA))

        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            # utils.not_zero(d)
            if not abs(d) > 1e-2:
                d = 1e-2 if d >= 0 else -1e-2
            acceleration -= comfort * _np_power(self.desired_gap(ego_vehicle, front_vehicle) / d, 2)
        return acceleration

    def desired_gap(
        self,
        ego_vehicle: Vehicle,
        front_vehicle: Vehicle = None,
        projected: bool = True,
    ) -> float:
        """Transcription of ``IDMVehicle.desired_gap``.

        ``np.sqrt`` is correctly rounded, as is ``math.sqrt``; the projected speed difference is
        computed by :func:`projected_speed_difference`.
        """
        d0 = self.DISTANCE_WANTED
        tau = self.TIME_WANTED
        ab = -self.COMFORT_ACC_MAX * self.COMFORT_ACC_MIN
        dv = (
            projected_speed_difference(ego_vehicle, front_vehicle)
            if projected
            else ego_vehicle.speed - front_vehicle.speed
        )
        d_star = d0 + ego_vehicle.speed * tau + ego_vehicle.speed * dv / (2 * math.sqrt(ab))
        return d_star


_KNOWN_DIRECTIONS.append(_FastVehicleMixin.direction)
_KNOWN_VELOCITIES.append(_FastVehicleMixin.velocity)

register_index_safe_type(FastIDMVehicle)
register_index_safe_type(FastMDPVehicle)

#: Stock class -> accelerated class, for the vehicles our environments own.
FAST_VEHICLE_CLASSES: dict[type, type] = {
    IDMVehicle: FastIDMVehicle,
    MDPVehicle: FastMDPVehicle,
}
