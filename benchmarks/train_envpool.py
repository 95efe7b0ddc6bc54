"""Train SafeLane's agent on envpool's highway (TorchRL ``MultiThreadedEnv``), evaluated on highway-env.

An experiment for ``benchmarks/bench_envpool.py``'s venv, not a SafeLane backend::

    PYTHONPATH=. ../venv-envpool/bin/python benchmarks/train_envpool.py --envs 5 \
        --run-dir /tmp/ep_run env.actions=meta env.longitudinal=fixed seed=0

``safelane.trainer.train`` runs unchanged, except that its training env is envpool's env of the same
id and config (``--envs`` envs, 1 thread), de-normalised into SafeLane's units and followed by
SafeLane's transforms; its greedy evaluation env stays SafeLane's exact simulation, and so does
``evaluate.py`` on the checkpoint it writes (without the simulator state: it cannot be resumed).
envpool has the 5 meta-actions and highway-env's ``MDPVehicle`` ego only, so the config must be
``env.actions=meta env.longitudinal=fixed``. ``--exact`` runs the same loop on SafeLane's own env
(the fast simulation), for the frames/s beside it; both print the loop's frames/s (greedy
evaluations and checkpoints not counted).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_envpool import EnvPoolToSafeLane, GymnasiumMultiThreadedEnv  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from torchrl.envs import TransformedEnv  # noqa: E402

import safelane.resume as resume  # noqa: E402
import safelane.trainer as trainer  # noqa: E402
from safelane.env import longitudinal, make_env, make_transforms  # noqa: E402

CONF = str(Path(__file__).resolve().parents[1] / "conf")


def envpool_env_factory(num_envs: int):
    def factory(env_cfg, reward_cfg, metrics_cfg, seed=None, device="cpu", shield_cfg=None):
        if seed is None:  # the trainer's greedy-evaluation env: the exact simulation
            return make_env(env_cfg, reward_cfg, metrics_cfg, device=device, shield_cfg=shield_cfg)
        if env_cfg["actions"] != "meta" or longitudinal(env_cfg) != "fixed":
            raise ValueError("envpool's highway has the meta-actions and a fixed-speed ego only")
        lanes = int(env_cfg["lanes_count"])
        kwargs = {
            "num_threads": 1,
            "seed": int(seed),
            "lanes_count": lanes,
            "vehicles_count": int(env_cfg["vehicles_count"]),
            "vehicles_density": float(env_cfg["vehicles_density"]),
            "duration": int(env_cfg["duration"]),
            "max_episode_steps": int(env_cfg["duration"]) * int(env_cfg["policy_frequency"]),
            "policy_frequency": int(env_cfg["policy_frequency"]),
            "simulation_frequency": int(env_cfg["simulation_frequency"]),
            "observation_vehicles_count": int(env_cfg["observation_vehicles"]),
        }
        base = GymnasiumMultiThreadedEnv(
            num_envs, env_cfg["id"], create_env_kwargs=kwargs, one_hot=True, device=device
        )
        transforms = make_transforms(env_cfg, reward_cfg, metrics_cfg, shield_cfg)
        transforms.insert(0, EnvPoolToSafeLane(lanes))
        return TransformedEnv(base, transforms)

    return factory


def capture_without_simulator(parts, counters, collector):
    """SafeLane's checkpoint without the simulator state: envpool's envs cannot be pickled (so such
    a run cannot be resumed exactly; the agent file is complete)."""
    gym_env = resume.gym_env
    resume.gym_env = lambda env: None
    try:
        return resume.capture(parts, counters, collector)
    finally:
        resume.gym_env = gym_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--envs", type=int, default=5, help="envpool envs (divide frames_per_batch)"
    )
    parser.add_argument("--run-dir", required=True)
    parser.add_argument(
        "--exact", action="store_true", help="train on SafeLane's env instead (the same loop)"
    )
    parser.add_argument("overrides", nargs="*", help="Hydra overrides")
    args = parser.parse_args()
    with initialize_config_dir(CONF, version_base="1.3"):
        cfg = compose(
            "config",
            overrides=["logger=none", "progress_bar=false", "resume=false", *args.overrides],
        )
    if not args.exact:
        trainer.make_env = envpool_env_factory(args.envs)
        trainer.capture = capture_without_simulator
    final = trainer.train(cfg, Path(args.run_dir))
    print(f"training loop: {final['fps']:.1f} frames/s")


if __name__ == "__main__":
    main()
