"""Live check of SafetyFeatures' leader against highway-env's own ``Road.neighbour_vehicles``.

Usage::

    python benchmarks/check_lane_membership.py [--steps 2000] [--lanes 3,4] [--seed 0]
        [--random 0.5] [--policy-frequency 1] [--examples 0]

Drives highway-fast-v0 (SafeLane's observation config and 3 lateral actions) with mixed actions:
at each step a uniformly random action with probability ``--random``, else the decision of
highway-env's own MOBIL model for the ego (SafeLane's ``MobilPolicy``, which keeps the lane unless
MOBIL says otherwise). After each step it asks highway-env for the ego's leader in the ego's lane
(``ego.lane_index``) and in its target lane (``ego.target_lane_index``), and computes that leader's
TTC (bumper-to-bumper gap, vehicle length 5 m, over the closing speed of the x velocities; a gap of
0 or less is a TTC of 0). A step is *missed* when highway-env's leader is closer than
``--ttc`` seconds and SafeLane's ``time_to_collision`` (from the Kinematics observation of the same
step) is not. The steps are split evenly between the lane counts; each episode is seeded.
"""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import argparse
import math
from dataclasses import dataclass, field

import numpy as np
import torch
from highway_env.road.road import Road
from torchrl.envs import GymWrapper

from safelane.cli import positive_int
from safelane.env import ACTION_SETS
from safelane.evaluation.policies import MobilPolicy
from safelane.sim import make_highway
from safelane.transforms import KINEMATICS_OBSERVATION, SafetyFeatures

VEHICLE_LENGTH = 5.0  # highway-env's Vehicle.LENGTH


@dataclass
class Counts:
    steps: int = 0
    highway_short: int = 0  # highway-env's leader (ego or target lane) TTC below the threshold
    missed: int = 0  # ... and SafeLane's TTC at or above it
    false_alarms: int = 0  # SafeLane's TTC below the threshold, highway-env's leaders' not
    crash_steps: int = 0
    crash_ttc_at_or_above: int = 0  # crash steps whose reported TTC is at or above the threshold
    missed_examples: list = field(default_factory=list)

    def add(self, other: Counts) -> None:
        for name in (
            "steps",
            "highway_short",
            "missed",
            "false_alarms",
            "crash_steps",
            "crash_ttc_at_or_above",
        ):
            setattr(self, name, getattr(self, name) + getattr(other, name))
        self.missed_examples += other.missed_examples


def highway_leader_ttc(road, ego, lane_index) -> float:
    """TTC to highway-env's leader of ``ego`` in ``lane_index`` (inf when none or not closing)."""
    leader, _ = Road.neighbour_vehicles(road, ego, lane_index)  # highway-env's own method
    if leader is None:
        return math.inf
    lane = road.network.get_lane(lane_index)
    gap = (
        lane.local_coordinates(leader.position)[0]
        - lane.local_coordinates(ego.position)[0]
        - VEHICLE_LENGTH
    )
    if gap <= 0:
        return 0.0
    closing = float(ego.velocity[0] - leader.velocity[0])
    return gap / closing if closing > 0 else math.inf


def check(
    lanes_count: int,
    steps: int,
    seed: int = 0,
    random_probability: float = 0.5,
    ttc_threshold: float = 2.0,
    vehicles_density: float = 1.0,
    policy_frequency: int = 1,
) -> Counts:
    """Runs ``steps`` live steps on ``lanes_count`` lanes and counts agreements (see module doc)."""
    config = {
        "observation": KINEMATICS_OBSERVATION,
        "action": dict(ACTION_SETS["lateral"]),
        "lanes_count": lanes_count,
        "vehicles_density": vehicles_density,
        "policy_frequency": policy_frequency,
    }
    gym_env = make_highway("highway-fast-v0", config=config, fast_sim=True)
    mobil = MobilPolicy(GymWrapper(gym_env))
    features = SafetyFeatures(lanes_count=lanes_count)
    rng = np.random.default_rng(seed)
    counts = Counts()
    observation, _ = gym_env.reset(seed=int(rng.integers(2**31)))
    while counts.steps < steps:
        if rng.random() < random_probability:
            action = int(rng.integers(gym_env.action_space.n))
        else:
            action = mobil.decide()
        observation, _, terminated, truncated, info = gym_env.step(action)
        highway = gym_env.unwrapped
        road, ego = highway.road, highway.vehicle
        highway_ttc = min(
            highway_leader_ttc(road, ego, lane) for lane in {ego.lane_index, ego.target_lane_index}
        )
        values = features.observation_features(torch.as_tensor(observation))
        ttc = float(values["time_to_collision"])
        counts.steps += 1
        if highway_ttc < ttc_threshold:
            counts.highway_short += 1
            if ttc >= ttc_threshold:
                counts.missed += 1
                counts.missed_examples.append(
                    (lanes_count, counts.steps, highway_ttc, ttc, observation[:3].round(2))
                )
        elif ttc < ttc_threshold:
            counts.false_alarms += 1
        if info["crashed"]:
            counts.crash_steps += 1
            counts.crash_ttc_at_or_above += int(ttc >= ttc_threshold)
        if terminated or truncated:
            observation, _ = gym_env.reset(seed=int(rng.integers(2**31)))
    gym_env.close()
    return counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--steps", type=positive_int, default=2000, help="steps in all (split over lanes)"
    )
    parser.add_argument("--lanes", default="3,4", help="lane counts, comma-separated")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--random", type=float, default=0.5, help="probability of a random action")
    parser.add_argument("--ttc", type=float, default=2.0, help="TTC threshold (s)")
    parser.add_argument(
        "--policy-frequency",
        type=positive_int,
        default=1,
        help="decisions per second (highway-fast-v0: 1)",
    )
    parser.add_argument("--examples", type=int, default=0, help="print this many missed steps")
    args = parser.parse_args(argv)
    lanes = [int(n) for n in args.lanes.split(",")]
    total = Counts()
    for i, n in enumerate(lanes):
        share = args.steps // len(lanes) + (1 if i < args.steps % len(lanes) else 0)
        counts = check(
            n,
            share,
            seed=args.seed + i,
            random_probability=args.random,
            ttc_threshold=args.ttc,
            policy_frequency=args.policy_frequency,
        )
        print(
            f"{n} lanes: {counts.steps} steps, {counts.missed} of {counts.highway_short} missed, "
            f"{counts.crash_ttc_at_or_above} of {counts.crash_steps} crash steps with TTC >= {args.ttc:g} s"
        )
        total.add(counts)
    print(f"steps checked: {total.steps}")
    print(
        f"steps where highway-env's leader TTC < {args.ttc:g} s but SafeLane's >= {args.ttc:g} s: "
        f"{total.missed} of {total.highway_short}"
    )
    print(
        f"crash steps whose reported TTC >= {args.ttc:g} s: "
        f"{total.crash_ttc_at_or_above} of {total.crash_steps}"
    )
    print(
        f"steps where SafeLane's TTC < {args.ttc:g} s but highway-env's leaders' >= {args.ttc:g} s: "
        f"{total.false_alarms}"
    )
    for example in total.missed_examples[: args.examples]:
        print("missed:", example)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
