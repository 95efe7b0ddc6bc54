"""SafeLane's TorchRL transforms: safety features, the adaptive reward, the network's observation.

Append them to any TorchRL env built over highway-env (observation config
:data:`KINEMATICS_OBSERVATION`), in this order::

    env = env.set_info_dict_reader(HighwayInfoReader())  # on the GymWrapper/GymEnv
    env = TransformedEnv(env, Compose(
        SafetyFeatures(lanes_count=3), AdaptiveSafetyReward(), NormalizeKinematics(lanes_count=3)))
"""

from safelane.transforms.episode import EpisodeStatistics
from safelane.transforms.info import HighwayInfoReader
from safelane.transforms.observation import NormalizeKinematics
from safelane.transforms.reward import REWARD_TERM_KEYS, AdaptiveSafetyReward, shortfall
from safelane.transforms.safety_features import (
    KINEMATICS_FEATURES,
    KINEMATICS_OBSERVATION,
    SAFETY_FEATURE_KEYS,
    SafetyFeatures,
    time_headway,
    time_to_collision,
)

__all__ = [
    "AdaptiveSafetyReward",
    "EpisodeStatistics",
    "HighwayInfoReader",
    "KINEMATICS_FEATURES",
    "KINEMATICS_OBSERVATION",
    "NormalizeKinematics",
    "REWARD_TERM_KEYS",
    "SAFETY_FEATURE_KEYS",
    "SafetyFeatures",
    "shortfall",
    "time_headway",
    "time_to_collision",
]
