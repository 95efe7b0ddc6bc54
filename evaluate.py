"""Evaluate trained agents on unseen traffic: ``python evaluate.py checkpoint=<.pt> | sweep_dir=<dir>``.

Prints the headline scenario's table (stock highway-v0 by default) first, then the grid's agents x
metrics table; ``video=N`` also records N headline episodes of each agent as MP4.

Bad input (missing or corrupt checkpoint, a size mismatch, an empty grid or sweep, a peer's
model.zip holding pickled objects without ``peers_trusted=true``, an output directory holding a
training run or another report...) prints one line ``error: <message>`` on stderr and exits with
code 2; Ctrl-C stops every worker and exits with code 130.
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


def check_output_dirs(jobs) -> None:
    """Before Hydra writes ``.hydra/`` into it: no job's run directory (``hydra.run.dir``) nor
    explicit ``output_dir`` may hold a training run or another evaluation's report
    (:func:`safelane.evaluation.config.check_output_dir`)."""
    from safelane.evaluation.config import check_output_dir

    for cfg, run_dir in jobs:
        if run_dir is not None:
            check_output_dir(run_dir, key="hydra.run.dir")
        try:  # the default, ${hydra:runtime.output_dir}, is the run dir: unresolvable here
            output_dir = OmegaConf.select(cfg, "output_dir", throw_on_resolution_failure=False)
        except Exception:
            output_dir = None
        if output_dir is not None and (run_dir is None or Path(output_dir) != run_dir):
            check_output_dir(output_dir)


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
    except KeyboardInterrupt:  # the workers are stopped; the reports are written last
        remove_fresh_run_dir(Path(HydraConfig.get().runtime.output_dir))
        fail("interrupted: the evaluation stopped before its report was complete", code=130)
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


def check_command_line(argv: list[str]) -> None:
    """Every check before Hydra starts (and writes into a run dir): one line and exit 2 on error."""
    preflight(
        argv,
        "evaluate",
        validate_composed,
        check_jobs=check_output_dirs,
        open_groups={"eval.env_overrides": env_settings, "eval.features": feature_settings},
    )


if __name__ == "__main__":
    check_command_line(sys.argv[1:])
    main()
