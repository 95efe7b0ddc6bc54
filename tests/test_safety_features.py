"""SafetyFeatures on hand-built observations: values match hand calculations."""

import math

import pytest
import torch
from conftest import kinematics
from tensordict import TensorDict

from safelane.transforms import SafetyFeatures, time_headway, time_to_collision


def features_of(observation, lanes=3, **kwargs):
    transform = SafetyFeatures(lanes_count=lanes, **kwargs)
    return transform.observation_features(observation)


def test_ttc_and_headway_match_hand_calculation():
    # ego at 25 m/s in lane 1 (y = 4); leader 30 m ahead (centre to centre) at 20 m/s.
    obs = kinematics(ego=(100.0, 4.0, 25.0), others=[(30.0, 0.0, -5.0)])
    f = features_of(obs)
    gap = 30.0 - 5.0  # bumper to bumper: minus one vehicle length
    assert f["gap_front"].item() == pytest.approx(gap)
    assert f["closing_speed_front"].item() == pytest.approx(5.0)
    assert f["time_to_collision"].item() == pytest.approx(gap / 5.0)  # 5 s
    assert f["time_headway"].item() == pytest.approx(gap / 25.0)  # 1 s
    assert f["ego_lane"].item() == 1


def test_leader_is_nearest_vehicle_in_ego_lane_only():
    obs = kinematics(
        ego=(0.0, 0.0, 30.0),
        others=[(8.0, 4.0, -10.0), (60.0, 0.0, -10.0), (40.0, 0.5, -5.0), (-10.0, 0.0, 5.0)],
    )
    f = features_of(obs)
    # (8, 4) is in the next lane, (-10, 0) is behind: the leader is the one 40 m ahead.
    assert f["gap_front"].item() == pytest.approx(35.0)
    assert f["time_to_collision"].item() == pytest.approx(35.0 / 5.0)
    assert f["time_headway"].item() == pytest.approx(35.0 / 30.0)


def test_no_leader_and_opening_gap_give_horizons():
    empty = features_of(kinematics(ego=(0.0, 8.0, 25.0)), perception_range=80.0)
    assert empty["gap_front"].item() == 80.0
    assert empty["time_to_collision"].item() == 10.0
    assert empty["time_headway"].item() == 10.0
    assert empty["traffic_density"].item() == 0.0
    opening = features_of(kinematics(ego=(0.0, 8.0, 25.0), others=[(20.0, 0.0, 3.0)]))
    assert opening["time_to_collision"].item() == 10.0  # leader faster: the gap opens
    assert opening["time_headway"].item() == pytest.approx(15.0 / 25.0)


def test_same_position_and_standstill_are_finite():
    f = features_of(kinematics(ego=(0.0, 0.0, 0.0), others=[(0.0, 0.0, 0.0), (0.0, 0.0, 0.0)]))
    for key, value in f.items():
        assert torch.isfinite(value.float()).all(), key
    assert time_to_collision(torch.tensor([0.0]), torch.tensor([5.0]), 10.0).item() == 0.0
    assert time_headway(torch.tensor([3.0]), torch.tensor([0.0]), 10.0).item() == 10.0


def test_an_overlapping_leader_is_a_ttc_and_headway_of_zero():
    # a leader 3 m ahead centre to centre (the 5 m bodies overlap), faster than the ego
    f = features_of(kinematics(ego=(0.0, 4.0, 25.0), others=[(3.0, 0.0, 5.0)]))
    assert f["gap_front"].item() == 0.0
    assert f["time_to_collision"].item() == 0.0
    assert f["time_headway"].item() == 0.0
    gap, zeros = torch.tensor([0.0, -1.0, 0.0]), torch.zeros(3)
    assert time_to_collision(gap, torch.tensor([-5.0, 0.0, 3.0]), 10.0).tolist() == [0.0] * 3
    assert time_headway(gap, torch.tensor([25.0, 0.0, 0.0]), 10.0).tolist() == [0.0] * 3
    assert time_to_collision(zeros + 1.0, -zeros, 10.0).tolist() == [10.0] * 3  # not closing


def test_traffic_density_counts_vehicles_within_radius_per_km_and_lane():
    others = [(10.0, 0.0, 0.0), (-30.0, 4.0, 0.0), (45.0, -4.0, 0.0), (70.0, 0.0, 0.0)]
    f = features_of(kinematics(ego=(0.0, 4.0, 25.0), others=others), lanes=3, density_radius=50.0)
    # 3 vehicles within +-50 m (the one at 70 m is out): 3 / (0.1 km * 3 lanes) = 10 veh/km/lane
    assert f["traffic_density"].item() == pytest.approx(10.0)


