"""Safety features of the ego vehicle, computed from highway-env's Kinematics observation.

The observation must be in physical units (metres, m/s): highway-env's ``Kinematics`` observation with
``normalize=False``, ``absolute=False`` (the ego row, first, is absolute; the other rows are relative
to it), ``see_behind=True`` (so followers are visible) and ``order="sorted"``. Missing vehicles are
zero-padded rows with ``presence == 0``. :data:`KINEMATICS_OBSERVATION` is such a config.

Every feature is finite by construction: when there is no leader, no follower or no closing speed,
gaps are capped at ``perception_range`` and times at their horizon.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import Transform

from safelane.transforms import keys
from safelane.transforms._common import check_number, keep_where_not_reset
from safelane.transforms.keys import SAFETY_FEATURE_KEYS

# highway-env geometry (StraightLane.DEFAULT_WIDTH, Vehicle.LENGTH, Vehicle.WIDTH)
LANE_WIDTH = 4.0
VEHICLE_LENGTH = 5.0
VEHICLE_WIDTH = 2.0

KINEMATICS_FEATURES = ("presence", "x", "y", "vx", "vy")

#: The highway-env observation config these transforms expect (physical units, ego row absolute).
KINEMATICS_OBSERVATION = {
    "type": "Kinematics",
    "vehicles_count": 10,
    "features": list(KINEMATICS_FEATURES),
    "normalize": False,
    "absolute": False,
    "see_behind": True,
    "order": "sorted",
    "clip": False,
}


def time_to_collision(
    gap: torch.Tensor, closing_speed: torch.Tensor, horizon: float
) -> torch.Tensor:
    """Seconds until the gap closes at the current closing speed, capped at ``horizon``.

    A zero or negative closing speed means the gap is not shrinking: the TTC is the horizon.
    """
    closing = closing_speed > 0
    ttc = gap.clamp_min(0) / torch.where(closing, closing_speed, torch.ones_like(closing_speed))
    return torch.where(closing, ttc, torch.full_like(gap, horizon)).clamp(0, horizon)


def time_headway(gap: torch.Tensor, speed: torch.Tensor, horizon: float) -> torch.Tensor:
    """Seconds the ego needs to cover the gap to its leader at its own speed, capped at ``horizon``."""
    moving = speed > 0
    headway = gap.clamp_min(0) / torch.where(moving, speed, torch.ones_like(speed))
    return torch.where(moving, headway, torch.full_like(gap, horizon)).clamp(0, horizon)


def nearest_in_lane(
    others: torch.Tensor,
    present: torch.Tensor,
    ahead: bool,
    lane_width: float,
    vehicle_length: float,
    perception_range: float,
    x_index: int,
    y_index: int,
    vx_index: int,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Gap (bumper to bumper), closing speed and presence of the nearest vehicle ahead/behind the ego.

    ``others`` holds the other vehicles' rows relative to the ego, shaped ``(*batch, vehicles, features)``.
    Closing speed is positive when the gap is shrinking. With no such vehicle, the gap is
    ``perception_range``, the closing speed 0 and ``found`` False.
    """
    dx, dy, dvx = others[..., x_index], others[..., y_index], others[..., vx_index]
    in_lane = present & (dy.abs() < lane_width / 2)
    side = dx > 0 if ahead else dx < 0
    candidate = in_lane & side
    distance = torch.where(candidate, dx.abs(), torch.full_like(dx, float("inf")))
    nearest_distance, nearest = distance.min(dim=-1, keepdim=True)
    found = torch.isfinite(nearest_distance)
    gap = torch.where(
        found,
        (nearest_distance - vehicle_length).clamp(0, perception_range),
        torch.full_like(nearest_distance, perception_range),
    )
    relative_speed = dvx.gather(-1, nearest)
    # ahead: the leader's relative speed is negative when the ego is faster; behind: the
    # follower's relative speed is positive when it is faster than the ego.
    closing = -relative_speed if ahead else relative_speed
    closing = torch.where(found, closing, torch.zeros_like(closing))
    return gap, closing, found


#: The rear TTC of every step, before it is kept only for steps with a lane change (internal).
_REAR_ANY_STEP = "_time_to_collision_rear"


