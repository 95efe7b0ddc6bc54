"""AdaptiveSafetyReward on hand-built features: the shape of each penalty, and each variant."""

import pytest
import torch
from conftest import features_td

from safelane.env import make_env, make_reward
from safelane.transforms import REWARD_TERM_KEYS, AdaptiveSafetyReward, SafetyFeatures
from safelane.transforms.actions import LANE_LEFT, LANE_RIGHT


def reward_of(transform, **features):
    td = transform._call(features_td(**features))
    return td


def adaptive(compose_config, name="adaptive"):
    return make_reward(compose_config(f"reward={name}").reward)


def test_reward_is_the_sum_of_its_terms_and_env_reward_is_kept(compose_config):
    td = reward_of(
        adaptive(compose_config),
        reward=0.7,
        time_to_collision=1.0,
        time_headway=0.5,
        lane_change=True,
        steps_since_lane_change=2,
        speed_change=2.0,
        traffic_density=20.0,
    )
    assert td["env_reward"].item() == pytest.approx(0.7)
    total = sum(td[key] for key in REWARD_TERM_KEYS)
    assert td["reward"].item() == pytest.approx(total.item())
    assert all(td[key].item() != 0 for key in REWARD_TERM_KEYS)


def test_safety_penalty_grows_as_gap_shrinks(compose_config):
    transform = adaptive(compose_config)
    speed = 25.0
    gaps = [40.0, 25.0, 15.0, 8.0, 3.0, 0.0]
    # closing at 10 m/s: TTC = gap / 10, headway = gap / 25
    safety = [
        reward_of(
            transform,
            time_to_collision=min(g / 10, 10),
            time_headway=g / speed,
            traffic_density=10.0,
        )["reward_safety"].item()
        for g in gaps
    ]
    assert safety[0] == 0.0  # far enough: no penalty
    assert all(b < a for a, b in zip(safety[1:], safety[2:], strict=False)), safety


def test_safety_penalty_grows_with_density(compose_config):
    transform = adaptive(compose_config)
    safety = [
        reward_of(transform, time_to_collision=1.5, time_headway=0.8, traffic_density=d)[
            "reward_safety"
        ].item()
        for d in (0.0, 10.0, 20.0, 40.0)
    ]
    assert all(b < a for a, b in zip(safety, safety[1:], strict=False)), safety


def test_collision_costs_the_collision_penalty(compose_config):
    transform = adaptive(compose_config)
    td = reward_of(transform, crashed=True)
    assert td["reward_safety"].item() == pytest.approx(-transform.collision_penalty)


def test_back_to_back_lane_change_costs_more_than_after_a_long_gap(compose_config):
    transform = adaptive(compose_config)
    comfort = {
        since: reward_of(transform, lane_change=True, steps_since_lane_change=since)[
            "reward_comfort"
        ].item()
        for since in (1, 3, 6, 50)
    }
    assert comfort[1] < comfort[3] < comfort[6] == comfort[50] < 0
    assert comfort[1] == pytest.approx(-0.1 * (1 + 2.0))  # lane_change_weight x (1 + repeat weight)
    assert reward_of(transform, lane_change=False)["reward_comfort"].item() == 0.0


def test_cut_in_penalised_only_on_lane_change(compose_config):
    transform = adaptive(compose_config)
    cut_in = reward_of(transform, lane_change=True, time_to_collision_rear=0.5)
    no_change = reward_of(transform, lane_change=False, time_to_collision_rear=0.5)
    assert cut_in["reward_safety"].item() < 0
    assert no_change["reward_safety"].item() == 0.0


def test_adaptive_thresholds_follow_density_and_speed_fixed_do_not(compose_config):
    adaptive_reward = adaptive(compose_config)
    fixed = adaptive(compose_config, "fixed_thresholds")
    calm = dict(traffic_density=0.0, ego_speed=20.0)
    dense = dict(traffic_density=30.0, ego_speed=20.0)
    fast = dict(traffic_density=0.0, ego_speed=30.0)
    a = {
        n: reward_of(adaptive_reward, **f)
        for n, f in [("calm", calm), ("dense", dense), ("fast", fast)]
    }
    assert a["dense"]["ttc_threshold"].item() > a["calm"]["ttc_threshold"].item()
    assert a["fast"]["ttc_threshold"].item() > a["calm"]["ttc_threshold"].item()
    assert a["dense"]["headway_threshold"].item() > a["calm"]["headway_threshold"].item()
    f = {n: reward_of(fixed, **v) for n, v in [("calm", calm), ("dense", dense), ("fast", fast)]}
    assert {td["ttc_threshold"].item() for td in f.values()} == {2.0}
    assert {td["headway_threshold"].item() for td in f.values()} == {1.0}
    # the same 2.5 s TTC is penalised in dense traffic only when thresholds adapt
    assert reward_of(adaptive_reward, time_to_collision=2.5, **dense)["reward_safety"].item() < 0
    assert reward_of(fixed, time_to_collision=2.5, **dense)["reward_safety"].item() == 0.0


