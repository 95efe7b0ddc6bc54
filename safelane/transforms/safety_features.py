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
from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import Transform

from safelane.transforms import keys
from safelane.transforms._common import check_number, keep_where_not_reset
from safelane.transforms.actions import LANE_LEFT, LANE_RIGHT
from safelane.transforms.keys import SAFETY_FEATURE_KEYS

# highway-env geometry (StraightLane.DEFAULT_WIDTH, Vehicle.LENGTH, Vehicle.WIDTH)
LANE_WIDTH = 4.0
VEHICLE_LENGTH = 5.0
VEHICLE_WIDTH = 2.0
#: highway-env's lane controller: lateral speed command = -lateral error / TAU_LATERAL (s)
LATERAL_LOOKAHEAD = 0.6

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

    A gap of zero or less (the bodies touch or overlap) is a TTC of 0, whatever the speeds; a
    zero or negative closing speed means a positive gap is not shrinking: the TTC is the horizon.
    """
    closing = closing_speed > 0
    ttc = gap.clamp_min(0) / torch.where(closing, closing_speed, torch.ones_like(closing_speed))
    ttc = torch.where(closing, ttc, torch.full_like(gap, horizon))
    return torch.where(gap <= 0, torch.zeros_like(gap), ttc).clamp(0, horizon)


def time_headway(gap: torch.Tensor, speed: torch.Tensor, horizon: float) -> torch.Tensor:
    """Seconds the ego needs to cover the gap to its leader at its own speed, capped at ``horizon``.

    A gap of zero or less is a headway of 0; a positive gap at standstill is the horizon.
    """
    moving = speed > 0
    headway = gap.clamp_min(0) / torch.where(moving, speed, torch.ones_like(speed))
    headway = torch.where(moving, headway, torch.full_like(gap, horizon))
    return torch.where(gap <= 0, torch.zeros_like(gap), headway).clamp(0, horizon)


class Scene(NamedTuple):
    """One Kinematics observation read once, the same way for every transform that reads it
    (:func:`read_scene`): the ego's lateral position and speeds ``(*batch, 1)``, and the other
    vehicles' columns ``(*batch, vehicles - 1)``."""

    ego_y: torch.Tensor
    ego_vx: torch.Tensor
    ego_vy: torch.Tensor  # zeros when the observation has no vy column
    dx: torch.Tensor  # offsets along the road, relative to the ego
    dvx: torch.Tensor  # speeds along the road, relative to the ego
    y: torch.Tensor  # lateral positions on the road (the ego's plus the relative offset)
    present: torch.Tensor  # bool: a vehicle, not zero padding
    vy: torch.Tensor  # lateral speeds on the road (the ego's plus the relative); zeros without vy


#: The observation columns every reader needs.
REQUIRED_FEATURES = ("presence", "x", "y", "vx")


def feature_columns(features: Sequence[str]) -> dict[str, int]:
    """The column of each of :data:`REQUIRED_FEATURES` (and ``vy`` if present), or ``ValueError``."""
    features = list(features)
    missing = set(REQUIRED_FEATURES) - set(features)
    if missing:
        raise ValueError(f"features={features!r} lacks {sorted(missing)}")
    return {name: features.index(name) for name in (*REQUIRED_FEATURES, "vy") if name in features}


def read_scene(observation: torch.Tensor, columns: dict[str, int]) -> Scene:
    """``observation`` (physical units, ego row first; NaN and inf read as 0) as a :class:`Scene`."""
    observation = torch.nan_to_num(observation.float(), nan=0.0, posinf=0.0, neginf=0.0)
    ego, others = observation[..., 0, :], observation[..., 1:, :]

    def ego_column(name: str) -> torch.Tensor:
        return ego[..., columns[name] : columns[name] + 1]

    ego_y = ego_column("y")
    y = ego_y + others[..., columns["y"]]
    ego_vy = ego_column("vy") if "vy" in columns else torch.zeros_like(ego_y)
    return Scene(
        ego_y=ego_y,
        ego_vx=ego_column("vx"),
        ego_vy=ego_vy,
        dx=others[..., columns["x"]],
        dvx=others[..., columns["vx"]],
        y=y,
        present=others[..., columns["presence"]] > 0.5,
        vy=ego_vy + others[..., columns["vy"]] if "vy" in columns else torch.zeros_like(y),
    )


