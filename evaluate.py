"""Evaluate trained agents on unseen traffic: ``python evaluate.py checkpoint=<.pt> | sweep_dir=<dir>``.

Prints the headline scenario's table (stock highway-v0 by default) first, then the grid's agents x
metrics table; ``video=N`` also records N headline episodes of each agent as MP4.

Bad input (missing or corrupt checkpoint, a size mismatch, an empty grid or sweep...) prints one
line ``error: <message>`` on stderr and exits with code 2.
"""

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from safelane.cli import fail, preflight, remove_fresh_run_dir


def validate_composed(cfg: DictConfig) -> None:
    """The evaluation checks on a config composed outside a Hydra run (no run dir yet)."""
    from safelane.evaluation import validate_config

    config = OmegaConf.to_container(cfg, resolve=False)
    config.pop("output_dir", None)
    validate_config(OmegaConf.to_container(OmegaConf.create(config), resolve=True))


@hydra.main(config_path="conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from safelane.evaluation import EvaluationError, validate_config

    config = OmegaConf.to_container(cfg, resolve=True)
    try:
        validate_config(config)  # before any env is built: fast
        import torch

        from safelane.checkpoint import CheckpointError

        torch.set_num_threads(1)  # batch-1 inference of a small MLP: threads only contend
        from safelane.evaluation import evaluate

        try:
            summary = evaluate(config, Path(config["output_dir"]))
        except CheckpointError as error:
            raise EvaluationError(str(error)) from None
    except EvaluationError as error:
        remove_fresh_run_dir(Path(HydraConfig.get().runtime.output_dir))
        fail(str(error))
    print(summary)
    print(f"reports written to {config['output_dir']}")


def env_settings() -> list[str]:
    """``eval.env_overrides`` may set any key of the training env config group."""
    from hydra import compose

    return list(compose("config").env)


def feature_settings() -> list[str]:
    """``eval.features`` may set any SafetyFeatures setting of ``env.features``."""
    from safelane.validation import feature_settings

    return feature_settings()


if __name__ == "__main__":
    preflight(
        sys.argv[1:],
        "evaluate",
        validate_composed,
        open_groups={"eval.env_overrides": env_settings, "eval.features": feature_settings},
    )
    main()
