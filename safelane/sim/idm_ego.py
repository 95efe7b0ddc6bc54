"""The ego drives its speed with IDM while the agent decides its lanes (``env.longitudinal: idm``).

A production lane-change module sits on top of a longitudinal controller. With the paper's three
lateral actions, highway-env's ego (an ``MDPVehicle``) holds a constant target speed and cannot
brake for a slower or stopped leader. Here the ego is an :class:`IDMVehicle` (the model highway-env's
own traffic drives with: IDM acceleration towards ``target_speed``, braking for the leader in its
lane and, during a lane change, in its target lane) whose lane changes come from the agent's actions
instead of MOBIL.

:class:`IDMLongitudinal` swaps the ego for such a vehicle after every reset, at the same dynamical
state, consuming no random numbers, so that the stock and the fast simulation stay bit-identical
(the fast one uses :class:`FastLaneDecisionIDMVehicle`, built on the exact
:class:`~safelane.sim.vehicles.FastIDMVehicle`). Both are drawn in highway-env's ego colour, as is
:class:`IDMMobilEgo`, the ego of the reference driver ``rule_idm_mobil`` (highway-env's IDM +
MOBIL vehicle, otherwise unchanged).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.graphics import VehicleGraphics

from safelane.sim.road import register_index_safe_type
from safelane.sim.substep import register_vector_type
from safelane.sim.traffic import register_idm_row_type, register_lane_decider_type
from safelane.sim.vehicles import FastIDMVehicle, FastMDPVehicle

__all__ = [
    "FastIDMMobilEgo",
    "FastLaneDecisionIDMVehicle",
    "IDMLongitudinal",
    "IDMMobilEgo",
    "LaneDecisionIDMVehicle",
]


class _EgoColour:
    """An IDM ego drawn as highway-env draws its own (MDP) ego, not in the traffic's blue."""

    @property
    def color(self) -> tuple[int, ...] | None:
        """Drawn as highway-env draws its own (MDP) ego: green, red once crashed.

        ``VehicleGraphics.get_color`` uses a vehicle's ``color`` when it is set, before the crashed
        red and the class colours (every ``IDMVehicle`` in the traffic's blue); ``None`` leaves the
        crashed red to it. A colour set on the vehicle (``create_from`` copies one) is kept. Drawing
        only: nothing in the simulation reads it.
        """
        explicit = self.__dict__.get("_color")
        if explicit is not None:
            return explicit
        return None if self.crashed else VehicleGraphics.EGO_COLOR

    @color.setter
    def color(self, value: tuple[int, ...] | None) -> None:
        self._color = value


class _LaneDecisionMixin(_EgoColour):
    """``act("LANE_LEFT" | "IDLE" | "LANE_RIGHT")`` sets the target lane exactly as highway-env's
    ``ControlledVehicle.act`` does; the IDM vehicle's own ``act`` then steers and accelerates
    (MOBIL is off: ``enable_lane_change = False``)."""

    def act(self, action: dict | str = None):
        self._lane_decision(action)
        super().act()

    def decide(self, action: dict | str = None) -> None:
        """``act(action)`` without the action it computes (steering, acceleration): the target
        lane it sets (the agent's decision, then ``IDMVehicle.act``'s ``follow_road`` and MOBIL)."""
        self._lane_decision(action)
        if not self.crashed:
            self.follow_road()
            if self.enable_lane_change:
                self.change_lane_policy()

    def _lane_decision(self, action) -> None:
        if isinstance(action, str) and not self.crashed:
            self.follow_road()
            if action in ("LANE_LEFT", "LANE_RIGHT"):
                _from, _to, _id = self.target_lane_index
                step = 1 if action == "LANE_RIGHT" else -1
                last = len(self.road.network.graph[_from][_to]) - 1
                target_lane_index = (_from, _to, np.clip(_id + step, 0, last))
                if self.road.network.get_lane(target_lane_index).is_reachable_from(self.position):
                    self.target_lane_index = target_lane_index


class LaneDecisionIDMVehicle(_LaneDecisionMixin, IDMVehicle):
    """An IDM ego whose lane changes are the agent's (stock highway-env code paths)."""


