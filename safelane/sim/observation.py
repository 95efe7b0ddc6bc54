"""Kinematics observation without pandas, bit-identical to highway-env 1.12.1's.

The stock :class:`KinematicObservation` builds a ``pandas.DataFrame`` from per-vehicle dicts,
normalises and clips columns, pads with zero rows and converts to ``float32``. All of these are
element-wise float64 operations, so doing them on a float64 ``numpy`` array with the same
expressions gives the same bits:

* ``utils.lmap(series, ...)`` is ``y0 + (v - x0) * (y1 - y0) / (x1 - x0)``, element-wise;
* ``np.clip(series, -1, 1)`` dispatches to ``Series.clip``, which keeps ``x`` when ``x >= -1``
  (resp. ``x <= 1``) and keeps NaN: the same values as ``np.clip`` on the array (with non-zero
  bounds the sign-of-zero rules cannot differ);
* integer columns (``presence``) hold ``1``, exactly representable, and end up as float32 ``1.0``
  either way;
* the ``shuffled`` order shuffles the same rows with the same generator call.

Per-vehicle features ``presence, x, y, vx, vy, heading, cos_h, sin_h`` are computed directly
(``velocity = speed * [cos h, sin h]``, relative values subtracted as in ``Vehicle.to_dict``);
any other feature, or any object whose class changes ``to_dict``/``velocity``/``direction``, goes
through the stock ``to_dict``.
"""

from __future__ import annotations

import numpy as np
from highway_env import utils
from highway_env.envs.common.observation import KinematicObservation
from highway_env.road.lane import AbstractLane
from highway_env.vehicle.kinematics import Vehicle

from safelane.sim.vehicles import cos_sin, has_stock_kinematics

__all__ = ["FastKinematicObservation"]

_FAST_FEATURES = frozenset({"presence", "x", "y", "vx", "vy", "heading", "cos_h", "sin_h"})
_STOCK_TO_DICT = Vehicle.to_dict


def _fast_row_ok(obj) -> bool:
    return type(obj).to_dict is _STOCK_TO_DICT and has_stock_kinematics(obj)


def _fast_row(v, origin, features) -> list:
    """The requested entries of ``v.to_dict(origin)``, for a vehicle with stock kinematics."""
    c, s = cos_sin(v)
    speed = v.speed
    position = v.position
    x = position[0]
    y = position[1]
    vx = speed * c
    vy = speed * s
    if origin is not None:
        oc, os_ = cos_sin(origin)
        ospeed = origin.speed
        opos = origin.position
        x = x - opos[0]
        y = y - opos[1]
        vx = vx - ospeed * oc
        vy = vy - ospeed * os_
    values = {
        "presence": 1,
        "x": x,
        "y": y,
        "vx": vx,
        "vy": vy,
        "heading": v.heading,
        "cos_h": c,
        "sin_h": s,
    }
    return [values[f] for f in features]


class FastKinematicObservation(KinematicObservation):
    """:class:`KinematicObservation` computed with numpy only (same bytes as the stock one)."""

    def _default_features_range(self) -> dict:
        # Same expression as KinematicObservation.normalize_obs
        side_lanes = self.env.road.network.all_side_lanes(self.observer_vehicle.lane_index)
        return {
            "x": [-5.0 * Vehicle.MAX_SPEED, 5.0 * Vehicle.MAX_SPEED],
            "y": [
                -AbstractLane.DEFAULT_WIDTH * len(side_lanes),
                AbstractLane.DEFAULT_WIDTH * len(side_lanes),
            ],
            "vx": [-2 * Vehicle.MAX_SPEED, 2 * Vehicle.MAX_SPEED],
            "vy": [-2 * Vehicle.MAX_SPEED, 2 * Vehicle.MAX_SPEED],
        }

    def observe(self) -> np.ndarray:
        features = list(self.features)
        if len(set(features)) != len(features):
            # Duplicate DataFrame columns have pandas-specific semantics: use the stock code.
            return super().observe()
        if not self.env.road:
            return np.zeros(self.space().shape)

        ego = self.observer_vehicle
        close_vehicles = self.env.road.close_objects_to(
            ego,
            self.env.PERCEPTION_DISTANCE,
            count=self.vehicles_count - 1,
            see_behind=self.see_behind,
            sort=self.order == "sorted",
            vehicles_only=not self.include_obstacles,
        )
        fast = _FAST_FEATURES.issuperset(features)

        # Add ego-vehicle
        if fast and _fast_row_ok(ego):
            rows = [_fast_row(ego, None, features)]
        else:
            d = ego.to_dict()
            rows = [[d[f] for f in features]]
        # Add nearby traffic
        if close_vehicles:
            origin = ego if not self.absolute else None
            for v in close_vehicles[-self.vehicles_count + 1 :]:
                if fast and _fast_row_ok(v) and (origin is None or _fast_row_ok(origin)):
                    rows.append(_fast_row(v, origin, features))
                else:
                    d = v.to_dict(origin, observe_intentions=self.observe_intentions)
                    rows.append([d[f] for f in features])
        obs = np.array(rows, dtype=np.float64).reshape(len(rows), len(features))

        # Normalize and clip
        if self.normalize:
            if not self.features_range:
                self.features_range = self._default_features_range()
            for feature, f_range in self.features_range.items():
                if feature in features:
                    j = features.index(feature)
                    obs[:, j] = utils.lmap(obs[:, j], [f_range[0], f_range[1]], [-1, 1])
                    if self.clip:
                        obs[:, j] = np.clip(obs[:, j], -1, 1)
        # Fill missing rows
        if obs.shape[0] < self.vehicles_count:
            obs = np.concatenate(
                [obs, np.zeros((self.vehicles_count - obs.shape[0], len(features)))], axis=0
            )
        if self.order == "shuffled":
            self.env.np_random.shuffle(obs[1:])
        # Flatten (the stock space's dtype without building its Box: ~70 µs an observation)
        stock_space = type(self).space is KinematicObservation.space
        return obs.astype(np.float32 if stock_space else self.space().dtype)
