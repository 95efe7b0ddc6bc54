"""SafetyShield: constructed scenes, and live, no masked action is ever taken."""

import pytest
import torch
from conftest import kinematics
from tensordict import TensorDict

from safelane.transforms import SafetyShield

LEFT, KEEP, RIGHT, FASTER, SLOWER = range(5)
MIDDLE = (0.0, 4.0, 25.0)  # the ego at x 0, in the middle lane of 3 (y = 4 m), at 25 m/s


def mask(others=(), ego=MIDDLE, lanes=3, num_actions=3, **kwargs):
    shield = SafetyShield(lanes_count=lanes, num_actions=num_actions, **kwargs)
    out = shield(TensorDict(observation=kinematics(ego, others)))
    return out["action_mask"].tolist()


def test_an_empty_road_allows_every_action():
    assert mask() == [True, True, True]
    assert mask(num_actions=5) == [True] * 5


def test_no_lane_change_off_the_road():
    assert mask(ego=(0.0, 0.0, 25.0)) == [False, True, True]  # leftmost lane
    assert mask(ego=(0.0, 8.0, 25.0)) == [True, True, False]  # rightmost lane
    assert mask(ego=(0.0, 0.0, 25.0), lanes=1) == [False, True, False]


def test_a_car_alongside_in_the_target_lane_masks_the_change():
    assert mask([(2.0, -4.0, 0.0)]) == [False, True, True]  # alongside, left lane
    assert mask([(-3.0, 4.0, 0.0)]) == [True, True, False]  # overlapping from behind, right
    # a car straddling the left and middle lanes (centre 2.5 m to the left) counts for the left
    assert mask([(3.0, -2.5, 0.0)]) == [False, True, True]


def test_short_gaps_ahead_and_behind_in_the_target_lane():
    # leader 20 m ahead in the left lane, 10 m/s slower: TTC (20 - 5) / 10 = 1.5 s < 3 s
    assert mask([(20.0, -4.0, -10.0)]) == [False, True, True]
    # the same leader driving away: TTC infinite, headway 15 / 25 = 0.6 s >= 0.5 s
    assert mask([(20.0, -4.0, 5.0)]) == [True, True, True]
    # follower 15 m behind in the right lane, 5 m/s faster: TTC (15 - 5) / 5 = 2 s < 3 s
    assert mask([(-15.0, 4.0, 5.0)]) == [True, True, False]
    # the same follower slower than the ego: safe
    assert mask([(-15.0, 4.0, -5.0)]) == [True, True, True]
    # a slow follower very close behind: gap 1 m over its 20 m/s = 0.05 s headway < 0.5 s
    assert mask([(-6.0, 4.0, -5.0)]) == [True, True, False]
    # thresholds are arguments
    # (a follower 25 m behind, 5 m/s faster: TTC 4 s, headway 20 / 30 = 0.67 s)
    assert mask([(-25.0, 4.0, 5.0)]) == [True, True, True]
    assert mask([(-25.0, 4.0, 5.0)], min_rear_ttc=5.0) == [True, True, False]


def test_cars_in_the_ego_lane_do_not_mask_lane_changes_and_faster_needs_room():
    close_slow_leader = [(15.0, 0.0, -5.0)]  # TTC (15 - 5) / 5 = 2 s
    assert mask(close_slow_leader) == [True, True, True]
    assert mask(close_slow_leader, num_actions=5) == [True, True, True, False, True]
    assert mask([(60.0, 0.0, -5.0)], num_actions=5) == [True] * 5  # TTC 11 s


def test_batched_scenes_give_each_scene_its_mask():
    scenes = [
        ((0.0, 4.0, 25.0), [(2.0, -4.0, 0.0)]),
        ((0.0, 4.0, 25.0), []),
        ((0.0, 8.0, 25.0), [(-15.0, -4.0, 5.0)]),  # rightmost lane; fast follower in the middle
    ]
    batch = torch.stack([kinematics(ego, others) for ego, others in scenes]).reshape(3, 1, 10, 5)
    out = SafetyShield(lanes_count=3)(TensorDict(observation=batch, batch_size=[3, 1]))
    assert out["action_mask"].shape == (3, 1, 3)
    assert out["action_mask"][:, 0].tolist() == [
        [False, True, True],
        [True, True, True],
        [False, True, False],
    ]


