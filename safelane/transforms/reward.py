"""SafeLane's reward: ``R = R_progress + R_safety + R_comfort + R_efficiency`` as a TorchRL transform.

One parametrised mechanism covers the paper's agent and its comparisons (``conf/reward/``):

- ``adaptive``: penalties scaled by traffic density and by proximity, thresholds that grow with
  density and ego speed (the paper's SafeLane reward);
- ``fixed_thresholds``: the same, with thresholds that do not adapt (ablation "no adaptive");
- ``static``: fixed penalties below fixed thresholds (the paper's "DQN with static rewards");
- ``single_objective``: progress and collision only (ablation).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from safelane.transforms import keys
from safelane.transforms._common import check_flag, check_number, keep_where_not_reset
from safelane.transforms.keys import REWARD_TERM_KEYS, THRESHOLD_KEYS

_FEATURE_IN_KEYS = (
    keys.EGO_SPEED,
    keys.TIME_TO_COLLISION,
    keys.TIME_TO_COLLISION_REAR,
    keys.TIME_HEADWAY,
    keys.TRAFFIC_DENSITY,
    keys.LANE_BOUNDARY_VIOLATION,
    keys.OFF_ROAD_REQUEST,
    keys.LANE_CHANGE,
    keys.SPEED_CHANGE,
    keys.STEPS_SINCE_LANE_CHANGE,
)
#: Arguments that are magnitudes (>= 0; the signs are fixed by the reward) and strictly positive scales.
_NON_NEGATIVE = (
    "progress_weight",
    "right_lane_weight",
    "collision_penalty",
    "ttc_weight",
    "headway_weight",
    "cut_in_weight",
    "boundary_weight",
    "lane_change_weight",
    "repeat_lane_change_weight",
    "speed_change_weight",
    "threshold_density_gain",
    "threshold_speed_gain",
    "penalty_density_gain",
)
_POSITIVE = (
    "ttc_threshold",
    "headway_threshold",
    "speed_change_scale",
    "reference_density",
    "reference_speed",
)


def shortfall(
    value: torch.Tensor, threshold: torch.Tensor, proximity_scaling: bool
) -> torch.Tensor:
    """How far ``value`` falls short of ``threshold``: ``1 - value/threshold`` in [0, 1] when
    ``proximity_scaling``, else the indicator ``value < threshold`` (a fixed penalty)."""
    if proximity_scaling:
        return (1 - value / threshold).clamp(0, 1)
    return (value < threshold).to(value.dtype)


class AdaptiveSafetyReward(Transform):
    """Replaces the env's reward by SafeLane's multi-objective safety reward.

    Reads the keys of :class:`~safelane.transforms.SafetyFeatures` and ``crashed`` (highway-env's info),
    writes ``reward`` (the sum of the terms), each term (``reward_progress``, ``reward_safety``,
    ``reward_comfort``, ``reward_efficiency``), the thresholds in force (``ttc_threshold``,
    ``headway_threshold``), and keeps the env's own reward under ``env_reward_key``.

    With density ``d`` (``traffic_density / reference_density``) and ego speed ``v``:

    - thresholds: ``T = base * (1 + threshold_density_gain * d
      + threshold_speed_gain * max(v - reference_speed, 0) / reference_speed)``;
    - ``R_progress = progress_weight * clip((v - v_low) / (v_high - v_low), 0, 1)
      + right_lane_weight * ego_lane / (lanes_count - 1)``: speed and, as in highway-env's own
      reward (``right_lane_reward``), the lane (0 leftmost, 1 rightmost; ``ego_lane`` is read only
      when ``right_lane_weight > 0``, which needs ``lanes_count``);
    - ``R_safety = -collision_penalty * crashed - (1 + penalty_density_gain * d) * (
      ttc_weight * s(TTC, T_ttc) + headway_weight * s(headway, T_headway)
      + cut_in_weight * lane_change * s(TTC_rear, T_ttc) + boundary_weight * road_edge)``,
      where ``s`` is :func:`shortfall` (graded by proximity, or an indicator when
      ``proximity_scaling=False``) and ``road_edge`` is 1 on a step whose action asked for a lane
      change past a road edge (``off_road_request``) or whose vehicle body crosses a road edge
      (``lane_boundary_violation``, which highway-env's discrete actions reach only when a
      collision's impact pushes the ego), else 0;
    - ``R_comfort = -lane_change_weight * lane_change * (1 + repeat_lane_change_weight
      * max(0, 1 - (steps_since_lane_change - 1) / lane_change_window))``: a lane change right
      after another costs up to ``1 + repeat_lane_change_weight`` times more (temporal constraint);
    - ``R_efficiency = -speed_change_weight * speed_change / speed_change_scale`` (fuel/smoothness).

    Every weight must be >= 0 (they are magnitudes; the signs are fixed above).

    Outside an env, ``transform(tensordict)`` scores the step of a transition, under ``"next"`` (as
    a replay buffer stores it: ``rb.append_transform(AdaptiveSafetyReward(...))`` re-scores every
    sample), or the TensorDict itself when it has no ``"next"``; the features must be there. Where
    ``env_reward`` is already stored, the reward there is a shaped one: it is replaced and
    ``env_reward`` (highway-env's own) is kept as it is.

    Examples:
        >>> import gymnasium as gym
        >>> import highway_env  # noqa: F401
        >>> from torchrl.envs import Compose, GymWrapper, TransformedEnv
        >>> from safelane.transforms import (
        ...     KINEMATICS_OBSERVATION, AdaptiveSafetyReward, HighwayInfoReader, SafetyFeatures)
        >>> config = {"observation": KINEMATICS_OBSERVATION, "lanes_count": 3, "vehicles_count": 10}
        >>> base = GymWrapper(gym.make("highway-fast-v0", config=config))
        >>> base = base.set_info_dict_reader(HighwayInfoReader())
        >>> env = TransformedEnv(base, Compose(SafetyFeatures(lanes_count=3), AdaptiveSafetyReward()))
        >>> step = env.rollout(2)["next"]
        >>> terms = sum(step[key] for key in ("reward_progress", "reward_safety",
        ...                                   "reward_comfort", "reward_efficiency"))
        >>> bool(torch.allclose(step["reward"], terms))
        True

        Re-scoring stored steps with another variant keeps highway-env's reward (``env_reward``):

        >>> static = AdaptiveSafetyReward(proximity_scaling=False, penalty_density_gain=0.0)
        >>> rescored = static(step.clone())
        >>> bool(torch.equal(rescored["env_reward"], step["env_reward"]))
        True
    """

    def __init__(
        self,
        progress_weight: float = 1.0,
        speed_range: tuple[float, float] = (20.0, 30.0),
        collision_penalty: float = 5.0,
        ttc_weight: float = 1.0,
        headway_weight: float = 0.5,
        cut_in_weight: float = 1.0,
        boundary_weight: float = 1.0,
        lane_change_weight: float = 0.1,
        repeat_lane_change_weight: float = 2.0,
        lane_change_window: int = 5,
        speed_change_weight: float = 0.1,
        speed_change_scale: float = 5.0,
        ttc_threshold: float = 2.0,
        headway_threshold: float = 1.0,
        threshold_density_gain: float = 0.5,
        threshold_speed_gain: float = 1.0,
        penalty_density_gain: float = 1.0,
        proximity_scaling: bool = True,
        reference_density: float = 15.0,
        reference_speed: float = 25.0,
        reward_key: str = keys.REWARD,
        env_reward_key: str | None = keys.ENV_REWARD,
        crashed_key: str = keys.CRASHED,
        right_lane_weight: float = 0.0,  # last: earlier positional arguments keep their places
        lanes_count: int | None = None,
    ):
        arguments = locals()
        for name in _NON_NEGATIVE:
            check_number(name, arguments[name], lambda v: v >= 0, ">= 0")
        for name in _POSITIVE:
            check_number(name, arguments[name], lambda v: v > 0, "> 0")
        check_number(
            "lane_change_window", lane_change_window, lambda v: v >= 1, ">= 1 (steps)", True
        )
        check_flag("proximity_scaling", proximity_scaling)
        if lanes_count is not None:
            check_number("lanes_count", lanes_count, lambda v: v >= 1, ">= 1", True)
        if right_lane_weight > 0 and lanes_count is None:
            raise ValueError(
                f"right_lane_weight={right_lane_weight!r} needs lanes_count (the road's lanes)"
            )
        low_high = list(speed_range)
        if len(low_high) != 2 or not float(low_high[1]) > float(low_high[0]):
            raise ValueError(
                f"speed_range={low_high!r} is out of range: must be [low, high] with high > low"
            )
        low, high = (float(v) for v in low_high)
        in_keys = [reward_key, crashed_key, *_FEATURE_IN_KEYS]
        if right_lane_weight > 0:
            in_keys.append(keys.EGO_LANE)
        out_keys = [reward_key, *REWARD_TERM_KEYS, *THRESHOLD_KEYS]
        if env_reward_key is not None:
            out_keys.append(env_reward_key)
        super().__init__(in_keys=in_keys, out_keys=out_keys)
        self.reward_key, self.env_reward_key, self.crashed_key = (
            reward_key,
            env_reward_key,
            crashed_key,
        )
        self.progress_weight = float(progress_weight)
        self.speed_low, self.speed_high = low, high
        self.right_lane_weight = float(right_lane_weight)
        self.lanes_count = None if lanes_count is None else int(lanes_count)
        self.collision_penalty = float(collision_penalty)
        self.ttc_weight = float(ttc_weight)
        self.headway_weight = float(headway_weight)
        self.cut_in_weight = float(cut_in_weight)
        self.boundary_weight = float(boundary_weight)
        self.lane_change_weight = float(lane_change_weight)
        self.repeat_lane_change_weight = float(repeat_lane_change_weight)
        self.lane_change_window = float(lane_change_window)
        self.speed_change_weight = float(speed_change_weight)
        self.speed_change_scale = float(speed_change_scale)
        self.ttc_threshold = float(ttc_threshold)
        self.headway_threshold = float(headway_threshold)
        self.threshold_density_gain = float(threshold_density_gain)
        self.threshold_speed_gain = float(threshold_speed_gain)
        self.penalty_density_gain = float(penalty_density_gain)
        self.proximity_scaling = bool(proximity_scaling)
        self.reference_density = float(reference_density)
        self.reference_speed = float(reference_speed)

    def thresholds(
        self, traffic_density: torch.Tensor, ego_speed: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Safe TTC and headway thresholds (s) for the given density and ego speed."""
        density = traffic_density / self.reference_density
        overspeed = (ego_speed - self.reference_speed).clamp_min(0) / self.reference_speed
        scale = 1 + self.threshold_density_gain * density + self.threshold_speed_gain * overspeed
        return self.ttc_threshold * scale, self.headway_threshold * scale

    def terms(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        """The reward terms and thresholds for the features in ``td``."""
        speed = td.get(keys.EGO_SPEED).float()
        density = td.get(keys.TRAFFIC_DENSITY).float()
        lane_change = td.get(keys.LANE_CHANGE).float()
        crashed = td.get(self.crashed_key).float()
        ttc_threshold, headway_threshold = self.thresholds(density, speed)

        span = self.speed_high - self.speed_low
        progress = self.progress_weight * ((speed - self.speed_low) / span).clamp(0, 1)
        if self.right_lane_weight > 0:
            lane = td.get(keys.EGO_LANE).float()
            progress = progress + self.right_lane_weight * lane / max(self.lanes_count - 1, 1)

        proximity = self.proximity_scaling
        road_edge = (
            td.get(keys.LANE_BOUNDARY_VIOLATION).bool() | td.get(keys.OFF_ROAD_REQUEST).bool()
        ).float()
        risk = (
            self.ttc_weight * shortfall(td.get(keys.TIME_TO_COLLISION), ttc_threshold, proximity)
            + self.headway_weight
            * shortfall(td.get(keys.TIME_HEADWAY), headway_threshold, proximity)
            + self.cut_in_weight
            * lane_change
            * shortfall(td.get(keys.TIME_TO_COLLISION_REAR), ttc_threshold, proximity)
            + self.boundary_weight * road_edge
        )
        density_scale = 1 + self.penalty_density_gain * density / self.reference_density
        safety = -self.collision_penalty * crashed - density_scale * risk

        since = td.get(keys.STEPS_SINCE_LANE_CHANGE).float()
        recency = (1 - (since - 1) / self.lane_change_window).clamp(0, 1)
        comfort = (
            -self.lane_change_weight * lane_change * (1 + self.repeat_lane_change_weight * recency)
        )

        efficiency = (
            -self.speed_change_weight * td.get(keys.SPEED_CHANGE).float() / self.speed_change_scale
        )
        return {
            keys.REWARD_PROGRESS: progress,
            keys.REWARD_SAFETY: safety,
            keys.REWARD_COMFORT: comfort,
            keys.REWARD_EFFICIENCY: efficiency,
            keys.TTC_THRESHOLD: ttc_threshold,
            keys.HEADWAY_THRESHOLD: headway_threshold,
        }

    def _score(self, next_tensordict: TensorDictBase) -> None:
        terms = self.terms(next_tensordict)
        reward = sum(terms[key] for key in REWARD_TERM_KEYS)
        previous = next_tensordict.get(self.reward_key, None)
        next_tensordict.set(
            self.reward_key, reward.to(reward.dtype if previous is None else previous.dtype)
        )
        for key, value in terms.items():
            next_tensordict.set(key, value)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        # In the env: the reward in the TensorDict is the env's own; keep it beside ours.
        if self.env_reward_key is not None:
            next_tensordict.set(self.env_reward_key, next_tensordict.get(self.reward_key).float())
        self._score(next_tensordict)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``transform(tensordict)`` outside an env: re-scores stored steps (see the class doc)."""
        step = tensordict.get(keys.NEXT, None)
        step = tensordict if step is None else step
        if self.env_reward_key is not None and step.get(self.env_reward_key, None) is not None:
            self._score(step)  # the reward there is a shaped one: env_reward stays as stored
        else:
            self._call(step)  # the reward there is the env's own
        return tensordict

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        # No reward at reset, but every declared key must be there (and kept for envs not reset).
        ttc_threshold, headway_threshold = self.thresholds(
            tensordict_reset.get(keys.TRAFFIC_DENSITY).float(),
            tensordict_reset.get(keys.EGO_SPEED).float(),
        )
        zeros = torch.zeros_like(ttc_threshold)
        fresh = {key: zeros for key in REWARD_TERM_KEYS}
        fresh.update({keys.TTC_THRESHOLD: ttc_threshold, keys.HEADWAY_THRESHOLD: headway_threshold})
        if self.env_reward_key is not None:
            fresh[self.env_reward_key] = zeros
        for key, value in fresh.items():
            if key in THRESHOLD_KEYS:
                tensordict_reset.set(key, value)
            else:
                tensordict_reset.set(
                    key, keep_where_not_reset(key, value, tensordict, tensordict_reset)
                )
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        # The terms live in the observation spec: extra keys in the reward spec would break
        # ``env.reward_key`` and make RewardSum sum them too.
        shape = (*observation_spec.shape, 1)
        keys = [*REWARD_TERM_KEYS, *THRESHOLD_KEYS]
        if self.env_reward_key is not None:
            keys.append(self.env_reward_key)
        for key in keys:
            observation_spec[key] = Unbounded(
                shape=shape, dtype=torch.float32, device=observation_spec.device
            )
        return observation_spec

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        return reward_spec
