"""Benchmark env steps/s of stock highway-env vs the safelane fast simulation backend.

Usage::

    python benchmarks/bench_env.py [--runs 3] [--steps 30] [--scenarios v0,v0-lateral,fast-v0,v0-80,v0-120]

Each run resets both envs with the same seed and plays the same random actions (restarting the
episode when it ends). The stock and fast runs of a scenario alternate, so that background load
affects both alike. Medians over runs are printed as a Markdown table with the ratio fast/stock.
"""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import argparse
import platform
import statistics
import sys
import time

import highway_env
import numpy as np

from safelane.cli import positive_int
from safelane.sim import fast_sim_exact, make_highway

LATERAL = {"type": "DiscreteMetaAction", "longitudinal": False}

# key -> (label, env id, config, steps multiplier: cheap scenarios get more steps)
SCENARIOS: dict[str, tuple[str, str, dict, float]] = {
    "v0": ("highway-v0 (5 actions)", "highway-v0", {}, 1.0),
    "v0-lateral": ("highway-v0 (3 lateral actions)", "highway-v0", {"action": LATERAL}, 1.0),
    "fast-v0": ("highway-fast-v0", "highway-fast-v0", {}, 8.0),
    "v0-80": ("highway-v0, 80 vehicles", "highway-v0", {"vehicles_count": 80}, 0.5),
    "v0-120": ("highway-v0, 120 vehicles", "highway-v0", {"vehicles_count": 120}, 0.35),
}


def steps_per_second(env_id: str, config: dict, fast: bool, steps: int, seed: int) -> float:
    env = make_highway(env_id, config, fast_sim=fast)
    env.reset(seed=seed)
    n_actions = int(env.action_space.n)
    rng = np.random.default_rng(seed)
    elapsed = 0.0
    for _ in range(steps):
        action = int(rng.integers(n_actions))
        t0 = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        elapsed += time.perf_counter() - t0
        if terminated or truncated:  # resets are not timed
            env.reset(seed=int(rng.integers(2**31)))
    env.close()
    return steps / elapsed


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--runs", type=positive_int, default=3, help="runs per scenario and backend"
    )
    parser.add_argument(
        "--steps",
        type=positive_int,
        default=30,
        help="env steps per run for highway-v0 (scaled per scenario)",
    )
    parser.add_argument(
        "--scenarios",
        default=",".join(SCENARIOS),
        help="comma-separated subset of: " + ",".join(SCENARIOS),
    )
    args = parser.parse_args(argv)
    names = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        parser.error(f"unknown scenarios {unknown}")

    print(
        f"highway-env {highway_env.__version__} (fast backend exact: {fast_sim_exact()}), "
        f"numpy {np.__version__}, Python {platform.python_version()}, {platform.processor() or platform.machine()}"
    )
    print(f"runs={args.runs}, steps={args.steps} (x scenario multiplier); medians of env steps/s\n")
    rows = []
    for name in names:
        label, env_id, config, mult = SCENARIOS[name]
        steps = max(3, round(args.steps * mult))
        stock, fast = [], []
        for run in range(args.runs):
            stock.append(steps_per_second(env_id, config, False, steps, seed=run))
            fast.append(steps_per_second(env_id, config, True, steps, seed=run))
        s, f = statistics.median(stock), statistics.median(fast)
        rows.append((label, steps, s, f, f / s))
        print(f"  done: {label}", file=sys.stderr, flush=True)

    print("| scenario | steps/run | stock steps/s | fast steps/s | fast/stock |")
    print("|---|---:|---:|---:|---:|")
    for name, steps, s, f, ratio in rows:
        print(f"| {name} | {steps} | {s:.1f} | {f:.1f} | {ratio:.1f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