class SafetyFeatures(Transform):
    """Writes the ego's safety features, computed from the Kinematics observation, into the TensorDict.

    Keys written (each shaped ``(*batch, 1)``, declared in the observation spec):

    - ``ego_speed``: forward speed (m/s); ``ego_lane``: lane index from the lateral position;
    - ``gap_front`` (m) and ``closing_speed_front`` (m/s, > 0 when closing) to the leader in the ego lane;
    - ``time_to_collision`` with that leader and ``time_to_collision_rear`` with the follower in the
      lane the ego has just entered (the horizon when no lane change happened this step) (s);
    - ``time_headway``: gap to the leader over the ego's speed (s);
    - ``traffic_density``: vehicles within ``density_radius`` metres along the road, per km and lane;
    - ``distance_to_road_edge`` (m, from the vehicle's side; negative when over the edge) and
      ``lane_boundary_violation`` (the vehicle body crosses a road edge);
    - ``lane_change``: the ego's lane index changed this step; ``speed_change``: absolute change of
      the ego's speed this step (m/s);
    - ``steps_since_lane_change``: steps between the previous lane change and this step (per-env
      state kept in the TensorDict like :class:`~torchrl.envs.transforms.StepCounter`; capped at
      ``max_steps_since_lane_change``, the value it takes on reset).

    Args:
        lanes_count: number of lanes of the road (for the road edges and the density).
        in_key: the raw Kinematics observation, physical units (see :data:`KINEMATICS_OBSERVATION`).
        features: the observation's feature names, in order; must include presence, x, y, vx.
        perception_range: gap reported when there is no vehicle (m).
        ttc_horizon, headway_horizon: caps of the time features (s).
        density_radius: half-length of the road window over which density is counted (m).
        lane_width, vehicle_length, vehicle_width: highway-env's geometry.
        max_steps_since_lane_change: cap of the lane-change counter (its value after a reset).

    Examples:
        >>> import gymnasium as gym
        >>> import highway_env  # noqa: F401  (registers the envs)
        >>> from torchrl.envs import GymWrapper, TransformedEnv
        >>> from safelane.transforms import KINEMATICS_OBSERVATION, SafetyFeatures
        >>> config = {"observation": KINEMATICS_OBSERVATION, "lanes_count": 3, "vehicles_count": 10}
        >>> env = TransformedEnv(
        ...     GymWrapper(gym.make("highway-fast-v0", config=config)), SafetyFeatures(lanes_count=3)
        ... )
        >>> rollout = env.rollout(3)
        >>> rollout["next", "time_to_collision"].shape
        torch.Size([3, 1])
    """

    def __init__(
        self,
        lanes_count: int,
        in_key: str = keys.OBSERVATION,
        features: Sequence[str] = KINEMATICS_FEATURES,
        perception_range: float = 100.0,
        ttc_horizon: float = 10.0,
        headway_horizon: float = 10.0,
        density_radius: float = 50.0,
        lane_width: float = LANE_WIDTH,
        vehicle_length: float = VEHICLE_LENGTH,
        vehicle_width: float = VEHICLE_WIDTH,
        max_steps_since_lane_change: int = 1000,
    ):
        features = list(features)
        missing = {"presence", "x", "y", "vx"} - set(features)
        if missing:
            raise ValueError(f"SafetyFeatures needs observation features {sorted(missing)}")
        if lanes_count < 1:
            raise ValueError(f"lanes_count must be >= 1, got {lanes_count}")
        for name, value in [
            ("perception_range", perception_range),
            ("ttc_horizon", ttc_horizon),
            ("headway_horizon", headway_horizon),
            ("density_radius", density_radius),
            ("lane_width", lane_width),
            ("vehicle_length", vehicle_length),
            ("vehicle_width", vehicle_width),
            ("max_steps_since_lane_change", max_steps_since_lane_change),
        ]:
            check_number(name, value, lambda v: v > 0, "> 0")
        super().__init__(in_keys=[in_key], out_keys=list(SAFETY_FEATURE_KEYS))
        self.lanes_count = int(lanes_count)
        self.index = {name: features.index(name) for name in ("presence", "x", "y", "vx")}
        self.perception_range = float(perception_range)
        self.ttc_horizon = float(ttc_horizon)
        self.headway_horizon = float(headway_horizon)
        self.density_radius = float(density_radius)
        self.lane_width = float(lane_width)
        self.vehicle_length = float(vehicle_length)
        self.vehicle_width = float(vehicle_width)
        self.max_steps_since_lane_change = int(max_steps_since_lane_change)

    # -- the features of one observation ---------------------------------------------------------
    def observation_features(self, observation: torch.Tensor) -> dict[str, torch.Tensor]:
        """Features that depend on one observation only (no previous step)."""
        i = self.index
        observation = torch.nan_to_num(observation.float(), nan=0.0, posinf=0.0, neginf=0.0)
        ego, others = observation[..., 0, :], observation[..., 1:, :]
        present = others[..., i["presence"]] > 0.5
        ego_speed = ego[..., i["vx"] : i["vx"] + 1]
        ego_y = ego[..., i["y"] : i["y"] + 1]

        def nearest(ahead: bool):
            return nearest_in_lane(
                others,
                present,
                ahead,
                self.lane_width,
                self.vehicle_length,
                self.perception_range,
                i["x"],
                i["y"],
                i["vx"],
            )

        gap_front, closing_front, leader = nearest(ahead=True)
        gap_rear, closing_rear, _ = nearest(ahead=False)
        headway = time_headway(gap_front, ego_speed, self.headway_horizon)
        headway = torch.where(leader, headway, torch.full_like(headway, self.headway_horizon))

        near = present & (others[..., i["x"]].abs() <= self.density_radius)
        window_km = 2 * self.density_radius / 1000.0
        density = near.sum(-1, keepdim=True).float() / (window_km * self.lanes_count)

        half_lane = self.lane_width / 2
        to_left_edge = ego_y + half_lane
        to_right_edge = (self.lanes_count - 1) * self.lane_width + half_lane - ego_y
        to_edge = torch.minimum(to_left_edge, to_right_edge) - self.vehicle_width / 2
        lane = torch.round(ego_y / self.lane_width).clamp(0, self.lanes_count - 1).long()
        return {
            keys.EGO_SPEED: ego_speed,
            keys.EGO_LANE: lane,
            keys.GAP_FRONT: gap_front,
            keys.CLOSING_SPEED_FRONT: closing_front,
            keys.TIME_TO_COLLISION: time_to_collision(gap_front, closing_front, self.ttc_horizon),
            _REAR_ANY_STEP: time_to_collision(gap_rear, closing_rear, self.ttc_horizon),
            keys.TIME_HEADWAY: headway,
            keys.TRAFFIC_DENSITY: density,
            keys.DISTANCE_TO_ROAD_EDGE: to_edge,
            keys.LANE_BOUNDARY_VIOLATION: to_edge < 0,
        }

    def _write(self, tensordict: TensorDictBase, features: dict[str, torch.Tensor]) -> None:
        for key, value in features.items():
            if not key.startswith("_"):
                tensordict.set(key, value)

    # -- TorchRL hooks ---------------------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        features = self.observation_features(next_tensordict.get(self.in_keys[0]))
        lane, speed = features[keys.EGO_LANE], features[keys.EGO_SPEED]
        previous_lane = tensordict.get(keys.EGO_LANE, lane)
        previous_speed = tensordict.get(keys.EGO_SPEED, speed)
        lane_change = lane != previous_lane
        # steps since the previous lane change, counted up to this step: 1 means back-to-back changes
        cap = self.max_steps_since_lane_change
        previous_count = tensordict.get(keys.STEPS_SINCE_LANE_CHANGE, torch.full_like(lane, cap))
        previous_change = tensordict.get(keys.LANE_CHANGE, torch.zeros_like(lane_change))
        count = torch.where(previous_change, torch.ones_like(lane), previous_count + 1).clamp_max(
            cap
        )
        features[keys.TIME_TO_COLLISION_REAR] = torch.where(
            lane_change,
            features.pop(_REAR_ANY_STEP),
            torch.full_like(speed, self.ttc_horizon),
        )
        features[keys.LANE_CHANGE] = lane_change
        features[keys.SPEED_CHANGE] = (speed - previous_speed).abs()
        features[keys.STEPS_SINCE_LANE_CHANGE] = count
        self._write(next_tensordict, features)
        return next_tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        features = self.observation_features(tensordict_reset.get(self.in_keys[0]))
        features.pop(_REAR_ANY_STEP)
        speed = features[keys.EGO_SPEED]
        features[keys.TIME_TO_COLLISION_REAR] = torch.full_like(speed, self.ttc_horizon)
        features[keys.SPEED_CHANGE] = torch.zeros_like(speed)
        fresh_count = torch.full_like(features[keys.EGO_LANE], self.max_steps_since_lane_change)
        features[keys.STEPS_SINCE_LANE_CHANGE] = keep_where_not_reset(
            keys.STEPS_SINCE_LANE_CHANGE, fresh_count, tensordict, tensordict_reset
        )
        features[keys.LANE_CHANGE] = keep_where_not_reset(
            keys.LANE_CHANGE,
            torch.zeros_like(features[keys.LANE_BOUNDARY_VIOLATION]),
            tensordict,
            tensordict_reset,
        )
        self._write(tensordict_reset, features)
        return tensordict_reset

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        # Offline use (``transform(tensordict)``): the features of the observation alone.
        features = self.observation_features(next_tensordict.get(self.in_keys[0]))
        features.pop(_REAR_ANY_STEP)
        self._write(next_tensordict, features)
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch = observation_spec.shape
        device = observation_spec.device
        shape = (*batch, 1)
        for key in SAFETY_FEATURE_KEYS:
            if key in (keys.LANE_BOUNDARY_VIOLATION, keys.LANE_CHANGE):
                spec = Categorical(2, shape=shape, dtype=torch.bool, device=device)
            elif key == keys.EGO_LANE:
                spec = Bounded(
                    0, self.lanes_count - 1, shape=shape, dtype=torch.int64, device=device
                )
            elif key == keys.STEPS_SINCE_LANE_CHANGE:
                spec = Bounded(
                    0,
                    self.max_steps_since_lane_change,
                    shape=shape,
                    dtype=torch.int64,
                    device=device,
                )
            else:
                spec = Unbounded(shape=shape, dtype=torch.float32, device=device)
            observation_spec[key] = spec
        return observation_spec
