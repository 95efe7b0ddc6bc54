"""SafeLane's TorchRL transforms: safety features, the adaptive reward, the network's observation.

A standalone library: it imports only torch, tensordict, torchrl and numpy (a test checks this),
each transform checks its own arguments (``ValueError``), and :mod:`safelane.transforms.keys` spells
every TensorDict key they read or write.

Append them to any TorchRL env built over highway-env (observation config
:data:`KINEMATICS_OBSERVATION`), in this order::

    env = env.set_info_dict_reader(HighwayInfoReader())  # on the GymWrapper/GymEnv
    env = TransformedEnv(env, Compose(
        SafetyFeatures(lanes_count=3), AdaptiveSafetyReward(), NormalizeKinematics()))
"""

from safelane.transforms import keys
from safelane.transforms.episode import EpisodeStatistics
from safelane.transforms.info import HighwayInfoReader
from safelane.transforms.keys import REWARD_TERM_KEYS, SAFETY_FEATURE_KEYS
from safelane.transforms.observation import NormalizeKinematics
from safelane.transforms.reward import AdaptiveSafetyReward, shortfall
from safelane.transforms.safety_features import (
    KINEMATICS_FEATURES,
    KINEMATICS_OBSERVATION,
    SafetyFeatures,
    time_headway,
    time_to_collision,
)
from safelane.transforms.shield import PartialResetActionMask, SafetyShield

__all__ = [
    "AdaptiveSafetyReward",
    "EpisodeStatistics",
    "HighwayInfoReader",
    "KINEMATICS_FEATURES",
    "KINEMATICS_OBSERVATION",
    "NormalizeKinematics",
    "PartialResetActionMask",
    "REWARD_TERM_KEYS",
    "SAFETY_FEATURE_KEYS",
    "SafetyFeatures",
    "SafetyShield",
    "shortfall",
    "time_headway",
    "time_to_collision",
    "keys",
]
