"""Every TensorDict key SafeLane's transforms read or write: the one place each is spelled.

Each entry is ``(*batch, 1)`` unless said otherwise. The training logs, the evaluation and the
reports name episode metrics through :mod:`safelane.metrics`, which maps these keys to metric names.
"""

from __future__ import annotations

# -- the env ---------------------------------------------------------------------------------------
OBSERVATION = (
    "observation"  # highway-env's Kinematics rows, physical units, (*batch, vehicles, features)
)
ACTION = "action"  # the agent's action: one-hot (*batch, actions) or an index (*batch[, 1])
NEXT = "next"  # a transition's step (TorchRL): the observation, features and reward it leads to
DONE = "done"  # the episode ended at this step (TorchRL)
TIME = "time"  # the name of a trajectory's time dimension (TorchRL's rollouts)
REWARD = "reward"  # the env's reward; AdaptiveSafetyReward replaces it by SafeLane's

# -- highway-env's info dict (HighwayInfoReader) -------------------------------------------------
CRASHED = "crashed"
SPEED = "speed"
ON_ROAD = "on_road"
INFO_KEYS = (CRASHED, SPEED, ON_ROAD)

# -- SafetyFeatures --------------------------------------------------------------------------------
EGO_SPEED = "ego_speed"
EGO_LANE = "ego_lane"
GAP_FRONT = "gap_front"
CLOSING_SPEED_FRONT = "closing_speed_front"
TIME_TO_COLLISION = "time_to_collision"
TIME_TO_COLLISION_REAR = "time_to_collision_rear"
TIME_HEADWAY = "time_headway"
TRAFFIC_DENSITY = "traffic_density"
DISTANCE_TO_ROAD_EDGE = "distance_to_road_edge"
LANE_BOUNDARY_VIOLATION = "lane_boundary_violation"
OFF_ROAD_REQUEST = "off_road_request"
LANE_CHANGE = "lane_change"
SPEED_CHANGE = "speed_change"
STEPS_SINCE_LANE_CHANGE = "steps_since_lane_change"
SAFETY_FEATURE_KEYS = (
    EGO_SPEED,
    EGO_LANE,
    GAP_FRONT,
    CLOSING_SPEED_FRONT,
    TIME_TO_COLLISION,
    TIME_TO_COLLISION_REAR,
    TIME_HEADWAY,
    TRAFFIC_DENSITY,
    DISTANCE_TO_ROAD_EDGE,
    LANE_BOUNDARY_VIOLATION,
    OFF_ROAD_REQUEST,
    LANE_CHANGE,
    SPEED_CHANGE,
    STEPS_SINCE_LANE_CHANGE,
)

# -- AdaptiveSafetyReward --------------------------------------------------------------------------
ENV_REWARD = "env_reward"  # highway-env's own reward, kept beside SafeLane's
REWARD_PROGRESS = "reward_progress"
REWARD_SAFETY = "reward_safety"
REWARD_COMFORT = "reward_comfort"
REWARD_EFFICIENCY = "reward_efficiency"
REWARD_TERM_KEYS = (REWARD_PROGRESS, REWARD_SAFETY, REWARD_COMFORT, REWARD_EFFICIENCY)
TTC_THRESHOLD = "ttc_threshold"  # the thresholds in force this step (s)
HEADWAY_THRESHOLD = "headway_threshold"
THRESHOLD_KEYS = (TTC_THRESHOLD, HEADWAY_THRESHOLD)


# -- EpisodeStatistics -----------------------------------------------------------------------------
def episode_sum(key: str) -> str:
    """The sum of ``key`` over the episode so far (``episode_reward`` is the shaped return)."""
    return f"episode_{key}"


EPISODE_LENGTH = "episode_length"  # steps
EPISODE_DISTANCE = "episode_distance"  # metres driven
EPISODE_MIN_TTC = "episode_min_ttc"  # smallest time-to-collision seen (s)


def episode_ttc_below(seconds: float) -> str:
    """Steps of the episode so far whose time-to-collision is below ``seconds``."""
    return f"episode_ttc_below_{seconds:g}s"


def episode_headway_below(seconds: float) -> str:
    """Steps of the episode so far whose time headway is below ``seconds``."""
    return f"episode_headway_below_{seconds:g}s"


# -- SafetyShield ----------------------------------------------------------------------------------
ACTION_MASK = "action_mask"  # (*batch, num_actions), True = allowed