class FastLaneDecisionIDMVehicle(_LaneDecisionMixin, FastIDMVehicle):
    """The same on the fast simulation's exact IDM paths."""


register_index_safe_type(FastLaneDecisionIDMVehicle)  # act() moves nothing, edits no vehicle list
# act(None) is FastIDMVehicle.act: it writes only its own decisions and action (safelane.sim.substep)
register_vector_type(FastLaneDecisionIDMVehicle)
# act(None) is FastIDMVehicle.act with MOBIL off (enable_lane_change = False)
register_idm_row_type(FastLaneDecisionIDMVehicle)
# act(meta_action) is decide(meta_action) plus its steering and acceleration (from its state)
register_lane_decider_type(FastLaneDecisionIDMVehicle)


class IDMMobilEgo(_EgoColour, IDMVehicle):
    """The reference driver's ego (``rule_idm_mobil``): highway-env's ``IDMVehicle`` unchanged (IDM
    speed, MOBIL lane changes), drawn in the ego's colour."""


class FastIDMMobilEgo(_EgoColour, FastIDMVehicle):
    """The same on the fast simulation's exact IDM paths (its ``act`` runs scalar: the batched
    MOBIL decisions take only ``FastIDMVehicle`` itself)."""


register_index_safe_type(FastIDMMobilEgo)
register_vector_type(FastIDMMobilEgo)
register_idm_row_type(FastIDMMobilEgo)


class IDMLongitudinal(gym.Wrapper):
    """After each reset, the ego becomes an IDM vehicle with desired speed ``target_speed`` that
    takes the lateral meta-actions (0 = left, 1 = keep lane, 2 = right) as lane decisions.

    ``time_gap``: the ego's IDM time gap in seconds (``TIME_WANTED``, set on the ego alone);
    ``None`` keeps highway-env's 1.5 s, the traffic's. ``acceleration_exponent``: the ego's IDM
    exponent ``DELTA`` (how long it keeps accelerating near its comfort maximum as it nears its
    desired speed); ``None`` keeps highway-env's 4 (the traffic draws its own in [3.5, 4.5]). The
    fast simulation runs an ego with its own time gap and exponent exactly, on its batched paths
    (:mod:`safelane.sim.traffic`).

    Examples:
        >>> import gymnasium as gym
        >>> import highway_env  # noqa: F401
        >>> config = {"action": {"type": "DiscreteMetaAction", "longitudinal": False}}
        >>> env = IDMLongitudinal(gym.make("highway-fast-v0", config=config), target_speed=30.0)
        >>> _ = env.reset(seed=0)
        >>> type(env.unwrapped.vehicle).__name__
        'LaneDecisionIDMVehicle'
    """

    def __init__(
        self,
        env: gym.Env,
        target_speed: float,
        time_gap: float | None = None,
        acceleration_exponent: float | None = None,
    ):
        super().__init__(env)
        if not target_speed > 0:
            raise ValueError(f"target_speed={target_speed!r} is out of range: must be > 0")
        for name, value in (
            ("time_gap", time_gap),
            ("acceleration_exponent", acceleration_exponent),
        ):
            if value is not None and not value > 0:
                raise ValueError(f"{name}={value!r} is out of range: must be > 0")
        self.target_speed = float(target_speed)
        self.time_gap = None if time_gap is None else float(time_gap)
        self.acceleration_exponent = (
            None if acceleration_exponent is None else float(acceleration_exponent)
        )

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        highway = self.env.unwrapped
        ego = highway.vehicle
        cls = FastLaneDecisionIDMVehicle if type(ego) is FastMDPVehicle else LaneDecisionIDMVehicle
        idm_ego = cls.create_from(ego)
        idm_ego.enable_lane_change = False
        idm_ego.target_speed = self.target_speed
        if self.time_gap is not None:
            idm_ego.TIME_WANTED = self.time_gap
        if self.acceleration_exponent is not None:
            idm_ego.DELTA = self.acceleration_exponent
        vehicles = highway.road.vehicles
        vehicles[vehicles.index(ego)] = idm_ego
        highway.controlled_vehicles[highway.controlled_vehicles.index(ego)] = idm_ego
        return observation, info
