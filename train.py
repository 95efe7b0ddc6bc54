"""Train a SafeLane agent: ``python train.py [experiment=...] [group=option] [key=value]``.

Rerun the same command with the same run directory (``hydra.run.dir=...``) to resume a killed run.
"""

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from safelane.cli import fail, preflight, remove_fresh_run_dir


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    from safelane.checkpoint import CheckpointError
    from safelane.resume import ResumeError
    from safelane.trainer import NonFiniteError, train
    from safelane.validation import ConfigError, validate_train_config

    run_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        validate_train_config(cfg)
        metrics = train(cfg, run_dir)
    except (ConfigError, ResumeError, CheckpointError) as error:
        remove_fresh_run_dir(run_dir)
        fail(str(error))
    except NonFiniteError as error:
        fail(
            f"training stopped: {error}; the last good checkpoint is kept in {run_dir / 'checkpoints'}",
            3,
        )
    return metrics["collision"]


if __name__ == "__main__":
    from safelane.validation import OPEN_GROUPS, check_train_jobs, validate_train_config

    preflight(sys.argv[1:], "config", validate_train_config, check_train_jobs, OPEN_GROUPS)
    main()
