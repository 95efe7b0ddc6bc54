"""How fast can an ego that sees the future drive highway-v0's traffic without a crash?

Usage::

    python benchmarks/lookahead_ceiling.py [--seed-base 3000000] [--episodes 30] [--depth 3]
        [--horizon 8] [--objective distance] [--time-gap 1.5] [--acceleration-exponent 4]

A diagnostic of issue #21's speed target, not an agent: the episodes of ``evaluate.py`` with
``eval.seed_base=<seed base>`` on SafeLane's highway-v0 env (``conf/env/highway.yaml``: stock
traffic, the 3 lateral actions, the ego's speed by IDM), driven by an exact lookahead. Before each
decision it copies the whole simulation (``copy.deepcopy`` of highway-env's env, as rl-agents'
planners do) and tries every sequence of ``--depth`` lane decisions, each followed by keeping
the lane up to ``--horizon`` decisions: a sequence that crashes scores -1e6, the others the
distance the ego gains (``--objective distance``) or the native reward they earn (``return``).
It takes the best sequence's first decision (ties go to keep lane, then left, then right). The
copies step the same simulation with its own random stream, so the planner knows exactly how
the traffic will react to each decision within the horizon.

``--time-gap`` sets the ego's IDM time gap as ``env.idm_time_gap`` does (``IDMVehicle.TIME_WANTED``,
1.5 s in highway-env; on the ego alone, not the traffic), to see how far a closer-following ego
would get; ``--acceleration-exponent`` its IDM exponent as ``env.idm_acceleration_exponent``
does (``DELTA``, 4 in highway-env).

Prints each episode (collision, native return, mean speed, lane changes, the steps with a time
headway under 1 s as ``evaluate.py``'s ``unsafe_headway_1s`` counts them) and the means; the
per-episode figures of ``evaluate.py``'s ``rule_keep_lane`` on the same seeds are what
``--depth 0`` (always keep lane) prints.
"""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import argparse
import copy
import itertools
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from safelane.cli import positive_int
from safelane.env import make_gym_env
from safelane.transforms import keys
from safelane.transforms.safety_features import SafetyFeatures

LEFT, KEEP, RIGHT = 0, 1, 2  # highway-env's lateral meta-actions
ENV_CONFIG = Path(__file__).resolve().parents[1] / "conf" / "env" / "highway.yaml"
CRASH_SCORE = -1e6


def sequence_score(simulation, decisions, horizon: int, objective: str) -> float:
    """Steps a copy of the simulation through ``decisions``, then keeps the lane up to
    ``horizon`` decisions in all."""
    start, earned = simulation.vehicle.position[0], 0.0
    for t in range(horizon):
        _, reward, terminated, truncated, info = simulation.step(
            decisions[t] if t < len(decisions) else KEEP
        )
        if info["crashed"]:
            return CRASH_SCORE + t  # a later crash is less bad
        earned += reward
        if terminated or truncated:
            break
    return simulation.vehicle.position[0] - start if objective == "distance" else earned


def decide(env, depth: int, horizon: int, objective: str) -> int:
    if depth == 0:
        return KEEP
    best_score, best = -np.inf, KEEP
    for decisions in itertools.product((KEEP, LEFT, RIGHT), repeat=depth):
        score = sequence_score(copy.deepcopy(env.unwrapped), decisions, horizon, objective)
        if score > best_score + 1e-9:
            best_score, best = score, decisions[0]
    return best


def episode(
    seed: int,
    depth: int,
    horizon: int,
    objective: str,
    time_gap: float | None = None,
    acceleration_exponent: float | None = None,
) -> dict[str, float]:
    # None: highway-env's
    overrides = {
        "fast_sim": True,
        "idm_time_gap": time_gap,
        "idm_acceleration_exponent": acceleration_exponent,
    }
    env_cfg = OmegaConf.merge(OmegaConf.load(ENV_CONFIG), overrides)
    env = make_gym_env(env_cfg)
    # the metrics' features (evaluate.py's safety features, default thresholds: headway < 1 s)
    features = SafetyFeatures(lanes_count=int(env_cfg.lanes_count), **dict(env_cfg.features))
    env.reset(seed=seed)
    env.reset()  # evaluate.py's episode: TorchRL's set_seed resets with the seed, its rollout again
    native_return, speeds, crashed, lane_changes, short_headway = 0.0, [], False, 0, 0
    for _ in range(int(env.unwrapped.config["duration"])):
        decision = decide(env, depth, horizon, objective)
        lane_changes += decision != KEEP
        observation, reward, terminated, truncated, info = env.step(decision)
        observed = features.observation_features(torch.as_tensor(observation))
        short_headway += int(observed[keys.TIME_HEADWAY].item() < 1.0)
        native_return += reward
        speeds.append(info["speed"])
        crashed |= bool(info["crashed"])
        if terminated or truncated:
            break
    env.close()
    return {
        "collision": float(crashed),
        "native_return": native_return,
        "mean_speed": float(np.mean(speeds)),
        "lane_changes": float(lane_changes),
        "unsafe_headway_1s": float(short_headway),
        "steps": float(len(speeds)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--seed-base", type=int, default=3_000_000)
    parser.add_argument("--episodes", type=positive_int, default=30)
    parser.add_argument("--depth", type=int, default=3, help="lane decisions searched (0: keep)")
    parser.add_argument("--horizon", type=positive_int, default=8, help="decisions looked ahead")
    parser.add_argument("--objective", choices=("distance", "return"), default="distance")
    parser.add_argument(
        "--time-gap", type=float, default=None, help="the ego's IDM time gap [s] (default: 1.5)"
    )
    parser.add_argument(
        "--acceleration-exponent",
        type=float,
        default=None,
        help="the ego's IDM exponent DELTA (default: 4)",
    )
    args = parser.parse_args()
    if not 0 <= args.depth <= args.horizon:
        parser.error(f"--depth {args.depth} must be in [0, --horizon {args.horizon}]")
    if args.time_gap is not None and not args.time_gap > 0:
        parser.error(f"--time-gap {args.time_gap} must be > 0")
    if args.acceleration_exponent is not None and not args.acceleration_exponent > 0:
        parser.error(f"--acceleration-exponent {args.acceleration_exponent} must be > 0")
    rows = []
    for seed in range(args.seed_base, args.seed_base + args.episodes):
        start = time.perf_counter()
        row = episode(
            seed,
            args.depth,
            args.horizon,
            args.objective,
            args.time_gap,
            args.acceleration_exponent,
        )
        rows.append(row)
        print(
            f"seed {seed}: collision {row['collision']:.0f}, native return "
            f"{row['native_return']:.2f}, mean speed {row['mean_speed']:.2f} m/s, lane changes "
            f"{row['lane_changes']:.0f}, headway < 1 s {row['unsafe_headway_1s']:.0f}, "
            f"{row['steps']:.0f} steps "
            f"({time.perf_counter() - start:.0f} s)",
            flush=True,
        )
    means = {key: np.mean([row[key] for row in rows]) for key in rows[0]}
    print(
        f"{len(rows)} episodes (depth {args.depth}, horizon {args.horizon}, {args.objective}): "
        f"collisions {int(sum(row['collision'] for row in rows))}, native return "
        f"{means['native_return']:.2f}, mean speed {means['mean_speed']:.2f} m/s, lane changes "
        f"{means['lane_changes']:.2f}, headway < 1 s {means['unsafe_headway_1s']:.2f} steps"
    )


if __name__ == "__main__":
    main()
