"""Replay one episode of a saved agent step by step: the ego, its shield's mask and action, and
the cars near it, to see how a crash on a selection seed came about.

Usage::

    python benchmarks/replay_episode.py <agent file> <seed> [--scenario highway-v0] [--range 40]

Drives the file's policy greedily, with its own shield, on the named evaluation scenario (stock
highway-env traffic, the fast simulation: the same episodes as ``evaluate.py``'s rows of that
seed). At each decision it prints the ego (x, y, speed, heading, lane, target lane), the shield's
mask, the action, and every car within ``--range`` metres along the road; at the end, which cars
crashed. The evaluation seeds (the first 1,000 from ``conf/eval/default.yaml``'s ``seed_base``) are refused:
never inspect the episodes the headline is measured on.
"""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import argparse  # noqa: E402
from pathlib import Path  # noqa: E402

import torch  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402
from torchrl.envs import ExplorationType, set_exploration_type  # noqa: E402
from torchrl.envs.utils import step_mdp  # noqa: E402

from safelane import load_env, load_policy  # noqa: E402
from safelane.checkpoint import CheckpointError  # noqa: E402
from safelane.cli import fail  # noqa: E402
from safelane.torchrl_access import gym_env  # noqa: E402

_SEED_BASE = OmegaConf.load(
    Path(__file__).resolve().parents[1] / "conf/eval/default.yaml"
).seed_base
EVALUATION_SEEDS = range(_SEED_BASE, _SEED_BASE + 1_000)  # the default evaluation's seeds
ACTIONS = ("LEFT", "IDLE", "RIGHT")


def describe(vehicle, ego) -> str:
    return (
        f"dx={vehicle.position[0] - ego.position[0]:+6.1f} y={vehicle.position[1]:5.2f} "
        f"v={vehicle.speed:5.2f} h={vehicle.heading:+.3f} lane={vehicle.lane_index[2]} "
        f"target={vehicle.target_lane_index[2]}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("agent", help="an agent file (checkpoint_<frames>.pt or agents/<name>.pt)")
    parser.add_argument("seed", type=int, help="the episode's seed (a selection seed)")
    parser.add_argument("--scenario", default="highway-v0")
    parser.add_argument("--range", type=float, default=40.0, help="[m] cars printed around the ego")
    args = parser.parse_args()
    if args.seed in EVALUATION_SEEDS:
        fail(f"seed {args.seed} is an evaluation seed: replay selection seeds only")
    try:
        policy = load_policy(args.agent)
        env = load_env(args.agent, scenario=args.scenario, fast_sim=True)
    except (CheckpointError, OSError, ValueError) as error:
        fail(error)
    env.set_seed(args.seed)
    highway = gym_env(env).unwrapped
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for t in range(10_000):
            ego = highway.vehicle
            td = policy(td)
            action = ACTIONS[int(td["action"].argmax())]
            mask = td["action_mask"].int().tolist()
            print(f"t={t} ego {describe(ego, ego)} mask={mask} action={action}")
            near = [
                v
                for v in highway.road.vehicles
                if v is not ego and abs(v.position[0] - ego.position[0]) < args.range
            ]
            for v in sorted(near, key=lambda v: v.position[0]):
                print(f"    {describe(v, ego)}")
            td = env.step(td)
            if td["next", "done"].any():
                break
            td = step_mdp(td)
    ego = highway.vehicle
    crashed = [describe(v, ego) for v in highway.road.vehicles if v.crashed and v is not ego]
    print(f"end after {t + 1} decisions; ego crashed: {ego.crashed}; with: {crashed}")
    env.close()


if __name__ == "__main__":
    main()