def test_road_edges_and_boundary_violation():
    lanes = 3  # edges at y = -2 and y = 10; the vehicle is 2 m wide
    centre = features_of(kinematics(ego=(0.0, 4.0, 25.0)), lanes=lanes)
    assert centre["distance_to_road_edge"].item() == pytest.approx(5.0)
    assert not centre["lane_boundary_violation"].item()
    over = features_of(kinematics(ego=(0.0, 9.5, 25.0)), lanes=lanes)
    assert over["distance_to_road_edge"].item() == pytest.approx(-0.5)
    assert over["lane_boundary_violation"].item()


def test_lane_change_rear_ttc_and_counter_on_steps():
    transform = SafetyFeatures(lanes_count=3)
    reset = TensorDict(observation=kinematics(ego=(0.0, 0.0, 25.0)))
    state = transform._reset(TensorDict(), reset)
    assert state["steps_since_lane_change"].item() == 1000
    assert not state["lane_change"].item()
    # the ego moves from lane 0 to lane 1; a follower 15 m behind in lane 1 comes at +5 m/s
    moved = TensorDict(observation=kinematics(ego=(25.0, 4.0, 25.0), others=[(-15.0, 0.0, 5.0)]))
    step1 = transform._step(state, moved)
    assert step1["lane_change"].item()
    assert step1["time_to_collision_rear"].item() == pytest.approx((15.0 - 5.0) / 5.0)
    assert step1["steps_since_lane_change"].item() == 1000
    stay = TensorDict(observation=kinematics(ego=(50.0, 4.0, 25.0), others=[(-15.0, 0.0, 5.0)]))
    step2 = transform._step(step1, stay)
    assert not step2["lane_change"].item()
    assert step2["time_to_collision_rear"].item() == 10.0  # only reported on a lane change
    assert step2["steps_since_lane_change"].item() == 1  # one step after the last change
    back = TensorDict(observation=kinematics(ego=(75.0, 0.0, 20.0)))
    step3 = transform._step(step2, back)
    assert step3["lane_change"].item()
    assert step3["steps_since_lane_change"].item() == 2
    assert step3["speed_change"].item() == pytest.approx(5.0)


def test_counter_state_is_per_env_and_resets_only_reset_envs():
    transform = SafetyFeatures(lanes_count=3)
    batch_obs = torch.stack([kinematics(ego=(0.0, 0.0, 25.0)), kinematics(ego=(0.0, 8.0, 25.0))])
    state = transform._reset(
        TensorDict(batch_size=[2]), TensorDict(observation=batch_obs, batch_size=[2])
    )
    # env 0 changes lane (0 -> 1), env 1 keeps lane 2
    moved = torch.stack([kinematics(ego=(25.0, 4.0, 25.0)), kinematics(ego=(25.0, 8.0, 25.0))])
    step = transform._step(state, TensorDict(observation=moved, batch_size=[2]))
    assert step["lane_change"].flatten().tolist() == [True, False]
    step2 = transform._step(step, TensorDict(observation=moved, batch_size=[2]))
    assert step2["steps_since_lane_change"].flatten().tolist() == [1, 1000]
    # partial reset of env 0 only, as ParallelEnv does
    step2.set("_reset", torch.tensor([[True], [False]]))
    after = transform._reset(step2, TensorDict(observation=moved, batch_size=[2]))
    assert after["steps_since_lane_change"].flatten().tolist() == [1000, 1000]
    step2.set("_reset", torch.tensor([[False], [True]]))
    after = transform._reset(step2, TensorDict(observation=moved, batch_size=[2]))
    assert after["steps_since_lane_change"].flatten().tolist() == [1, 1000]


def test_batched_matches_unbatched():
    transform = SafetyFeatures(lanes_count=4)
    obs = [
        kinematics(ego=(5.0, 4.0, 22.0), others=[(12.0, 0.0, -3.0), (-9.0, 4.0, 2.0)]),
        kinematics(ego=(9.0, 12.0, 29.0), others=[(7.0, 0.2, -8.0)]),
    ]
    batched = transform.observation_features(torch.stack(obs))
    for i, single in enumerate(obs):
        for key, value in transform.observation_features(single).items():
            assert torch.equal(batched[key][i], value), key


def test_rejects_bad_arguments():
    with pytest.raises(ValueError, match="lanes_count"):
        SafetyFeatures(lanes_count=0)
    with pytest.raises(ValueError, match="ttc_horizon"):
        SafetyFeatures(lanes_count=3, ttc_horizon=-1)
    with pytest.raises(ValueError, match="features"):
        SafetyFeatures(lanes_count=3, features=("presence", "x", "y"))
    assert math.isfinite(SafetyFeatures(lanes_count=3).ttc_horizon)


