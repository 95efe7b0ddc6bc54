"""The peer: highway-env's published stable-baselines3 DQN recipe, trained for SafeLane's evaluation.

    pip install -e ".[peers]"                        # stable-baselines3
    python benchmarks/peer_sb3.py --seed 0 --out outputs/peers/sb3_dqn/seed0
    python evaluate.py peers=[outputs/peers/sb3_dqn/seed0/model.zip]

Trains highway-env's ``scripts/sb3_highway_dqn.py`` unchanged: ``gym.make("highway-fast-v0")``
with its default config (the Kinematics observation with highway-env's default normalisation,
the 5 meta-actions, the stock simulation and reward), ``DQN("MlpPolicy", ...)`` with the
published hyperparameters (:data:`RECIPE`), ``model.learn(--steps)``; the model and the env are
seeded with ``--seed``. Writes into ``--out``:

- ``model.zip``: the SB3 model (``DQN.load``);
- ``peer.json``: what ``evaluate.py peers=[...]`` needs to drive it through the same episodes as
  SafeLane's agents (:mod:`safelane.evaluation.peers`): the SafeLane env config that builds the
  env it was trained on (``env.actions=meta``, ``env.longitudinal=fixed``: the 5 meta-actions and
  highway-env's own speed control; checked against the stock env's config), the observation
  config the policy computes from the simulator, the training seed, the recipe and the run time.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

import gymnasium as gym  # noqa: E402
import highway_env  # noqa: E402, F401  (registers the envs)
import torch  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from omegaconf import OmegaConf  # noqa: E402

from safelane.cli import positive_int  # noqa: E402
from safelane.env import TRAFFIC_KEYS, highway_config  # noqa: E402
from safelane.sim import make_highway  # noqa: E402

# stable-baselines3 is optional (pip install -e ".[peers]"): imported where the peer is built

ENV_ID = "highway-fast-v0"
#: The env config group (``conf/env/``) of each env id the recipe may be trained on.
ENV_GROUPS = {"highway-fast-v0": "highway_fast", "highway-v0": "highway"}
#: highway-env's scripts/sb3_highway_dqn.py, ``DQN("MlpPolicy", env, **RECIPE)``.
RECIPE = {
    "policy_kwargs": {"net_arch": [256, 256]},
    "learning_rate": 5e-4,
    "buffer_size": 15000,
    "learning_starts": 200,
    "batch_size": 32,
    "gamma": 0.8,
    "train_freq": 1,
    "gradient_steps": 1,
    "target_update_interval": 50,
}
STEPS = int(2e4)  # model.learn(int(2e4))
#: The env keys the SafeLane env config must give the same values as the stock env's config.
MATCHED_KEYS = (*TRAFFIC_KEYS, "action")


def make_recipe_env(env_id: str = ENV_ID, fast_sim: bool = False):
    """The recipe's env: highway-env's ``gym.make(env_id)``, default config; ``fast_sim``: the
    same env on SafeLane's accelerated simulation, bit-identical to the stock one (:mod:`safelane.sim`)."""
    if not fast_sim:
        return gym.make(env_id)
    return make_highway(env_id, fast_sim=True)


def make_recipe_model(env, seed: int, verbose: int = 1):
    """``DQN("MlpPolicy", env, **RECIPE)``, seeded (model, env and action space)."""
    from stable_baselines3 import DQN

    return DQN("MlpPolicy", env, seed=int(seed), verbose=verbose, **RECIPE)


def safelane_env_config(env_id: str, stock_config: dict) -> dict:
    """SafeLane's env config that builds the stock env the recipe trained on: the env id's config
    group with the 5 meta-actions and highway-env's own (fixed target-speed) longitudinal control.
    Raises if a key of :data:`MATCHED_KEYS` differs from the stock env's."""

    conf = str(Path(__file__).resolve().parents[1] / "conf")
    overrides = [f"env={ENV_GROUPS[env_id]}", "env.actions=meta", "env.longitudinal=fixed"]
    with initialize_config_dir(conf, version_base="1.3"):
        cfg = compose("config", overrides=overrides)
    config = OmegaConf.to_container(cfg, resolve=True)
    ours = highway_config(config["env"])
    differ = [key for key in MATCHED_KEYS if ours[key] != stock_config[key]]
    if differ:
        raise RuntimeError(
            f"SafeLane's env config differs from stock {env_id} in {differ}: "
            f"{[ours[k] for k in differ]} vs {[stock_config[k] for k in differ]}"
        )
    return {"env": config["env"], "reward": config["reward"]}


def train_peer(
    seed: int,
    steps: int,
    out: str | Path,
    env_id: str = ENV_ID,
    verbose: int = 1,
    fast_sim: bool = False,
):
    """Trains the recipe, writes ``model.zip`` and ``peer.json`` into ``out``; returns the
    ``peer.json`` content."""
    import stable_baselines3

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env = make_recipe_env(env_id, fast_sim=fast_sim)
    stock_config = dict(env.unwrapped.config)
    safelane_config = safelane_env_config(env_id, stock_config)
    model = make_recipe_model(env, seed, verbose=verbose)
    start = time.perf_counter()
    model.learn(int(steps))
    seconds = time.perf_counter() - start
    model.save(out / "model.zip")
    env.close()
    meta = {
        "peer": "sb3_dqn",
        "description": "highway-env's scripts/sb3_highway_dqn.py (stable-baselines3 DQN)",
        "stable_baselines3": stable_baselines3.__version__,
        "env_id": env_id,
        "seed": int(seed),
        "steps": int(steps),
        "fast_sim": bool(fast_sim),
        "recipe": RECIPE,
        "observation": stock_config["observation"],
        "action": stock_config["action"],
        "train_seconds": round(seconds, 1),
        **safelane_config,
    }
    (out / "peer.json").write_text(json.dumps(meta, indent=2) + "\n")
    return meta


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seed", type=int, default=0, help="seeds the model and the env")
    parser.add_argument("--steps", type=positive_int, default=STEPS, help="model.learn(steps)")
    parser.add_argument("--out", default=None, help="default: outputs/peers/sb3_dqn/seed<seed>")
    parser.add_argument(
        "--fast-sim",
        action="store_true",
        help="train on SafeLane's accelerated simulation of the same env (bit-identical, faster)",
    )
    parser.add_argument("--quiet", action="store_true", help="verbose=0 (no SB3 progress table)")
    args = parser.parse_args()
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        parser.exit(2, "error: the peer needs stable-baselines3: pip install -e '.[peers]'\n")

    torch.set_num_threads(1)  # batch-32 updates of a 256x256 MLP: threads only contend
    out = Path(args.out or f"outputs/peers/sb3_dqn/seed{args.seed}")
    meta = train_peer(
        args.seed, args.steps, out, verbose=0 if args.quiet else 1, fast_sim=args.fast_sim
    )
    print(f"trained {args.steps} steps in {meta['train_seconds']:.0f} s; wrote {out}/model.zip")
    print(f"evaluate: python evaluate.py 'peers=[{out}/model.zip]'")


if __name__ == "__main__":
    main()
