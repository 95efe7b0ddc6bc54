"""Training-loop frames/s beside the raw env steps/s of the same env, measured in one run.

    python benchmarks/bench_train.py                      # highway-fast-v0, full model
    python benchmarks/bench_train.py --frames 2000 --runs 3 env=highway

Prints medians over ``--runs`` runs of: stock highway-env ``gym.step`` with random actions,
SafeLane's TorchRL env (transforms included) with random actions, and the full training loop
(collector, replay, ``updates_per_batch`` Double-DQN updates per batch).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402

from safelane.env import highway_config, make_env  # noqa: E402
from safelane.trainer import train  # noqa: E402

CONF = str(Path(__file__).resolve().parents[1] / "conf")


def gym_steps_per_second(cfg, steps: int, seed: int) -> float:
    env = gym.make(cfg.env.id, config=highway_config(cfg.env))
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def torchrl_steps_per_second(cfg, steps: int, seed: int) -> float:
    env = make_env(cfg.env, cfg.reward, seed=seed, metrics_cfg=cfg.metrics)
    start = time.perf_counter()
    env.rollout(steps, break_when_any_done=False)  # random actions, resets inside
    return steps / (time.perf_counter() - start)


def training_frames_per_second(cfg) -> float:
    with tempfile.TemporaryDirectory() as run_dir:
        return train(cfg, Path(run_dir))["fps"]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--frames", type=int, default=1500, help="frames per measurement")
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. env=highway")
    args = parser.parse_args()
    overrides = [
        f"budget.total_frames={args.frames}",
        f"eval.interval_frames={10 * args.frames}",
        "eval.episodes=1",
        f"checkpoint.interval_frames={10 * args.frames}",
        "logger=none",
        "progress_bar=false",
        *args.overrides,
    ]
    with initialize_config_dir(CONF, version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    results = {
        "gym env.step (stock highway-env)": [],
        "SafeLane TorchRL env": [],
        "training loop": [],
    }
    for run in range(args.runs):
        results["gym env.step (stock highway-env)"].append(
            gym_steps_per_second(cfg, args.frames, run)
        )
        results["SafeLane TorchRL env"].append(torchrl_steps_per_second(cfg, args.frames, run))
        results["training loop"].append(training_frames_per_second(cfg))
    raw = statistics.median(results["gym env.step (stock highway-env)"])
    print(
        f"\n{cfg.env.id}, {args.frames} frames x {args.runs} runs, "
        f"{cfg.budget.updates_per_batch} updates per {cfg.budget.frames_per_batch} frames"
    )
    print("| what | median frames/s | runs | ratio to raw env |")
    print("|---|---|---|---|")
    for name, values in results.items():
        median = statistics.median(values)
        runs = ", ".join(f"{v:.1f}" for v in values)
        print(f"| {name} | {median:.1f} | {runs} | {median / raw:.2f} |")


if __name__ == "__main__":
    main()