# -- lane membership: a vehicle counts for every lane its body overlaps ---------------------------
@pytest.mark.parametrize("offset, ttc", [(1.9, 0.5), (2.5, 0.5), (3.0, 0.5), (3.1, 10.0)])
def test_a_car_straddling_lanes_counts_for_every_lane_its_body_overlaps(offset, ttc):
    # ego centred in lane 1; a car 10 m ahead closing at 10 m/s, `offset` metres to the side: its
    # 2 m wide body overlaps the ego's 4 m lane up to an offset of 2 + 1 m (highway-env's margin)
    for side in (1, -1):
        obs = kinematics(ego=(0.0, 4.0, 25.0), others=[(10.0, side * offset, -10.0)])
        assert features_of(obs)["time_to_collision"].item() == pytest.approx(ttc)


def test_an_ego_between_lanes_sees_the_leaders_of_both():
    # ego at y = 2, straddling lanes 0 and 1: a slow car centred in either lane is its leader
    for lane_y in (0.0, 4.0):
        obs = kinematics(ego=(0.0, 2.0, 25.0), others=[(25.0, lane_y - 2.0, -10.0)])
        assert features_of(obs)["time_to_collision"].item() == pytest.approx(2.0)
    # a car centred two lanes away does not count
    far = kinematics(ego=(0.0, 2.0, 25.0), others=[(25.0, 6.0, -10.0)])
    assert features_of(far)["time_to_collision"].item() == 10.0


def test_an_ego_moving_sideways_sees_the_lane_it_is_moving_into():
    # ego 0.5 m from its lane centre (its body still within lane 1), moving left at 3 m/s: the
    # slow car centred in lane 0 counts; without the lateral speed it would not
    car = (25.0, -3.5, -10.0)
    moving = torch.tensor([[1.0, 0.0, 3.5, 25.0, -3.0], [1.0, *car, 0.0]])
    keeping = torch.tensor([[1.0, 0.0, 3.5, 25.0, 0.0], [1.0, *car, 0.0]])
    assert features_of(moving)["time_to_collision"].item() == pytest.approx(2.0)
    assert features_of(keeping)["time_to_collision"].item() == 10.0
    assert features_of(moving, lateral_lookahead=0.0)["time_to_collision"].item() == 10.0


def test_ttc_is_the_smallest_over_the_lanes_leaders_and_headway_the_nearest():
    # ego straddling lanes 0 and 1: lane 1's leader is near but faster, lane 0's is far and slow
    obs = kinematics(ego=(0.0, 2.0, 25.0), others=[(15.0, 2.0, 3.0), (45.0, -2.0, -10.0)])
    f = features_of(obs)
    assert f["time_to_collision"].item() == pytest.approx(40.0 / 10.0)
    assert f["gap_front"].item() == pytest.approx(40.0)  # the leader the TTC is about
    assert f["closing_speed_front"].item() == pytest.approx(10.0)
    assert f["time_headway"].item() == pytest.approx(10.0 / 25.0)  # to the nearest leader


def test_a_car_alongside_in_a_lane_that_matters_is_a_gap_of_zero():
    # a car 2 m behind the ego's centre (bodies overlap along the road) straddling into its lane
    obs = kinematics(ego=(0.0, 4.0, 25.0), others=[(-2.0, 2.8, 5.0)])
    f = features_of(obs)
    assert f["gap_front"].item() == 0.0
    assert f["time_to_collision"].item() == 0.0
    # in the next lane's centre it is not in the ego's lane
    beside = features_of(kinematics(ego=(0.0, 4.0, 25.0), others=[(-2.0, 4.0, 5.0)]))
    assert beside["time_to_collision"].item() == 10.0


@pytest.mark.parametrize("lanes", [3, 4])
def test_leader_agrees_with_highway_env_live(lanes):
    """Real highway-fast-v0 episodes, random and MOBIL actions: wherever highway-env's leader in
    the ego's lane or target lane (``Road.neighbour_vehicles``) is closer than 2 s, so is
    SafeLane's TTC."""
    import sys

    from conftest import REPO_ROOT

    sys.path.insert(0, str(REPO_ROOT / "benchmarks"))
    from check_lane_membership import check

    counts = check(lanes, steps=300, seed=lanes)
    assert counts.highway_short >= 20, "the episodes must hold close leaders to check"
    assert counts.missed == 0, counts.missed_examples


# -- the road edge: a lane change requested past it ---------------------------------------------
LEFT, KEEP, RIGHT = 0, 1, 2  # highway-env's lateral actions (the same indices in its meta actions)


def one_hot(*indices):
    return torch.nn.functional.one_hot(torch.tensor(indices), 3).squeeze(0)


