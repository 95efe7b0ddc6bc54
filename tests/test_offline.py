"""The transforms outside an env: ``transform(td)`` and replay buffers' ``append_transform``."""

import pytest
import torch
from conftest import features_td, kinematics
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import Compose, GymWrapper, TransformedEnv

from safelane.env import make_env, make_reward
from safelane.sim import make_highway
from safelane.transforms import (
    KINEMATICS_OBSERVATION,
    REWARD_TERM_KEYS,
    SAFETY_FEATURE_KEYS,
    AdaptiveSafetyReward,
    EpisodeStatistics,
    HighwayInfoReader,
    SafetyFeatures,
)
from safelane.transforms.keys import THRESHOLD_KEYS

STEPS = 40  # with random lateral actions several episodes end (crashes) and restart


def replaying(actions):
    """A policy that plays ``actions`` in order (to drive a second env the same way)."""
    steps = iter(actions)

    def policy(td):
        return td.set("action", next(steps))

    return policy


def rollouts(compose_config, *reward_names):
    """The same random-action rollout of SafeLane's env, once per reward preset."""
    out = {}
    actions = None
    for name in reward_names:
        # a held speed (no IDM braking) ends episodes in crashes: several episodes in STEPS steps
        cfg = compose_config("env=highway_fast", f"reward={name}", "env.longitudinal=fixed")
        env = make_env(cfg.env, cfg.reward, cfg.metrics, seed=0)
        torch.manual_seed(0)
        policy = None if actions is None else replaying(actions)
        out[name] = env.rollout(STEPS, policy, break_when_any_done=False)
        actions = out[name]["action"]
        env.close()
    return out


def test_a_replay_buffer_rescored_with_another_preset_matches_that_preset_live(compose_config):
    runs = rollouts(compose_config, "adaptive", "static")
    adaptive, static = runs["adaptive"], runs["static"]
    assert adaptive["next", "done"].sum() >= 2, "the rollout spans several episodes"
    rb = ReplayBuffer(storage=LazyTensorStorage(STEPS))
    rb.extend(adaptive)
    every = torch.arange(len(rb))  # a copy (rb[:] is TorchRL's storage itself)
    stored = rb[every]
    rb.append_transform(make_reward(compose_config("reward=static").reward))
    rescored = rb[every]
    for key in ("reward", *REWARD_TERM_KEYS, *THRESHOLD_KEYS):
        torch.testing.assert_close(rescored["next", key], static["next", key], rtol=0, atol=0)
    assert not torch.equal(stored["next", "reward"], rescored["next", "reward"])
    # highway-env's own reward stays as stored; it is the same in both runs
    torch.testing.assert_close(rescored["next", "env_reward"], stored["next", "env_reward"])
    torch.testing.assert_close(rescored["next", "env_reward"], static["next", "env_reward"])
    assert not torch.equal(rescored["next", "env_reward"], rescored["next", "reward"])
    # a sample is re-scored the same way; the stored data stay as they were
    sample, info = rb.sample(8, return_info=True)
    torch.testing.assert_close(sample["next", "reward"], static["next", "reward"][info["index"]])
    torch.testing.assert_close(rb.storage[every]["next", "reward"], adaptive["next", "reward"])

    # the episode statistics of the re-scored trajectory are those of the static run
    cfg = compose_config("env=highway_fast")
    statistics = EpisodeStatistics(
        ttc_thresholds=list(cfg.metrics.ttc_thresholds),
        headway_thresholds=list(cfg.metrics.headway_thresholds),
        step_duration=1.0 / cfg.env.policy_frequency,
    )
    trajectory = statistics(rescored.refine_names("time"))
    for key in statistics.out_keys:
        torch.testing.assert_close(trajectory["next", key], static["next", key], rtol=0, atol=0)
        torch.testing.assert_close(trajectory[key], static[key], rtol=0, atol=0)


def raw_env(lanes=3):
    config = {
        "observation": KINEMATICS_OBSERVATION,
        "lanes_count": lanes,
        "action": {"type": "DiscreteMetaAction", "longitudinal": False, "lateral": True},
    }
    base = GymWrapper(make_highway("highway-fast-v0", config=config, fast_sim=True))
    return TransformedEnv(
        base.set_info_dict_reader(HighwayInfoReader()), Compose(SafetyFeatures(lanes_count=lanes))
    )


def test_safety_features_of_stored_transitions_match_the_live_ones():
    env = raw_env()
    env.set_seed(1)
    torch.manual_seed(1)
    live = env.rollout(STEPS, break_when_any_done=False)
    env.close()
    assert live["next", "lane_change"].any() and live["next", "off_road_request"].any()
    stored = live.clone()
    stored["next"] = stored["next"].exclude(*SAFETY_FEATURE_KEYS)
    rb = ReplayBuffer(storage=LazyTensorStorage(STEPS))
    rb.extend(stored)
    rb.append_transform(SafetyFeatures(lanes_count=3))
    computed = rb[torch.arange(len(rb))]
    for key in SAFETY_FEATURE_KEYS:
        torch.testing.assert_close(computed["next", key], live["next", key], rtol=0, atol=0)
    # without the previous step's state, the step's features cannot be computed
    with pytest.raises(ValueError, match="lacks .*steps_since_lane_change.*previous step"):
        SafetyFeatures(lanes_count=3)(stored.exclude("steps_since_lane_change"))


def test_each_transform_can_be_called_on_a_tensordict():
    observation = kinematics(ego=(0.0, 4.0, 25.0), others=[(30.0, 0.0, -5.0)])
    features = SafetyFeatures(lanes_count=3)(TensorDict(observation=observation))
    assert features["time_to_collision"].item() == pytest.approx(5.0)
    assert features.get("lane_change", None) is None  # needs the previous step
    scored = AdaptiveSafetyReward()(features_td(reward=0.3, time_to_collision=1.0))
    assert scored["env_reward"].item() == pytest.approx(0.3)
    assert scored["reward"].item() == pytest.approx(sum(scored[k] for k in REWARD_TERM_KEYS))
    again = AdaptiveSafetyReward(ttc_weight=0.0)(scored.clone())
    assert again["env_reward"].item() == pytest.approx(0.3)  # not the first shaped reward
    assert again["reward"].item() > scored["reward"].item()
    statistics = EpisodeStatistics(ttc_thresholds=[2.0], headway_thresholds=[], step_duration=1.0)
    with pytest.raises(ValueError, match="needs a trajectory"):
        statistics(TensorDict(next=features_td()))
