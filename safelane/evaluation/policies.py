"""Rule-based baselines that need no training, as TorchRL policies (TensorDict in, ``action`` out).

Both use the lateral actions' indices, which are the same in highway-env's ``lateral`` (3) and
``meta`` (5) action sets: 0 = change to the left lane, 1 = keep lane, 2 = change to the right lane.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from safelane.torchrl_access import gym_env

LANE_LEFT, KEEP_LANE, LANE_RIGHT = 0, 1, 2


def one_hot_action(env: EnvBase, index: int) -> torch.Tensor:
    spec = env.action_spec
    action = torch.zeros(spec.shape, dtype=spec.dtype, device=spec.device)
    action[..., index] = 1
    return action


class KeepLanePolicy:
    """Always keeps its lane; highway-env's controller holds the speed (``rule_keep_lane``)."""

    def __init__(self, env: EnvBase):
        self.action = one_hot_action(env, KEEP_LANE)

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set("action", self.action.clone())
        return tensordict


class MobilPolicy:
    """The ego changes lane when highway-env's MOBIL model (the rule its IDM traffic follows)
    says so: an IDM/MOBIL shadow of the ego, with the ego's state, is asked about each side lane
    (``rule_mobil``). The speed is held by highway-env's controller, as for the agents."""

    def __init__(self, env: EnvBase):
        from highway_env.vehicle.behavior import IDMVehicle

        self.env = env
        self.idm_class = IDMVehicle
        self.actions = {i: one_hot_action(env, i) for i in (LANE_LEFT, KEEP_LANE, LANE_RIGHT)}

    def decide(self) -> int:
        highway = gym_env(self.env).unwrapped
        road, ego = highway.road, highway.vehicle
        if ego is None or ego.crashed or ego.lane_index != ego.target_lane_index:
            return KEEP_LANE
        shadow = self.idm_class.create_from(ego)
        index = road.vehicles.index(ego)
        road.vehicles[index] = shadow  # neighbour queries must see the shadow, not the ego
        try:
            for lane_index in road.network.side_lanes(ego.lane_index):
                if not road.network.get_lane(lane_index).is_reachable_from(ego.position):
                    continue
                if shadow.mobil(lane_index):
                    return LANE_LEFT if lane_index[2] < ego.lane_index[2] else LANE_RIGHT
        finally:
            road.vehicles[index] = ego
        return KEEP_LANE

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set("action", self.actions[self.decide()].clone())
        return tensordict


RULE_POLICY_CLASSES = {"keep_lane": KeepLanePolicy, "mobil": MobilPolicy}
