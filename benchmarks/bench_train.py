"""Training-loop frames/s beside the raw env steps/s of the same env, measured in one run.

    python benchmarks/bench_train.py                      # highway-fast-v0, full model
    python benchmarks/bench_train.py --frames 2000 --runs 3 env=highway
    python benchmarks/bench_train.py --num-envs 5        # also batched collection (env.num_envs=5)
    python benchmarks/bench_train.py --frames 25000 --stock-frames 1500 --num-envs 50

Prints medians over ``--runs`` runs, each with the stock and the fast simulation backend
(``env.fast_sim``), of: highway-env's ``gym.step`` with random actions, SafeLane's TorchRL env
(transforms included) with random actions, and the full training loop (collector, replay,
``updates_per_batch`` Double-DQN updates per batch). With stable-baselines3 installed
(``pip install -e ".[peers]"``), also the peer's training: highway-env's published SB3 DQN recipe
(``benchmarks/peer_sb3.py``) on the same env id with its default config, ``--frames`` steps of
``model.learn``. With ``--num-envs N``, also the TorchRL env and the loop collecting from N
simulations at once (fast simulation). ``--stock-frames M`` measures the stock simulation's
rows on ``M`` frames instead (the stock simulation is ~10-30x slower, so a long run of the fast
rows, e.g. one whose budget compiles the update, ``agent.compile: auto``, stays affordable); the
issue's target ratio, the loop over the SB3 recipe, compares fast rows only. The last lines give the issue's ratios: the (batched) fast
loop over the stock single-env loop, over its own TorchRL env, and over the SB3 recipe. The
measurements are interleaved so that load from other processes hits them
alike; compare the ratios.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import numpy as np  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from omegaconf import DictConfig, open_dict  # noqa: E402

from safelane.cli import fail, positive_int  # noqa: E402
from safelane.env import highway_config, make_env  # noqa: E402
from safelane.sim import make_highway  # noqa: E402
from safelane.trainer import train  # noqa: E402
from safelane.validation import ConfigError, validate_train_config  # noqa: E402

CONF = str(Path(__file__).resolve().parents[1] / "conf")


def gym_steps_per_second(cfg, steps: int, seed: int) -> float:
    env = make_highway(cfg.env.id, config=highway_config(cfg.env), fast_sim=cfg.env.fast_sim)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(env.action_space.n)))
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def torchrl_steps_per_second(cfg, steps: int, seed: int) -> float:
    """SafeLane's env with ``env.num_envs`` simulations (frames/s over all of them)."""
    num_envs = int(cfg.env.num_envs)
    env = make_env(cfg.env, cfg.reward, cfg.metrics, seed=seed, num_envs=num_envs)
    start = time.perf_counter()
    env.rollout(steps // num_envs, break_when_any_done=False)  # random actions, resets inside
    return steps // num_envs * num_envs / (time.perf_counter() - start)


def training_frames_per_second(cfg) -> float:
    with tempfile.TemporaryDirectory() as run_dir:
        return train(cfg, Path(run_dir))["fps"]


def sb3_frames_per_second(cfg, frames: int, seed: int) -> float:
    """highway-env's SB3 DQN recipe (benchmarks/peer_sb3.py) on ``cfg.env.id``, default config."""
    from peer_sb3 import make_recipe_env, make_recipe_model  # beside this script

    env = make_recipe_env(cfg.env.id, fast_sim=cfg.env.fast_sim)
    model = make_recipe_model(env, seed, verbose=0)
    start = time.perf_counter()
    model.learn(frames)
    return frames / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--frames", type=positive_int, default=1500, help="frames per measurement")
    parser.add_argument("--runs", type=positive_int, default=3)
    parser.add_argument(
        "--stock-frames",
        type=positive_int,
        default=None,
        help="frames per measurement of the stock simulation's rows (default: --frames)",
    )
    parser.add_argument(
        "--num-envs",
        type=positive_int,
        default=1,
        help="also measure the TorchRL env and the loop with env.num_envs=N (fast simulation)",
    )
    parser.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. env=highway")
    args = parser.parse_args()

    def overrides(frames: int) -> list[str]:  # a run of `frames`, then the user's overrides
        return [
            f"budget.total_frames={frames}",
            f"greedy_eval.interval_frames={10 * frames}",
            "greedy_eval.episodes=1",
            f"checkpoint.interval_frames={10 * frames}",
            "logger=none",
            "progress_bar=false",
            *args.overrides,
        ]

    stock_frames = args.stock_frames or args.frames
    with initialize_config_dir(CONF, version_base="1.3"):
        cfg = compose("config", overrides=overrides(args.frames))
        stock_cfg = compose("config", overrides=overrides(stock_frames))
    try:  # as train.py would: train() itself assumes a checked config
        validate_train_config(cfg)
        validate_train_config(stock_cfg)
        if args.num_envs > 1:
            validate_train_config(with_num_envs(cfg, args.num_envs))
    except ConfigError as error:
        fail(f"{error} (with --num-envs {args.num_envs})")
    backends = {"stock": False, "fast": True}
    measures = {
        "gym env.step": gym_steps_per_second,
        "SafeLane TorchRL env": torchrl_steps_per_second,
        "training loop": lambda c, frames, seed: training_frames_per_second(c),
    }
    if importlib.util.find_spec("stable_baselines3") is not None:
        measures["SB3 recipe training (peer)"] = sb3_frames_per_second
    results = {(m, b): [] for m in measures for b in backends}
    batched = f"num_envs={args.num_envs}"
    if args.num_envs > 1:  # the batched collection, fast simulation only
        for measure in ("SafeLane TorchRL env", "training loop"):
            results[(f"{measure}, {batched}", "fast")] = []
            measures[f"{measure}, {batched}"] = measures[measure]
    for run in range(args.runs):
        for (measure, backend), values in results.items():
            fast = backends[backend]
            config = with_backend(cfg if fast else stock_cfg, fast)
            if measure.endswith(batched) and args.num_envs > 1:
                config = with_num_envs(config, args.num_envs)
            values.append(measures[measure](config, args.frames if fast else stock_frames, run))
    raw = statistics.median(results[("gym env.step", "stock")])
    frames = f"{args.frames} frames" + (
        f" ({stock_frames} for the stock rows)" if stock_frames != args.frames else ""
    )
    print(
        f"\n{cfg.env.id}, {frames} x {args.runs} runs, "
        f"{cfg.budget.updates_per_batch} updates per {cfg.budget.frames_per_batch} frames"
    )
    print("| what | simulation | median frames/s | runs | ratio to stock gym env.step |")
    print("|---|---|---:|---|---:|")
    for (measure, backend), values in results.items():
        median = statistics.median(values)
        runs = ", ".join(f"{v:.1f}" for v in values)
        print(f"| {measure} | {backend} | {median:.1f} | {runs} | {median / raw:.2f} |")
    for measure in measures:
        if (measure, "stock") in results:
            fast = statistics.median(results[(measure, "fast")])
            stock = statistics.median(results[(measure, "stock")])
            print(f"{measure}: fast/stock = {fast / stock:.2f}x")
    loop = "training loop" if args.num_envs == 1 else f"training loop, {batched}"
    env = "SafeLane TorchRL env" if args.num_envs == 1 else f"SafeLane TorchRL env, {batched}"
    best = statistics.median(results[(loop, "fast")])
    print(
        f"{loop} (fast) / training loop (stock, one env) = "
        f"{best / statistics.median(results[('training loop', 'stock')]):.2f}x; "
        f"/ its TorchRL env (random actions) = {best / statistics.median(results[(env, 'fast')]):.2f}x"
    )
    peer = "SB3 recipe training (peer)"
    if peer in measures:
        print(
            f"{loop} (fast) / {peer} (fast) = "
            f"{best / statistics.median(results[(peer, 'fast')]):.2f}x"
        )
    else:
        print(f"{peer}: not measured, pip install -e '.[peers]'")


def with_num_envs(cfg: DictConfig, num_envs: int) -> DictConfig:
    cfg = cfg.copy()
    with open_dict(cfg):
        cfg.env.num_envs = num_envs
    return cfg


def with_backend(cfg: DictConfig, fast_sim: bool) -> DictConfig:
    cfg = cfg.copy()
    with open_dict(cfg):
        cfg.env.fast_sim = fast_sim
    return cfg


if __name__ == "__main__":
    main()