def merging(dx, dy, vy, lanes=4):
    """The ego in lane 1 of ``lanes`` (y = 4 m) and one car at (dx, dy) relative, as fast as the
    ego, moving sideways at ``vy`` m/s (the observation's relative vy; the ego's own is 0)."""
    observation = kinematics((0.0, 4.0, 25.0), [(dx, dy, 0.0)])
    observation[1, 4] = vy
    return TensorDict(observation=observation)


def test_merge_lookahead_counts_a_car_moving_into_the_target_lane():
    # a car 3 m ahead in lane 3, moving left at 2.3 m/s (highway-env's lane change, heading
    # ~0.14 rad at 16 m/s): by 1 s it is over lane 2, the lane the ego's RIGHT goes to (seen
    # on the selection seeds: the ego and that car merged into lane 2 at once and collided)
    scene = merging(3.0, 7.65, -2.3)
    default = SafetyShield(lanes_count=4)(scene.clone())["action_mask"].tolist()
    ahead = SafetyShield(lanes_count=4, merge_lookahead=1.0)(scene.clone())["action_mask"].tolist()
    assert default == [True, True, True]  # its body is wholly in lane 3 now
    assert ahead == [True, True, False]
    # moving away from lane 2, or too slowly to reach it within the lookahead: not counted
    for dy, vy in ((7.65, 2.3), (7.65, -0.3)):
        shield = SafetyShield(lanes_count=4, merge_lookahead=1.0)
        assert shield(merging(3.0, dy, vy))["action_mask"].tolist() == [True, True, True]
    with pytest.raises(ValueError, match="merge_lookahead=1.0 needs the observation's vy"):
        SafetyShield(lanes_count=4, merge_lookahead=1.0, features=("presence", "x", "y", "vx"))


def test_merge_alongside_counts_a_car_level_with_the_ego_in_the_lane_beyond():
    # the ego in lane 1 and a car 1.8 m ahead in lane 3, not moving sideways yet: its MOBIL may
    # take it into lane 2 in the same step as the ego's RIGHT (seen on the selection seeds: both
    # changed into lane 2 at once and collided, the car's heading 0 when the ego decided)
    level = merging(1.8, 8.0, 0.0)
    assert SafetyShield(lanes_count=4)(level.clone())["action_mask"].tolist() == [True, True, True]
    alongside = SafetyShield(lanes_count=4, merge_alongside=8.0)
    assert alongside(level.clone())["action_mask"].tolist() == [True, True, False]
    # behind within the distance too; beyond it, or in the lane beside the ego's other side: not
    assert alongside(merging(-6.0, 8.0, 0.0))["action_mask"].tolist() == [True, True, False]
    assert alongside(merging(12.0, 8.0, 0.0))["action_mask"].tolist() == [True, True, True]
    assert alongside(merging(1.8, -4.0, 0.0))["action_mask"].tolist() == [False, True, True]


def test_merge_closing_counts_a_near_car_only_when_it_closes_too_fast():
    # the ego in lane 1 at 25 m/s going right into lane 2; a car 8.9 m ahead in lane 3 at 18.8 m/s
    # (a gap of 3.9 m closing at 6.2 m/s, TTC 0.63 s): its MOBIL may take it back into lane 2 in
    # the ego's step (seen on a selection seed: it did, a collision), beyond merge_alongside's 8 m
    slower = merging(8.9, 8.0, 0.0)
    slower["observation"][1, 3] = 18.8 - 25.0
    alongside = SafetyShield(lanes_count=4, merge_alongside=8.0)
    closing = SafetyShield(lanes_count=4, merge_alongside=8.0, merge_closing=12.0)
    assert alongside(slower.clone())["action_mask"].tolist() == [True, True, True]
    assert closing(slower.clone())["action_mask"].tolist() == [True, True, False]
    # the same car keeping pace (TTC above min_front_ttc), or beyond 12 m: not counted
    for dx, dvx in ((8.9, -1.0), (8.9, 2.0), (13.0, -6.2)):
        scene = merging(dx, 8.0, 0.0)
        scene["observation"][1, 3] = dvx
        assert closing(scene)["action_mask"].tolist() == [True, True, True], (dx, dvx)
    # behind: a faster follower closing in counts (min_rear_ttc), a slower one does not
    for dvx, expected in ((4.0, False), (-2.0, True)):
        scene = merging(-9.0, 8.0, 0.0)
        scene["observation"][1, 3] = dvx
        assert closing(scene)["action_mask"].tolist() == [True, True, expected], dvx
    # merge_closing alone (no merge_alongside) works the same
    alone = SafetyShield(lanes_count=4, merge_closing=12.0)
    assert alone(slower.clone())["action_mask"].tolist() == [True, True, False]


