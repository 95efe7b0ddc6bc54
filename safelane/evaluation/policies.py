"""Rule-based baselines that need no training, as TorchRL policies (TensorDict in, ``action`` out).

``keep_lane`` and ``mobil`` choose lanes at the speed highway-env's controller holds; they use the
lateral actions' indices, which are the same in highway-env's ``lateral`` (3) and ``meta`` (5)
action sets: 0 = change to the left lane, 1 = keep lane, 2 = change to the right lane.
``idm_mobil`` is the reference driver that can brake: the ego is driven by highway-env's own
IDM + MOBIL model, as its traffic is. :class:`ShieldedRulePolicy` puts an action shield's mask
over a rule that acts through the env's actions (``shield@rule_shield=ttc`` in ``evaluate.py``).
"""

from __future__ import annotations

import torch
from highway_env.vehicle.behavior import IDMVehicle
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from safelane.sim import FastHighwayEnv, FastHighwayEnvFast
from safelane.sim.idm_ego import FastIDMMobilEgo, IDMMobilEgo
from safelane.torchrl_access import gym_env
from safelane.transforms.actions import KEEP_LANE, LANE_LEFT, LANE_RIGHT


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


class IdmMobilPolicy:
    """The reference driver (``rule_idm_mobil``): the ego driven exactly as highway-env drives its
    other vehicles, by IDM (speed: accelerates, brakes) and MOBIL (lane changes).

    At the first decision of every episode (right after the reset), the ego is replaced, in
    ``road.vehicles`` (same position in the list) and as the env's controlled vehicle, by
    ``IDMMobilEgo.create_from(ego)`` (highway-env's ``IDMVehicle``, drawn in the ego's colour): the
    same position, heading, speed (25 m/s), target lane and target speed (25 m/s), IDM/MOBIL
    parameters at the class defaults (``DELTA`` = 4, not drawn from the road's RNG, so the seeded
    traffic is the same as every other agent's). In SafeLane's fast simulation its class is then
    swapped for ``FastIDMMobilEgo``, built on the fast IDM class the fast env swaps in for its
    traffic. The env is told not to forward actions to the ego (highway-env's ``manual_control``),
    so ``road.act()`` calls the ego's ``act()`` once per simulation frame, like every other
    vehicle's; the action this policy writes is ignored.
    """

    drives_itself = True  # the env ignores its actions: no shield can mask them

    def __init__(self, env: EnvBase):
        self.env = env
        highway = gym_env(env).unwrapped
        highway.config["manual_control"] = True  # the env never forwards an action to the ego
        fast = isinstance(highway, (FastHighwayEnv, FastHighwayEnvFast))
        self.ego_class = FastIDMMobilEgo if fast else IDMMobilEgo
        self.action = one_hot_action(env, KEEP_LANE)

    def take_over(self) -> None:
        """Replace the env's ego by an IDM vehicle, once per episode."""
        highway = gym_env(self.env).unwrapped
        ego = highway.vehicle
        if ego is None or type(ego) is self.ego_class:
            return  # already driven by IDM/MOBIL this episode
        idm = IDMMobilEgo.create_from(ego)
        if isinstance(ego, IDMVehicle):  # env.longitudinal=idm's lane-decision ego (no MOBIL)
            idm.target_speed = ego.speed  # at the reset: 25 m/s, the MDP ego's target speed
        # env.idm_time_gap, env.idm_acceleration_exponent: the env's ego drives with its own
        for name in ("TIME_WANTED", "DELTA"):
            if name in vars(ego):
                setattr(idm, name, getattr(ego, name))
        idm.__class__ = self.ego_class  # a no-op on the stock simulation
        road = highway.road
        road.vehicles[road.vehicles.index(ego)] = idm
        highway.controlled_vehicles[highway.controlled_vehicles.index(ego)] = idm

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.take_over()
        tensordict.set("action", self.action.clone())
        return tensordict


class ShieldedRulePolicy:
    """A rule-based policy under an action shield: the rule's action where the env's mask
    (``mask_key``, written by the shield) allows it, else keep lane, which a shield never masks.

    Example:
        >>> from hydra import compose, initialize_config_dir
        >>> from omegaconf import OmegaConf
        >>> from safelane.cli import CONF_DIR
        >>> from safelane.env import action_mask_key, make_env
        >>> with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        ...     cfg = compose("config", overrides=["shield=ttc"])
        >>> cfg = OmegaConf.to_container(cfg, resolve=True)
        >>> env = make_env(cfg["env"], cfg["reward"], cfg["metrics"], shield_cfg=cfg["shield"])
        >>> policy = ShieldedRulePolicy(MobilPolicy(env), action_mask_key(env))
        >>> steps = env.rollout(5, policy)
        >>> bool(steps[action_mask_key(env)][steps["action"].bool()].all())
        True
    """

    def __init__(self, rule, mask_key: str):
        self.rule, self.mask_key = rule, mask_key

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.rule(tensordict)
        action, mask = tensordict.get("action"), tensordict.get(self.mask_key)
        if not bool(mask[action.bool()].all()):
            keep = torch.zeros_like(action)
            keep[..., KEEP_LANE] = 1
            tensordict.set("action", keep)
        return tensordict


class RowPolicies:
    """One policy per env of a batched env: ``policies[i]`` decides row ``i`` (the rule baselines
    and the peers read their own simulator and decide for one env)."""

    def __init__(self, policies):
        self.policies = list(policies)

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = [p(tensordict[i]).get("action") for i, p in enumerate(self.policies)]
        tensordict.set("action", torch.stack(actions))
        return tensordict


RULE_POLICY_CLASSES = {
    "keep_lane": KeepLanePolicy,
    "mobil": MobilPolicy,
    "idm_mobil": IdmMobilPolicy,
}
