"""The scene of a reset, built as highway-env 1.12.1 builds it, with one cost removed.

``HighwayEnv._create_vehicles`` places each new vehicle with ``Vehicle.create_random``, whose
``x0 = np.max([lane.local_coordinates(v.position)[0] for v in road.vehicles])`` makes a reset
quadratic in the vehicle count: 1,275 ``local_coordinates`` calls a highway-v0 reset, ~7 % of an
evaluation's time under cProfile. :func:`create_vehicles` is a transcription of that method (and
of ``HighwayEnvFast``'s, which also turns the other vehicles' collision checks off) and
:func:`create_random` one of ``Vehicle.create_random``: the same random draws in the same order,
the same floating-point operations, with one exact substitution.

On an axis-aligned straight lane (:func:`~safelane.sim.road.axis_info`: direction exactly
``(1, 0)``) and a finite position, ``local_coordinates(p)[0]`` is ``p[0] - sx`` exactly up to the
sign of zero (see :mod:`safelane.sim.road`). Rounding ``x -> fl(x - sx)`` is monotone, so the
largest rounded difference is the rounded difference of the largest ``p[0]``:
``x0 = max(p[0]) - sx``. The sign of a zero ``x0`` cannot reach the vehicle: the next operation
adds the positive offset (``+0 + d == -0 + d`` for ``d > 0``). Where a position is not finite,
the offset is not positive, or the lane is not an axis lane, the stock expression runs.
"""

from __future__ import annotations

import math

import numpy as np
from highway_env import utils
from highway_env.envs.highway_env import HighwayEnv, HighwayEnvFast
from highway_env.utils import near_split
from highway_env.vehicle.kinematics import Vehicle

from safelane.sim.road import axis_info

__all__ = ["create_random", "create_vehicles", "transcribed"]

_STOCK_CREATE_RANDOM = Vehicle.create_random.__func__
#: The stock classes whose ``_create_vehicles`` :func:`create_vehicles` transcribes, in MRO order.
_TRANSCRIBED = ((HighwayEnv,), (HighwayEnvFast, HighwayEnv))


def transcribed(env, below: type) -> bool:
    """Whether :func:`create_vehicles` is what ``env``'s ``_create_vehicles`` runs after the
    class ``below`` (in its MRO): the stock ``HighwayEnv`` (or ``HighwayEnvFast``, then
    ``HighwayEnv``) method, not overridden between, with other vehicles whose class keeps the
    stock ``create_random``."""
    mro = type(env).__mro__
    definers = tuple(c for c in mro[mro.index(below) + 1 :] if "_create_vehicles" in c.__dict__)
    if definers not in _TRANSCRIBED:
        return False
    other = utils.class_from_path(env.config["other_vehicles_type"])
    return getattr(other.create_random, "__func__", None) is _STOCK_CREATE_RANDOM


def create_vehicles(env) -> None:
    """Transcription of ``HighwayEnv._create_vehicles`` (highway-env 1.12.1), then, for a
    ``HighwayEnvFast``, of its own loop; vehicles placed by :func:`create_random`."""
    config = env.config
    other_vehicles_type = utils.class_from_path(config["other_vehicles_type"])
    other_per_controlled = near_split(
        config["vehicles_count"], num_bins=config["controlled_vehicles"]
    )

    env.controlled_vehicles = []
    front = _Front(env.road.vehicles)
    for others in other_per_controlled:
        vehicle = create_random(
            Vehicle,
            env.road,
            speed=25.0,
            lane_id=config["initial_lane_id"],
            spacing=config["ego_spacing"],
            front=front,
        )
        vehicle = env.action_type.vehicle_class(
            env.road, vehicle.position, vehicle.heading, vehicle.speed
        )
        env.controlled_vehicles.append(vehicle)
        env.road.vehicles.append(vehicle)
        front.add(vehicle)

        for _ in range(others):
            vehicle = create_random(
                other_vehicles_type,
                env.road,
                spacing=1 / config["vehicles_density"],
                front=front,
            )
            vehicle.randomize_behavior()
            env.road.vehicles.append(vehicle)
            front.add(vehicle)
    if isinstance(env, HighwayEnvFast):
        # Disable collision check for uncontrolled vehicles
        for vehicle in env.road.vehicles:
            if vehicle not in env.controlled_vehicles:
                vehicle.check_collisions = False