def lane_of(y: torch.Tensor, lanes_count: int, lane_width: float) -> torch.Tensor:
    """The lane whose centre is nearest to lateral position ``y`` (an index, clamped to the road)."""
    return torch.round(y / lane_width).clamp(0, lanes_count - 1).long()


def lanes_overlapped(
    low: torch.Tensor,
    high: torch.Tensor,
    lanes_count: int,
    lane_width: float,
    vehicle_width: float,
) -> torch.Tensor:
    """Which lanes a vehicle's body overlaps while its centre's lateral position spans [low, high].

    Lane ``k``'s centre is at ``y = k * lane_width`` (highway-env's straight road). The body of a
    vehicle ``vehicle_width`` wide overlaps lane ``k`` when its centre is within
    ``lane_width / 2 + vehicle_width / 2`` of the lane centre; with highway-env's 2 m wide
    vehicles this is the 1 m margin ``Road.neighbour_vehicles`` uses (``on_lane(margin=1)``).
    Returns a bool tensor shaped ``(*low.shape, lanes_count)``.
    """
    centres = torch.arange(lanes_count, dtype=low.dtype, device=low.device) * lane_width
    reach = lane_width / 2 + vehicle_width / 2
    return (low.unsqueeze(-1) - reach <= centres) & (centres <= high.unsqueeze(-1) + reach)