def test_static_reward_is_a_fixed_penalty_below_a_fixed_threshold(compose_config):
    static = adaptive(compose_config, "static")
    values = {
        (ttc, d): reward_of(static, time_to_collision=ttc, traffic_density=d)[
            "reward_safety"
        ].item()
        for ttc in (0.2, 1.9, 2.1)
        for d in (0.0, 40.0)
    }
    assert values[(0.2, 0.0)] == values[(1.9, 0.0)] == values[(0.2, 40.0)] == -1.0
    assert values[(2.1, 0.0)] == values[(2.1, 40.0)] == 0.0


def test_single_objective_is_progress_and_collision_only(compose_config):
    single = adaptive(compose_config, "single_objective")
    risky = dict(time_to_collision=0.3, time_headway=0.1, lane_change=True, speed_change=5.0)
    td = reward_of(single, **risky)
    assert td["reward_safety"].item() == 0.0
    assert td["reward_comfort"].item() == 0.0
    assert td["reward_efficiency"].item() == 0.0
    assert td["reward"].item() == pytest.approx(td["reward_progress"].item())
    assert reward_of(single, crashed=True)["reward_safety"].item() == pytest.approx(-5.0)


def test_batched_rewards_match_per_env(compose_config):
    transform = adaptive(compose_config)
    batch = features_td(
        time_to_collision=[1.0, 9.0], traffic_density=[30.0, 2.0], lane_change=[True, False]
    )
    out = transform._call(batch)
    for i, (ttc, d, lc) in enumerate([(1.0, 30.0, True), (9.0, 2.0, False)]):
        single = reward_of(transform, time_to_collision=ttc, traffic_density=d, lane_change=lc)
        assert out["reward"][i].item() == pytest.approx(single["reward"].item())


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"ttc_weight": -1.0}, "ttc_weight"),
        ({"collision_penalty": -2.0}, "collision_penalty"),
        ({"ttc_threshold": 0.0}, "ttc_threshold"),
        ({"speed_range": (30.0, 20.0)}, "speed_range"),
    ],
)
def test_rejects_bad_weights(kwargs, key):
    with pytest.raises(ValueError, match=key):
        AdaptiveSafetyReward(**kwargs)


def test_reward_needs_features_first():
    # guards the documented order: SafetyFeatures writes what the reward reads
    assert set(AdaptiveSafetyReward().in_keys) - {"reward", "crashed"} <= set(
        SafetyFeatures(lanes_count=3).out_keys
    )


def test_road_edge_penalty_fires_on_a_request_past_the_edge(compose_config):
    transform = adaptive(compose_config)
    assert reward_of(transform)["reward_safety"].item() == 0.0
    request = reward_of(transform, off_road_request=True)["reward_safety"].item()
    assert request == pytest.approx(-transform.boundary_weight)  # density 0: scale 1
    dense = reward_of(transform, off_road_request=True, traffic_density=15.0)
    assert dense["reward_safety"].item() == pytest.approx(-2 * transform.boundary_weight)
    over = reward_of(transform, lane_boundary_violation=True)["reward_safety"].item()
    both = reward_of(transform, lane_boundary_violation=True, off_road_request=True)
    assert over == both["reward_safety"].item() == request  # one road-edge penalty per step
    single = adaptive(compose_config, "single_objective")
    assert reward_of(single, off_road_request=True)["reward_safety"].item() == 0.0


def test_right_lane_term_pays_for_the_lane_as_highway_env_does(compose_config):
    cfg = compose_config("reward.right_lane_weight=0.25")
    transform = make_reward(cfg.reward, lanes_count=4)
    plain = reward_of(adaptive(compose_config), ego_speed=25.0)["reward_progress"].item()
    paid = [
        reward_of(transform, ego_speed=25.0, ego_lane=lane)["reward_progress"].item()
        for lane in range(4)
    ]
    assert paid == pytest.approx([plain + 0.25 * lane / 3 for lane in range(4)])
    assert "ego_lane" in transform.in_keys
    assert "ego_lane" not in adaptive(compose_config).in_keys  # off: the lane is not read
    assert set(transform.in_keys) - {"reward", "crashed"} <= set(
        SafetyFeatures(lanes_count=4).out_keys
    )


def test_right_lane_term_needs_the_roads_lanes():
    with pytest.raises(ValueError, match="right_lane_weight=0.5 needs lanes_count"):
        AdaptiveSafetyReward(right_lane_weight=0.5)
    with pytest.raises(ValueError, match="right_lane_weight"):
        AdaptiveSafetyReward(right_lane_weight=-0.1, lanes_count=4)


def constant_action(action):
    """A policy that always takes ``action`` (here: to a road edge, reached in one step)."""
    return lambda td: td.set("action", action)


def test_right_lane_term_on_a_real_road(compose_config):
    cfg = compose_config(
        "env=highway_fast",
        "env.duration=4",
        "reward=single_objective",
        "reward.right_lane_weight=1",
    )
    lanes = cfg.env.lanes_count
    for action, end_lane in ((LANE_LEFT, 0.0), (LANE_RIGHT, 1.0)):
        env = make_env(cfg.env, cfg.reward, cfg.metrics, seed=0)
        steps = env.rollout(4, policy=constant_action(env.action_spec.encode(action)))["next"]
        env.close()
        assert not steps["crashed"].any()
        speed = ((steps["ego_speed"] - 20) / 10).clamp(0, 1)
        lane = steps["ego_lane"].float() / (lanes - 1)
        assert lane[-1].item() == end_lane
        torch.testing.assert_close(steps["reward_progress"], speed + lane)