class _Front:
    """The largest x of the vehicles placed so far (the road's list, appended to one by one),
    and whether every position was a finite float64 2-vector: what :func:`create_random`'s
    exact ``x0`` needs, kept as each vehicle is added instead of re-read from every vehicle."""

    def __init__(self, vehicles) -> None:
        self.vehicles = vehicles
        self.count = 0
        self.ok = True
        self.x_max = -np.inf
        for vehicle in vehicles:
            self.add(vehicle)

    def add(self, vehicle) -> None:
        p = vehicle.position
        if isinstance(p, np.ndarray) and p.shape == (2,) and p.dtype == np.float64:
            x, y = p.tolist()
            self.ok &= math.isfinite(x) and math.isfinite(y)
            self.x_max = x if x > self.x_max else self.x_max
        else:
            self.ok = False
        self.count += 1

    def x(self, vehicles) -> float | None:
        """The largest x of ``vehicles`` if they are the vehicles added and all were finite."""
        if vehicles is self.vehicles and self.count == len(vehicles) and self.ok:
            return self.x_max
        return None


def create_random(
    cls,
    road,
    speed: float = None,
    lane_from: str | None = None,
    lane_to: str | None = None,
    lane_id: int | None = None,
    spacing: float = 1,
    front: _Front | None = None,
):
    """Transcription of ``Vehicle.create_random`` (highway-env 1.12.1) as ``cls.create_random``,
    its ``x0`` exact and linear on an axis lane (module docstring; ``front``: the largest x of
    the road's vehicles, kept by :func:`create_vehicles` as it adds them)."""
    _from = lane_from or road.np_random.choice(list(road.network.graph.keys()))
    _to = lane_to or road.np_random.choice(list(road.network.graph[_from].keys()))
    _id = (
        lane_id
        if lane_id is not None
        else road.np_random.choice(len(road.network.graph[_from][_to]))
    )
    lane = road.network.get_lane((_from, _to, _id))
    if speed is None:
        if lane.speed_limit is not None:
            speed = road.np_random.uniform(0.7 * lane.speed_limit, 0.8 * lane.speed_limit)
        else:
            speed = road.np_random.uniform(
                Vehicle.DEFAULT_INITIAL_SPEEDS[0], Vehicle.DEFAULT_INITIAL_SPEEDS[1]
            )
    default_spacing = 12 + 1.0 * speed
    offset = spacing * default_spacing * np.exp(-5 / 40 * len(road.network.graph[_from][_to]))
    vehicles = road.vehicles
    if not len(vehicles):
        x0 = 3 * offset
        x0 += offset * road.np_random.uniform(0.9, 1.1)
    else:
        step = offset * road.np_random.uniform(0.9, 1.1)  # no draw in the stock max: same order
        info = axis_info(lane) if step > 0 else None
        x_max = None if info is None or front is None else front.x(vehicles)
        positions = (
            None if info is None or x_max is not None else np.array([v.position for v in vehicles])
        )
        if x_max is not None:
            x0 = x_max - info.sx
        elif (
            positions is not None
            and positions.shape == (len(vehicles), 2)
            and (positions.dtype == np.float64 and np.isfinite(positions).all())
        ):
            x0 = positions[:, 0].max() - info.sx
        else:
            x0 = np.max([lane.local_coordinates(v.position)[0] for v in vehicles])
        x0 += step
    return cls(road, lane.position(x0, 0), lane.heading_at(x0), speed)
