"""Environment demo: a short random rollout of SafeLane's env, printing each reward term."""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from safelane.env import make_env
from safelane.transforms import REWARD_TERM_KEYS


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    env = make_env(cfg.env, cfg.reward, seed=cfg.seed)
    rollout = env.rollout(20)
    step = rollout["next"]
    columns = ["reward", *REWARD_TERM_KEYS, "env_reward", "time_to_collision", "crashed"]
    print(" ".join(f"{c:>18}" for c in ["step", *columns]))
    for t in range(rollout.shape[0]):
        print(" ".join([f"{t:>18}", *(f"{float(step[c][t]):>18.3f}" for c in columns)]))


if __name__ == "__main__":
    main()
