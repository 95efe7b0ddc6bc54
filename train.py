"""Train a SafeLane agent: ``python train.py [experiment=...] [group=option] [key=value]``.

Rerun the same command with the same run directory (``hydra.run.dir=...``) to resume a killed or
stopped run (Ctrl-C and SIGTERM stop it after a checkpoint). Each job's run directory is locked for
this process before Hydra writes into it (:mod:`safelane.run_dir`); errors are one line.
"""

import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from safelane.checkpoint import CheckpointError, CheckpointManager, CheckpointWriteError
from safelane.cli import fail, preflight, remove_fresh_run_dir
from safelane.logs import LogWriteError
from safelane.resume import ResumeError, check_train_jobs
from safelane.run_dir import RunDirInUse, hold_run_dir
from safelane.trainer import Interrupted, NonFiniteError, train
from safelane.validation import OPEN_GROUPS, ConfigError, validate_train_config

#: Exit codes beside 0: 2 bad input or a refused run dir or checkpoint, 3 non-finite training,
#: 4 a run file that could not be written (a full disk), 128 + N stopped by signal N (130 Ctrl-C).
CANNOT_WRITE = 4


@hydra.main(config_path="conf", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> float:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        hold_run_dir(run_dir)
        validate_train_config(cfg)
        metrics = train(cfg, run_dir)
    except RunDirInUse as error:  # the directory is another run's: leave all of it
        fail(str(error))
    except (ConfigError, ResumeError, CheckpointError) as error:
        remove_fresh_run_dir(run_dir)
        fail(str(error))
    except NonFiniteError as error:
        fail(
            f"training stopped: {error}; the last good checkpoint is kept in {run_dir / 'checkpoints'}",
            3,
        )
    except CheckpointWriteError as error:  # names the last checkpoint
        fail(f"training stopped: {error}; rerun the same command to resume", CANNOT_WRITE)
    except LogWriteError as error:
        latest = CheckpointManager(run_dir / "checkpoints").latest()
        kept = f"the last checkpoint, {latest}, is intact" if latest else "no checkpoint yet"
        fail(f"training stopped: {error}; {kept}; rerun the same command to resume", CANNOT_WRITE)
    except Interrupted as stop:
        fail(str(stop), stop.exit_code)
    except KeyboardInterrupt:  # Ctrl-C before the loop took over SIGINT: no batch was collected
        fail("interrupted before training started: rerun the same command", 130)
    return metrics["collision"]


if __name__ == "__main__":
    preflight(
        sys.argv[1:],
        "config",
        validate_train_config,
        check_train_jobs,
        OPEN_GROUPS,
        lock_run_dirs=True,
    )
    main()
