"""Train a SafeLane agent: ``python train.py [experiment=...] [group=option] [key=value]``."""

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    from safelane.trainer import train  # after Hydra parsed the command line: --help stays fast

    metrics = train(cfg, Path(HydraConfig.get().runtime.output_dir))
    return metrics["collision"]


if __name__ == "__main__":
    main()