def lane_leaders(
    dx: torch.Tensor,
    dvx: torch.Tensor,
    in_lane: torch.Tensor,
    ahead: bool,
    vehicle_length: float,
    perception_range: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Gap (bumper to bumper), closing speed and presence of the nearest vehicle ahead of or
    behind the ego in each lane, shaped ``(*batch, lanes)``.

    ``dx`` and ``dvx`` are the other vehicles' offsets and speeds relative to the ego, shaped
    ``(*batch, vehicles)``; ``in_lane`` (``(*batch, vehicles, lanes)``) marks the vehicles to
    consider in each lane. Ahead means not wholly behind the ego (``dx > -vehicle_length``): in
    front of it (``dx >= 0``, as highway-env's ``Road.neighbour_vehicles`` finds the leader) or
    alongside it; behind means ``dx < 0``. The gap is 0 when the bodies overlap along the road.
    Closing speed is positive when the gap is shrinking. In a lane without such a vehicle, the gap
    is ``perception_range``, the closing speed 0 and ``found`` False.
    """
    side = dx > -vehicle_length if ahead else dx < 0
    candidate = in_lane & side.unsqueeze(-1)
    distance = torch.where(candidate, dx.abs().unsqueeze(-1), float("inf"))
    nearest_distance, nearest = distance.min(dim=-2)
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


def most_urgent(
    gap: torch.Tensor, closing: torch.Tensor, found: torch.Tensor, horizon: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Of the per-lane neighbours of :func:`lane_leaders`, the one with the smallest
    time-to-collision (the nearer on a tie): its gap, closing speed and TTC, and whether any lane
    has a neighbour, each ``(*batch, 1)``."""
    ttc = time_to_collision(gap, closing, horizon)
    ttc = torch.where(found, ttc, torch.full_like(ttc, horizon))
    smallest = ttc.min(dim=-1, keepdim=True).values
    lane = torch.where(ttc == smallest, gap, torch.full_like(gap, float("inf"))).argmin(
        dim=-1, keepdim=True
    )
    return gap.gather(-1, lane), closing.gather(-1, lane), smallest, found.any(-1, keepdim=True)


def action_index(action: torch.Tensor, batch_shape: torch.Size) -> torch.Tensor:
    """The action as an index shaped ``(*batch, 1)``, from a one-hot ``(*batch, actions)``
    action or an index shaped ``(*batch,)`` or ``(*batch, 1)``."""
    if action.ndim > len(batch_shape) and action.shape[-1] > 1:
        return action.argmax(-1, keepdim=True)
    return action.reshape(*batch_shape, 1).long()


#: The rear TTC of every step, before it is kept only for steps with a lane change (internal).
_REAR_ANY_STEP = "_time_to_collision_rear"
#: What a step needs from the previous one (the root of a transition).
_STATE_KEYS = (keys.EGO_LANE, keys.EGO_SPEED, keys.LANE_CHANGE, keys.STEPS_SINCE_LANE_CHANGE)


class SafetyFeatures(Transform):
    """Writes the ego's safety features, computed from the Kinematics observation, into the TensorDict.

    Keys written (each shaped ``(*batch, 1)``, declared in the observation spec):

    - ``ego_speed``: forward speed (m/s); ``ego_lane``: the lane whose centre is nearest the ego;
    - ``gap_front`` (m, bumper to bumper, 0 when the bodies overlap), ``closing_speed_front``
      (m/s, > 0 when closing) and ``time_to_collision`` (s; 0 when the gap is 0) of the most
      urgent leader, the leader (see below) with the smallest time-to-collision;
    - ``time_to_collision_rear``: the smallest time-to-collision with a follower, on a step with a
      lane change (the horizon on other steps) (s);
    - ``time_headway``: gap to the nearest leader over the ego's speed (s; 0 when the gap is 0);
    - ``traffic_density``: vehicles within ``density_radius`` metres along the road, per km and lane;
    - ``distance_to_road_edge`` (m, from the vehicle's side; negative when over the edge) and
      ``lane_boundary_violation`` (the vehicle body crosses a road edge; with highway-env's
      discrete actions the ego's side stays >= 1 m from the edge unless a collision's impact
      pushes it, so this is False on every step without a collision);
    - ``off_road_request``: this step's action asked for a lane change past a road edge (left in the
      left-most lane 0, right in the right-most lane), ``ego_lane`` being the lane when the action
      was chosen; highway-env ignores such a request (the ego keeps its lane). False when the
      TensorDict holds no action;
    - ``lane_change``: the ego's lane index changed this step; ``speed_change``: absolute change of
      the ego's speed this step (m/s);
    - ``steps_since_lane_change``: steps between the previous lane change and this step (per-env
      state kept in the TensorDict like :class:`~torchrl.envs.transforms.StepCounter`; capped at
      ``max_steps_since_lane_change``, the value it takes on reset).

    Leaders and followers. A vehicle counts for every lane its body overlaps (its centre within
    ``lane_width / 2 + vehicle_width / 2`` of the lane centre, as highway-env's
    ``Road.neighbour_vehicles`` counts it: :func:`lanes_overlapped`), so a car straddling two lanes
    counts for both. The lanes that matter to the ego are the lanes its body overlaps from its
    lateral position now to where its lateral speed ``vy`` takes it in ``lateral_lookahead``
    seconds: keeping a lane, that lane; while changing lanes, its current and its target lane.
    The default 0.6 s is the time constant of highway-env's lane controller (its lateral speed
    command is the lateral error over 0.6 s). A lane change requested less than about 0.2 s before
    the observation may not show in it yet (the ego has no lateral speed yet); at highway-env's
    1 decision/s the ego straddles both lanes by the next observation. Each lane that matters has a leader,
    the nearest vehicle in it not wholly behind the ego (in front, ``dx >= 0``, as highway-env's
    leader, or alongside, ``-vehicle_length < dx < 0``, at a gap of 0), and a follower, the nearest
    behind (``dx < 0``); see :func:`lane_leaders` and :func:`most_urgent`.

    Outside an env, ``transform(tensordict)`` computes, for a TensorDict without ``"next"``, the
    features of its observation alone (all but ``time_to_collision_rear``, ``off_road_request``,
    ``lane_change``, ``speed_change`` and ``steps_since_lane_change``, which need the previous
    step); for a transition (root at time t, ``"next"`` at t+1, as a replay buffer stores it) it
    writes every feature of the step under ``"next"``, as the env does, from the root's action and
    previous-step features (``ego_lane``, ``ego_speed``, ``lane_change``,
    ``steps_since_lane_change``); without them it refuses (``ValueError``). Observations must be in
    physical units (not yet normalised).

    Args:
        lanes_count: number of lanes of the road (for the road edges and the density).
        in_key: the raw Kinematics observation, physical units (see :data:`KINEMATICS_OBSERVATION`).
        features: the observation's feature names, in order; must include presence, x, y, vx
            (``vy``, if present, tells where a lane change is heading).
        perception_range: gap reported when there is no vehicle (m).
        ttc_horizon, headway_horizon: caps of the time features (s).
        density_radius: half-length of the road window over which density is counted (m).
        lane_width, vehicle_length, vehicle_width: highway-env's geometry.
        lateral_lookahead: how far ahead (s) the ego's lateral speed is followed to find the lane it
            is moving into (0: only the lanes its body overlaps now).
        max_steps_since_lane_change: cap of the lane-change counter (its value after a reset).
        action_key: where the step's action is (one-hot or index); None: no ``off_road_request``.
        left_action, right_action: the indices of highway-env's ``LANE_LEFT`` and ``LANE_RIGHT``
            (0 and 2 in both its lateral (3) and meta (5) action sets).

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

        A car 10 m ahead (centre to centre), 2.5 m to the side, closing at 10 m/s: its body
        overlaps the ego's lane, so it is the leader (TTC = (10 - 5) / 10 s):

        >>> observation = torch.tensor([[1.0, 100.0, 4.0, 25.0, 0.0], [1.0, 10.0, 2.5, -10.0, 0.0]])
        >>> from tensordict import TensorDict
        >>> SafetyFeatures(lanes_count=3)(TensorDict(observation=observation))["time_to_collision"]
        tensor([0.5000])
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
        lateral_lookahead: float = LATERAL_LOOKAHEAD,
        max_steps_since_lane_change: int = 1000,
        action_key: str | None = keys.ACTION,
        left_action: int = LANE_LEFT,
        right_action: int = LANE_RIGHT,
    ):
        columns = feature_columns(features)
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
        check_number("lateral_lookahead", lateral_lookahead, lambda v: v >= 0, ">= 0 (seconds)")
        for name, value in [("left_action", left_action), ("right_action", right_action)]:
            check_number(name, value, lambda v: v >= 0 and v == int(v), "an integer >= 0")
        if left_action == right_action:
            raise ValueError(
                f"left_action={left_action!r} is out of range: must differ from right_action"
            )
        super().__init__(in_keys=[in_key], out_keys=list(SAFETY_FEATURE_KEYS))
        self.columns = columns
        self.lanes_count = int(lanes_count)
        self.perception_range = float(perception_range)
        self.ttc_horizon = float(ttc_horizon)
        self.headway_horizon = float(headway_horizon)
        self.density_radius = float(density_radius)
        self.lane_width = float(lane_width)
        self.vehicle_length = float(vehicle_length)
        self.vehicle_width = float(vehicle_width)
        self.lateral_lookahead = float(lateral_lookahead)
        self.max_steps_since_lane_change = int(max_steps_since_lane_change)
        self.action_key = action_key
        self.left_action, self.right_action = int(left_action), int(right_action)

    # -- the features of one observation ---------------------------------------------------------
    def lanes_that_matter(self, scene: Scene) -> torch.Tensor:
        """Which other vehicles count in which lane that matters to the ego (see the class
        docstring), ``(*batch, vehicles - 1, lanes_count)``."""
        heading_to = scene.ego_y + scene.ego_vy * self.lateral_lookahead
        geometry = (self.lanes_count, self.lane_width, self.vehicle_width)
        ego_lanes = lanes_overlapped(
            torch.minimum(scene.ego_y, heading_to),
            torch.maximum(scene.ego_y, heading_to),
            *geometry,
        )
        others_lanes = lanes_overlapped(scene.y, scene.y, *geometry)
        return others_lanes & ego_lanes & scene.present.unsqueeze(-1)

    def observation_features(self, observation: torch.Tensor) -> dict[str, torch.Tensor]:
        """Features that depend on one observation only (no previous step)."""
        scene = read_scene(observation, self.columns)
        in_lane = self.lanes_that_matter(scene)
        ego_speed, ego_y, dx, present = scene.ego_vx, scene.ego_y, scene.dx, scene.present

        def neighbours(ahead: bool):
            return lane_leaders(
                dx, scene.dvx, in_lane, ahead, self.vehicle_length, self.perception_range
            )

        leader_gaps, leader_closing, leaders = neighbours(ahead=True)
        gap_front, closing_front, ttc_front, _ = most_urgent(
            leader_gaps, leader_closing, leaders, self.ttc_horizon
        )
        _, _, ttc_rear, _ = most_urgent(*neighbours(ahead=False), self.ttc_horizon)
        # tailgating: the headway to the nearest of the leaders
        nearest_gap = torch.where(leaders, leader_gaps, float("inf")).min(-1, keepdim=True).values
        headway = time_headway(
            nearest_gap.clamp_max(self.perception_range), ego_speed, self.headway_horizon
        )
        headway = torch.where(
            leaders.any(-1, keepdim=True), headway, torch.full_like(headway, self.headway_horizon)
        )

        near = present & (dx.abs() <= self.density_radius)
        window_km = 2 * self.density_radius / 1000.0
        density = near.sum(-1, keepdim=True).float() / (window_km * self.lanes_count)

        half_lane = self.lane_width / 2
        to_left_edge = ego_y + half_lane
        to_right_edge = (self.lanes_count - 1) * self.lane_width + half_lane - ego_y
        to_edge = torch.minimum(to_left_edge, to_right_edge) - self.vehicle_width / 2
        lane = lane_of(ego_y, self.lanes_count, self.lane_width)
        return {
            keys.EGO_SPEED: ego_speed,
            keys.EGO_LANE: lane,
            keys.GAP_FRONT: gap_front,
            keys.CLOSING_SPEED_FRONT: closing_front,
            keys.TIME_TO_COLLISION: ttc_front,
            _REAR_ANY_STEP: ttc_rear,
            keys.TIME_HEADWAY: headway,
            keys.TRAFFIC_DENSITY: density,
            keys.DISTANCE_TO_ROAD_EDGE: to_edge,
            keys.LANE_BOUNDARY_VIOLATION: to_edge < 0,
        }

    def off_road_request(self, tensordict: TensorDictBase, lane: torch.Tensor) -> torch.Tensor:
        """Whether ``tensordict``'s action asks for a lane change past a road edge from ``lane``
        (the ego's lane when it chose the action), shaped like ``lane``."""
        action = None if self.action_key is None else tensordict.get(self.action_key, None)
        if action is None:
            return torch.zeros_like(lane, dtype=torch.bool)
        index = action_index(action, lane.shape[:-1]).to(lane.device)
        towards_left = (index == self.left_action) & (lane == 0)
        towards_right = (index == self.right_action) & (lane == self.lanes_count - 1)
        return towards_left | towards_right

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
        features[keys.OFF_ROAD_REQUEST] = self.off_road_request(tensordict, previous_lane)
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
        features[keys.OFF_ROAD_REQUEST] = torch.zeros_like(features[keys.LANE_BOUNDARY_VIOLATION])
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
        # One observation alone: the features that need no previous step.
        features = self.observation_features(next_tensordict.get(self.in_keys[0]))
        features.pop(_REAR_ANY_STEP)
        self._write(next_tensordict, features)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``transform(tensordict)`` outside an env: one observation, or a transition (see above)."""
        next_tensordict = tensordict.get(keys.NEXT, None)
        if next_tensordict is None:
            return self._call(tensordict)
        missing = [key for key in _STATE_KEYS if tensordict.get(key, None) is None]
        if missing:
            raise ValueError(
                f"SafetyFeatures: the transition's root lacks {missing}: a step's lane change, "
                "speed change and lane-change counter need the previous step's features "
                "(collect the data through an env with SafetyFeatures, or transform the "
                "observations alone, without 'next')"
            )
        self._step(tensordict, next_tensordict)
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch = observation_spec.shape
        device = observation_spec.device
        shape = (*batch, 1)
        for key in SAFETY_FEATURE_KEYS:
            if key in (keys.LANE_BOUNDARY_VIOLATION, keys.OFF_ROAD_REQUEST, keys.LANE_CHANGE):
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
