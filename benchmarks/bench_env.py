"""Benchmark env steps/s of stock highway-env vs the safelane fast simulation backend.

Usage::

    python benchmarks/bench_env.py [--runs 3] [--steps 30] [--scenarios v0,v0-lateral,v0-idm,fast-v0,v0-80,v0-120]
    python benchmarks/bench_env.py --batched 16     # also N fast envs stepped as one array program
    python benchmarks/bench_env.py --resets 20      # also seeded resets/s

Each run resets both envs with the same seed and plays the same random actions (restarting the
episode when it ends). The stock and fast runs of a scenario alternate, so that background load
affects both alike. Medians over runs are printed as a Markdown table with the ratio fast/stock.
``v0-idm`` is the env that ``env=highway`` trains on: the 3 lateral actions and an ego that drives
its speed with IDM (``env.longitudinal: idm``).
With ``--batched N``, also ``N`` fast envs whose roads step together
(:func:`safelane.sim.simulate_together`, what ``env.num_envs=N`` runs), as env steps/s over all of
them, and its ratio to stock. With ``--resets N``, also seeded resets/s (``N`` per run): stock, fast,
and fast with the stock vehicle placement (:mod:`safelane.sim.scene` off), alternating.
"""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import argparse
import contextlib
import platform
import statistics
import sys
import time
from unittest import mock

import highway_env
import numpy as np

from safelane.cli import positive_int
from safelane.sim import fast_sim_exact, make_highway, scene, simulate_together

LATERAL = {"type": "DiscreteMetaAction", "longitudinal": False}
#: scenarios whose ego drives its speed with IDM (``env.longitudinal: idm``, what ``env=highway``
#: trains with) towards this desired speed (``env.idm_target_speed``)
IDM_EGO = {"v0-idm": 30.0}

# key -> (label, env id, config, steps multiplier: cheap scenarios get more steps)
SCENARIOS: dict[str, tuple[str, str, dict, float]] = {
    "v0": ("highway-v0 (5 actions)", "highway-v0", {}, 1.0),
    "v0-lateral": ("highway-v0 (3 lateral actions)", "highway-v0", {"action": LATERAL}, 1.0),
    "v0-idm": ("highway-v0 (3 lateral actions, IDM ego)", "highway-v0", {"action": LATERAL}, 1.0),
    "fast-v0": ("highway-fast-v0", "highway-fast-v0", {}, 8.0),
    "v0-80": ("highway-v0, 80 vehicles", "highway-v0", {"vehicles_count": 80}, 0.5),
    "v0-120": ("highway-v0, 120 vehicles", "highway-v0", {"vehicles_count": 120}, 0.35),
}


def steps_per_second(
    env_id: str, config: dict, fast: bool, steps: int, seed: int, idm: float | None = None
) -> float:
    env = make_highway(env_id, config, fast_sim=fast, idm_target_speed=idm)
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


def batched_steps_per_second(
    env_id: str, config: dict, n: int, steps: int, seed: int, idm: float | None = None
) -> float:
    """Env steps/s of ``n`` fast envs stepped together (``steps`` batched steps; resets untimed)."""
    envs = [make_highway(env_id, config, fast_sim=True, idm_target_speed=idm) for _ in range(n)]
    for k, env in enumerate(envs):
        env.reset(seed=seed * 1000 + k)
    n_actions = int(envs[0].action_space.n)
    rng = np.random.default_rng(seed)
    elapsed = 0.0
    for _ in range(steps):
        actions = [int(a) for a in rng.integers(n_actions, size=n)]
        t0 = time.perf_counter()
        simulate_together(envs, actions)
        outs = [env.step(a) for env, a in zip(envs, actions, strict=True)]
        elapsed += time.perf_counter() - t0
        for env, (_, _, terminated, truncated, _) in zip(envs, outs, strict=True):
            if terminated or truncated:
                env.reset(seed=int(rng.integers(2**31)))
    for env in envs:
        env.close()
    return n * steps / elapsed


def resets_per_second(env_id: str, config: dict, backend: str, resets: int, seed: int) -> float:
    """Seeded resets/s of one env (``backend``: stock, fast, or fast_stock_placement)."""
    env = make_highway(env_id, config, fast_sim=backend != "stock")
    placement = (
        mock.patch.object(scene, "transcribed", lambda *_: False)
        if backend == "fast_stock_placement"
        else contextlib.nullcontext()
    )
    with placement:
        t0 = time.perf_counter()
        for k in range(resets):
            env.reset(seed=seed * 1000 + k)
        elapsed = time.perf_counter() - t0
    env.close()
    return resets / elapsed


RESET_BACKENDS = ("stock", "fast", "fast_stock_placement")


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
    parser.add_argument(
        "--batched",
        type=positive_int,
        default=None,
        help="also N fast envs stepped as one array program",
    )
    parser.add_argument(
        "--resets",
        type=positive_int,
        default=None,
        help="also N seeded resets per run: stock, fast, fast with the stock vehicle placement",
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
        stock, fast, batched = [], [], []
        idm = IDM_EGO.get(name)
        for run in range(args.runs):
            stock.append(steps_per_second(env_id, config, False, steps, seed=run, idm=idm))
            fast.append(steps_per_second(env_id, config, True, steps, seed=run, idm=idm))
            if args.batched:
                batched.append(
                    batched_steps_per_second(env_id, config, args.batched, steps, seed=run, idm=idm)
                )
        s, f = statistics.median(stock), statistics.median(fast)
        b = statistics.median(batched) if batched else None
        rows.append((label, steps, s, f, f / s, b))
        print(f"  done: {label}", file=sys.stderr, flush=True)

    n = args.batched
    head = "| scenario | steps/run | stock steps/s | fast steps/s | fast/stock |"
    rule = "|---|---:|---:|---:|---:|"
    if n:
        head += f" fast x{n} steps/s | fast x{n}/stock |"
        rule += "---:|---:|"
    print(head)
    print(rule)
    for name, steps, s, f, ratio, b in rows:
        line = f"| {name} | {steps} | {s:.1f} | {f:.1f} | {ratio:.1f}x |"
        if n:
            line += f" {b:.1f} | {b / s:.1f}x |"
        print(line)
    if args.resets:
        print(
            "\n| scenario | resets/run | stock resets/s | fast resets/s | fast, stock placement "
            "resets/s | fast/stock | fast / fast with stock placement |"
        )
        print("|---|---:|---:|---:|---:|---:|---:|")
        for name in names:
            label, env_id, config, _ = SCENARIOS[name]
            runs = {backend: [] for backend in RESET_BACKENDS}
            for run in range(args.runs):
                for backend in RESET_BACKENDS:
                    runs[backend].append(
                        resets_per_second(env_id, config, backend, args.resets, seed=run)
                    )
            st, fa, fs = (statistics.median(runs[b]) for b in RESET_BACKENDS)
            print(
                f"| {label} | {args.resets} | {st:.1f} | {fa:.1f} | {fs:.1f} | {fa / st:.2f}x | "
                f"{fa / fs:.2f}x |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