def test_off_road_request_is_a_lane_change_towards_the_edge_from_an_edge_lane():
    transform = SafetyFeatures(lanes_count=3)
    # ego in lane 0, 1 and 2 (the left-most, middle and right-most lanes of 3)
    obs = torch.stack([kinematics(ego=(0.0, 4.0 * lane, 25.0)) for lane in range(3)])
    state = transform._reset(
        TensorDict(batch_size=[3]), TensorDict(observation=obs, batch_size=[3])
    )
    expected = {LEFT: [True, False, False], KEEP: [False] * 3, RIGHT: [False, False, True]}
    for action, requested in expected.items():
        for encoded in (
            one_hot(action, action, action),
            torch.full((3,), action),
        ):  # one-hot, index
            step = state.clone().set("action", encoded)
            out = transform._step(step, TensorDict(observation=obs, batch_size=[3]))
            assert out["off_road_request"].flatten().tolist() == requested, (action, encoded)
    no_action = transform._step(state, TensorDict(observation=obs, batch_size=[3]))
    assert not no_action["off_road_request"].any()
    # the lane the action was chosen in counts: left from lane 1 is a lane change, even though
    # the ego is in lane 0 at the next observation; left again from there is off the road
    middle = transform._reset(
        TensorDict(), TensorDict(observation=kinematics(ego=(0.0, 4.0, 25.0)))
    )
    moved = TensorDict(observation=kinematics(ego=(25.0, 0.0, 25.0)))
    step1 = transform._step(middle.set("action", one_hot(LEFT)), moved)
    assert not step1["off_road_request"].item() and step1["lane_change"].item()
    step2 = transform._step(step1.clone().set("action", one_hot(LEFT)), moved.clone())
    assert step2["off_road_request"].item()
    assert not state["off_road_request"].any()  # reset


def test_off_road_request_agrees_with_highway_env_live():
    """highway-env ignores a lane change past the edge (its target lane stays): the feature is set
    exactly on those steps, and the ego's side then stays >= 1 m from the edge."""
    from torchrl.envs import Compose, GymWrapper, TransformedEnv
    from torchrl.envs.utils import step_mdp

    from safelane.sim import make_highway
    from safelane.torchrl_access import gym_env
    from safelane.transforms import KINEMATICS_OBSERVATION, AdaptiveSafetyReward, HighwayInfoReader

    lanes = 3
    config = {
        "observation": KINEMATICS_OBSERVATION,
        "lanes_count": lanes,
        "action": {"type": "DiscreteMetaAction", "longitudinal": False, "lateral": True},
    }
    base = GymWrapper(make_highway("highway-fast-v0", config=config, fast_sim=True))
    env = TransformedEnv(
        base.set_info_dict_reader(HighwayInfoReader()),
        Compose(SafetyFeatures(lanes_count=lanes), AdaptiveSafetyReward()),
    )
    env.set_seed(0)
    torch.manual_seed(0)
    td, requests = env.reset(), 0
    for _ in range(150):
        target = gym_env(env).unwrapped.vehicle.target_lane_index[2]
        td = env.step(env.rand_action(td))
        action = td["action"].argmax().item()
        past_edge = (action == LEFT and target == 0) or (action == RIGHT and target == lanes - 1)
        step = td["next"]
        assert step["off_road_request"].item() == past_edge
        if past_edge and not step["crashed"].item():
            assert step["distance_to_road_edge"].item() >= 1.0 - 1e-4
            assert step["reward_safety"].item() <= -1.0  # boundary_weight x density scale >= 1
        requests += past_edge
        td = step_mdp(td)
        if td["done"].item():
            td = env.reset()
    assert requests >= 10, "random actions in 3 lanes request past the edge often"


def test_the_network_sees_the_other_vehicles_offsets_and_not_the_ego_x():
    from safelane.transforms import NormalizeKinematics

    obs = torch.stack(
        [
            kinematics(ego=(1234.0, 4.0, 25.0), others=[(30.0, -4.0, -5.0), (-50.0, 0.0, 2.0)]),
            kinematics(ego=(10.0, 8.0, 20.0), others=[(300.0, 0.0, 0.0)]),
        ]
    )
    out = NormalizeKinematics()(TensorDict(observation=obs, batch_size=[2]))["observation"]
    assert out[:, 0, 1].tolist() == [0.0, 0.0]  # the ego's absolute x is dropped
    assert out[0, 1:3, 1].tolist() == pytest.approx([0.3, -0.5])  # the others' x offsets stay
    assert out[1, 1, 1].item() == 1.0  # clipped
    assert out[0, 0, 2].item() == pytest.approx(4.0 / 16.0)
