"""A safety shield: an action mask that forbids the actions whose predicted outcome is unsafe."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Composite
from torchrl.envs import ActionMask, Transform

from safelane.transforms._common import check_number
from safelane.transforms.actions import FASTER, LANE_LEFT, LANE_RIGHT
from safelane.transforms.keys import ACTION_MASK, OBSERVATION
from safelane.transforms.safety_features import (
    KINEMATICS_FEATURES,
    LANE_WIDTH,
    VEHICLE_LENGTH,
    VEHICLE_WIDTH,
    feature_columns,
    lane_leaders,
    lane_of,
    lanes_overlapped,
    read_scene,
    time_headway,
    time_to_collision,
)


class SafetyShield(Transform):
    """Writes ``action_mask`` (``(*batch, num_actions)``, True = allowed) from the Kinematics
    observation, forbidding:

    - a lane change off the road (left from the leftmost lane, right from the rightmost);
    - a lane change into a gap that is too short: in the target lane, the leader's (the nearest
      vehicle not wholly behind the ego, so a car alongside counts, at a gap of 0) time-to-collision
      below ``min_front_ttc`` or time headway below ``min_front_headway``, or the follower's
      time-to-collision below ``min_rear_ttc`` or time headway (gap over the follower's speed)
      below ``min_rear_headway``;
    - with the 5 meta-actions, FASTER when the time-to-collision with the leader in the ego's lane
      is below ``min_faster_ttc``.

    Keep-lane (and SLOWER) is never masked, so some action is always allowed. A vehicle counts
    for every lane its body overlaps, as in :class:`~safelane.transforms.SafetyFeatures`, and,
    with ``merge_lookahead > 0`` (seconds), for every lane its body overlaps on its way to where
    its lateral speed takes it within that time: a car moving into the target lane from the lane
    beyond it is then a neighbour there (two vehicles merging into one lane at once; needs the
    observation's ``vy``). With ``merge_alongside > 0`` (metres), a car whose centre is within that
    distance of the ego's along the road also counts for the lanes beside its own: it may decide
    to change lane in the same step as the ego, before it moves sideways at all (the traffic's
    MOBIL decides with the ego's action), so a car level with the ego in the lane beyond the
    target lane, or close ahead or behind in the ego's own, blocks that lane change. With
    ``merge_closing > 0`` (metres), so does a car farther along the road than that but within
    ``merge_closing``, when it closes on the ego (or the ego on it) fast enough to fail the target
    lane's TTC check (``min_front_ttc`` ahead, ``min_rear_ttc`` behind) were it in the ego's lane:
    a slower car 9 m ahead in the lane beyond the target, changing back into it in the ego's step,
    is a crash, but one that keeps pace is not, and a fixed larger ``merge_alongside`` would block
    both. Give the
    mask to TorchRL's ``QValueActor(action_mask_key=...)`` and ``EGreedyModule(action_mask_key=...)``
    (SafeLane's agent does so when the env has a shield): the greedy policy, exploration and the
    double-DQN target's argmax then respect it; follow it with :class:`PartialResetActionMask`
    (TorchRL's ``ActionMask``, right on batched envs) so that the env's random actions (a
    collector's warm-up) respect it too. Append it before the
    observation is normalised (it needs metres and m/s).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> shield = SafetyShield(lanes_count=3)
        >>> observation = torch.zeros(10, 5)
        >>> observation[0] = torch.tensor([1.0, 0.0, 4.0, 25.0, 0.0])  # the ego, in the middle lane
        >>> observation[1] = torch.tensor([1.0, 2.0, -4.0, 0.0, 0.0])  # a car alongside, left lane
        >>> shield(TensorDict(observation=observation))["action_mask"]
        tensor([False,  True,  True])
    """

    action_mask_key = ACTION_MASK

    def __init__(
        self,
        lanes_count: int,
        num_actions: int = 3,
        min_front_ttc: float = 3.0,
        min_front_headway: float = 0.5,
        min_rear_ttc: float = 3.0,
        min_rear_headway: float = 0.5,
        min_faster_ttc: float = 4.0,
        in_key: str = OBSERVATION,
        features: Sequence[str] = KINEMATICS_FEATURES,
        perception_range: float = 100.0,
        horizon: float = 10.0,
        lane_width: float = LANE_WIDTH,
        vehicle_length: float = VEHICLE_LENGTH,
        vehicle_width: float = VEHICLE_WIDTH,
        merge_lookahead: float = 0.0,  # last: earlier positional arguments keep their places
        merge_alongside: float = 0.0,
        merge_closing: float = 0.0,
    ):
        if num_actions not in (3, 5):
            raise ValueError(
                f"num_actions={num_actions!r} is unknown: must be 3 (lateral) or 5 (meta)"
            )
        check_number("lanes_count", lanes_count, lambda v: v >= 1, ">= 1")
        for name in ("min_front_ttc", "min_front_headway", "min_rear_ttc", "min_rear_headway"):
            check_number(name, locals()[name], lambda v: v >= 0, ">= 0")
        check_number("min_faster_ttc", min_faster_ttc, lambda v: v >= 0, ">= 0")
        check_number("merge_lookahead", merge_lookahead, lambda v: v >= 0, ">= 0 (seconds)")
        check_number("merge_alongside", merge_alongside, lambda v: v >= 0, ">= 0 (metres)")
        check_number("merge_closing", merge_closing, lambda v: v >= 0, ">= 0 (metres)")
        for name in (
            "perception_range",
            "horizon",
            "lane_width",
            "vehicle_length",
            "vehicle_width",
        ):
            check_number(name, locals()[name], lambda v: v > 0, "> 0")
        columns = feature_columns(features)
        if merge_lookahead > 0 and "vy" not in columns:
            raise ValueError(
                f"merge_lookahead={merge_lookahead!r} needs the observation's vy (features="
                f"{list(features)!r})"
            )
        super().__init__(in_keys=[in_key], out_keys=[self.action_mask_key])
        self.columns = columns
        self.lanes_count, self.num_actions = int(lanes_count), int(num_actions)
        self.min_front_ttc, self.min_front_headway = float(min_front_ttc), float(min_front_headway)
        self.min_rear_ttc, self.min_rear_headway = float(min_rear_ttc), float(min_rear_headway)
        self.min_faster_ttc = float(min_faster_ttc)
        self.perception_range, self.horizon = float(perception_range), float(horizon)
        self.merge_lookahead = float(merge_lookahead)
        self.merge_alongside = float(merge_alongside)
        self.merge_closing = float(merge_closing)
        self.lane_width, self.vehicle_length = float(lane_width), float(vehicle_length)
        self.vehicle_width = float(vehicle_width)

    def lane_safety(self, observation: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per lane (``(*batch, lanes)``): whether a lane change into it is safe, and the leader's
        time-to-collision; and the ego's lane (``(*batch, 1)``)."""
        scene = read_scene(observation, self.columns)
        ego_y, ego_speed, dx, dvx, y = scene.ego_y, scene.ego_vx, scene.dx, scene.dvx, scene.y
        low = high = y
        if self.merge_lookahead > 0:  # also the lanes crossed on the way to where vy takes it
            heading_to = y + scene.vy * self.merge_lookahead
            low, high = torch.minimum(y, heading_to), torch.maximum(y, heading_to)
        # a car level with the ego may change lane in the same step as the ego
        level = (dx.abs() <= self.merge_alongside) & (self.merge_alongside > 0)
        if self.merge_closing > 0:  # or one near it that would fail the TTC check as a neighbour
            ahead = dx >= 0
            closing_speed = torch.where(ahead, -dvx, dvx)
            gap = dx.abs() - self.vehicle_length
            ttc = time_to_collision(gap, closing_speed, self.horizon)
            min_ttc = torch.where(
                ahead, torch.full_like(ttc, self.min_front_ttc), self.min_rear_ttc
            )
            level = level | ((dx.abs() <= self.merge_closing) & (ttc < min_ttc))
        if self.merge_alongside > 0 or self.merge_closing > 0:
            low = torch.where(level, low - self.lane_width, low)
            high = torch.where(level, high + self.lane_width, high)
        lanes = lanes_overlapped(low, high, self.lanes_count, self.lane_width, self.vehicle_width)
        in_lane = lanes & scene.present.unsqueeze(-1)

        def neighbours(ahead: bool):
            gap, closing, found = lane_leaders(
                dx, dvx, in_lane, ahead, self.vehicle_length, self.perception_range
            )
            ttc = torch.where(found, time_to_collision(gap, closing, self.horizon), self.horizon)
            # ahead: the ego covers the gap at its speed; behind: the follower, at its own
            speed = ego_speed if ahead else ego_speed + closing
            headway = time_headway(gap, speed.expand_as(gap), self.horizon)
            return ttc, torch.where(found, headway, self.horizon)

        front_ttc, front_headway = neighbours(ahead=True)
        rear_ttc, rear_headway = neighbours(ahead=False)
        safe = (
            (front_ttc >= self.min_front_ttc)
            & (front_headway >= self.min_front_headway)
            & (rear_ttc >= self.min_rear_ttc)
            & (rear_headway >= self.min_rear_headway)
        )
        ego_lane = lane_of(ego_y, self.lanes_count, self.lane_width)
        return {"safe": safe, "front_ttc": front_ttc, "ego_lane": ego_lane}

    def action_mask(self, observation: torch.Tensor) -> torch.Tensor:
        lanes = self.lane_safety(observation)
        safe, ego_lane = lanes["safe"], lanes["ego_lane"]
        last = self.lanes_count - 1

        def change_allowed(target: torch.Tensor) -> torch.Tensor:
            on_road = (target >= 0) & (target <= last)
            return on_road & safe.gather(-1, target.clamp(0, last))

        mask = torch.ones(*safe.shape[:-1], self.num_actions, dtype=torch.bool, device=safe.device)
        mask[..., LANE_LEFT] = change_allowed(ego_lane - 1).squeeze(-1)
        mask[..., LANE_RIGHT] = change_allowed(ego_lane + 1).squeeze(-1)
        if self.num_actions == 5:
            front_ttc = lanes["front_ttc"].gather(-1, ego_lane).squeeze(-1)
            mask[..., FASTER] = front_ttc >= self.min_faster_ttc
        return mask

    # -- TorchRL hooks: the mask of each observation (reset included) --------------------------------
    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        observation = next_tensordict.get(self.in_keys[0])
        return next_tensordict.set(self.action_mask_key, self.action_mask(observation))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``shield(td)`` outside an env (a replay buffer's samples, a dataset): the mask of
        ``td``'s observation."""
        return self._call(tensordict)

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.action_mask_key] = Binary(
            n=self.num_actions,
            shape=(*observation_spec.shape, self.num_actions),
            dtype=torch.bool,
            device=observation_spec.device,
        )
        return observation_spec


class PartialResetActionMask(ActionMask):
    """TorchRL's ``ActionMask`` (the env's action spec takes the step's ``action_mask``, so the
    env's random actions respect it), right after a partial reset of a batched env.

    ``ActionMask._reset`` gives the spec the mask of the whole reset TensorDict, but after a
    partial reset (some sub-envs of a ``SerialEnv`` done) the rows of the sub-envs that were not
    reset hold stale masks, and a collector's warm-up (``env.rand_action``) then took actions that
    their own step's mask forbids: measured on 1,000 warm-up frames from 10 shielded highway envs,
    0-15 such rows depending on the seed. ``DQNLoss`` values a masked action at the dtype's minimum,
    so one such row in a batch made the loss infinite. Here only the reset sub-envs take the reset's
    mask; the others keep their last step's. TorchRL has no option for it (0.14), hence this
    subclass.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Binary, Composite, OneHot, Unbounded
        >>> from torchrl.envs import EnvBase, TransformedEnv
        >>> class TwoEnvs(EnvBase):  # two sub-envs; a step and a reset each write their masks
        ...     def __init__(self):
        ...         super().__init__(batch_size=[2])
        ...         self.action_spec = OneHot(3, shape=(2, 3))
        ...         self.observation_spec = Composite(
        ...             action_mask=Binary(3, shape=(2, 3), dtype=torch.bool), shape=(2,))
        ...         self.reward_spec = Unbounded(shape=(2, 1))
        ...         self.masks = torch.tensor([[True, True, True], [True, True, False]])
        ...     def _reset(self, td):
        ...         return TensorDict(action_mask=self.masks.clone(), batch_size=[2])
        ...     def _step(self, td):
        ...         self.masks = torch.tensor([[True, True, False], [False, True, True]])
        ...         return TensorDict(action_mask=self.masks.clone(), reward=torch.zeros(2, 1),
        ...                           done=torch.zeros(2, 1, dtype=torch.bool), batch_size=[2])
        ...     def _set_seed(self, seed):
        ...         pass
        >>> env = TransformedEnv(TwoEnvs(), PartialResetActionMask())
        >>> td = env.step(env.rand_action(env.reset()))
        >>> env.base_env.masks = torch.ones(2, 3, dtype=torch.bool)  # what a reset gives now
        >>> _ = env.reset(TensorDict(_reset=torch.tensor([[True], [False]]), batch_size=[2]))
        >>> env.action_spec.mask  # sub-env 1 was not reset: its step's mask, not the reset's
        tensor([[ True,  True,  True],
                [False,  True,  True]])
    """

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        mask = tensordict_reset.get(self.in_keys[1])
        current = self.action_spec.mask
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is not None and current is not None and current.shape == mask.shape:
            reset = reset.reshape(*mask.shape[:-1], 1).to(mask.device)
            mask = torch.where(reset, mask, current.to(mask.device))
        self.action_spec.update_mask(mask.to(self.action_spec.device))
        return tensordict_reset