def test_bad_arguments_are_value_errors():
    with pytest.raises(ValueError, match="min_front_ttc=-1"):
        SafetyShield(lanes_count=3, min_front_ttc=-1)
    with pytest.raises(ValueError, match="num_actions=4"):
        SafetyShield(lanes_count=3, num_actions=4)
    with pytest.raises(ValueError, match="merge_lookahead=-1"):
        SafetyShield(lanes_count=3, merge_lookahead=-1)
    with pytest.raises(ValueError, match="merge_alongside=-1"):
        SafetyShield(lanes_count=3, merge_alongside=-1)
    with pytest.raises(ValueError, match="merge_closing=-1"):
        SafetyShield(lanes_count=3, merge_closing=-1)


@pytest.mark.parametrize("actions", ["lateral", "meta"])
def test_live_no_masked_action_is_ever_taken(compose_config, actions):
    """Dense traffic, epsilon 1 (uniform among allowed actions), the random warm-up actions of the
    env (ActionMask) and the greedy actor: every action taken is allowed by the step's mask, and
    the shield does mask actions in this traffic."""
    from safelane.trainer import make_parts

    cfg = compose_config(
        "experiment=smoke",
        "shield=ttc",
        f"env.actions={actions}",
        "env.vehicles_count=30",
        "env.vehicles_density=2.0",
        "env.duration=30",
    )
    parts = make_parts(cfg)
    env = parts.env
    try:
        rollouts = [
            env.rollout(150, parts.policy, break_when_any_done=False),  # exploration, eps 1
            env.rollout(150, break_when_any_done=False),  # the env's random actions
            env.rollout(150, parts.actor, break_when_any_done=False),  # greedy
        ]
    finally:
        env.close()
        parts.eval_env.close()
    masked = 0
    for rollout in rollouts:
        taken, allowed = rollout["action"].bool(), rollout["action_mask"]
        assert not (taken & ~allowed).any(), "a masked action was taken"
        masked += int((~allowed).sum())
    assert masked > 20, "the scenario is meant to make the shield mask actions"


def test_batched_warm_up_takes_no_masked_action(compose_config):
    """The training collector's random warm-up on 8 shielded sub-envs that end their episodes
    at different times (partial resets; without braking they crash): every action taken is allowed by its step's mask (after
    a partial reset TorchRL's own ``ActionMask`` gave the sub-envs not reset a stale mask, and the
    warm-up took masked actions: an infinite ``DQNLoss``)."""
    from safelane.trainer import make_collector, make_parts

    cfg = compose_config(
        "experiment=smoke",
        "shield=ttc",
        "env.num_envs=8",
        "env.vehicles_count=30",
        "env.vehicles_density=2.0",
        "env.longitudinal=fixed",
        "budget.total_frames=800",
        "budget.frames_per_batch=80",
        "budget.init_random_frames=800",
    )
    parts = make_parts(cfg)
    torch.manual_seed(0)
    parts.env.set_seed(0)
    collector = make_collector(parts, cfg.budget, 0)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
        parts.eval_env.close()
    data = torch.cat([batch.reshape(-1) for batch in batches])
    taken, allowed = data["action"].bool(), data["action_mask"]
    done = torch.stack([batch["next", "done"].squeeze(-1) for batch in batches])  # [batch, env, t]
    partial = (done.any(1) & ~done.all(1)).sum()
    assert partial > 10, "the scenario is meant to reset some sub-envs while others go on"
    assert int((~allowed).sum()) > 50, "the scenario is meant to make the shield mask actions"
    assert not (taken & ~allowed).any(), "a warm-up action was one its step's mask forbids"


def test_partial_reset_action_mask_docstring_example_runs():
    """The transform's example: after a partial reset only the reset sub-env takes the reset's
    mask."""
    import doctest

    from safelane.transforms import shield

    finder, runner = doctest.DocTestFinder(), doctest.DocTestRunner(verbose=False)
    for test in finder.find(shield.PartialResetActionMask, "PartialResetActionMask"):
        runner.run(test)
    assert runner.tries > 5 and runner.failures == 0
