"""A run's logs: TorchRL's scalar logger (``logs/``) and ``episodes.csv`` (one row per training
episode), both rewound to a checkpoint's frame when a killed run resumes."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.record.loggers import Logger, get_logger

from safelane.registry import Registry


class LogWriteError(RuntimeError):
    """A run's log file could not be written (a full disk, no permission)."""


def _cannot_write(path: Path, error: OSError) -> LogWriteError:
    return LogWriteError(f"cannot write {path}: {error.strerror or error}")


def write_text_atomically(path: Path, text: str) -> None:
    """Replace ``path``'s contents so that a kill leaves either the old or the new file; a failed
    write leaves the old one and no temporary file."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as error:
        tmp.unlink(missing_ok=True)
        raise _cannot_write(path, error) from None


def complete_rows(path: Path) -> list[str]:
    """The rows of a CSV file but a last one cut short (by a kill or a full disk: no newline)."""
    text = path.read_text()
    rows = text.splitlines()
    return rows if text.endswith("\n") else rows[:-1]


class EpisodeLog:
    """``episodes.csv``: one row per finished training episode (``episode``, ``frame``, metrics).

    torchrl's loggers record scalar streams against a step; learning curves per block of
    episodes (the paper's Table 1) need the episodes themselves, hence this small table.
    """

    def __init__(self, path: Path, metric_names: list[str]):
        self.path = path
        self.columns = ["episode", "frame", *metric_names]
        if not path.exists():
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(",".join(self.columns) + "\n")
            except OSError as error:
                raise _cannot_write(path, error) from None

    def truncate(self, frame: int) -> None:
        """Drop the rows written after ``frame`` (by a run killed after its last checkpoint);
        ``frame=0`` starts the table afresh, header included."""
        rows = complete_rows(self.path)[1:] if frame > 0 else []
        kept = [row for row in rows if int(row.split(",")[1]) <= frame]
        write_text_atomically(
            self.path, "".join(f"{row}\n" for row in [",".join(self.columns), *kept])
        )

    def write(self, first_episode: int, frame: int, finished: Mapping[str, torch.Tensor]) -> None:
        names = self.columns[2:]
        values = torch.stack([finished[name] for name in names], dim=-1).tolist()
        rows = "".join(
            ",".join([str(first_episode + i), str(frame), *(f"{v:.6g}" for v in row)]) + "\n"
            for i, row in enumerate(values)
        )
        try:
            with open(self.path, "a") as f:
                f.write(rows)
        except OSError as error:
            raise _cannot_write(self.path, error) from None


class RunLogs:
    """The scalar logger (``logger.kind``) and the episode table of one run, starting at ``frame``:
    what was logged after it (by a run killed after its last checkpoint) is dropped first, so a
    resumed run neither repeats nor skips rows (CSV logs; TensorBoard and W&B streams cannot be
    rewound). ``frame=0`` starts afresh."""

    def __init__(self, cfg: DictConfig, run_dir: Path, metric_names: list[str], frame: int):
        run_dir = Path(run_dir)
        self.episodes = EpisodeLog(run_dir / "episodes.csv", metric_names)
        self.episodes.truncate(frame)
        self.scalars_dir = run_dir / "logs" / "scalars"  # the CSV logger's
        for path in self.scalars_dir.rglob("*.csv"):
            rows = complete_rows(path)
            kept = [row for row in rows if int(row.split(",")[0]) <= frame]
            write_text_atomically(path, "".join(row + "\n" for row in kept))
        try:
            self.logger = make_logger(cfg, run_dir)
        except OSError as error:
            raise _cannot_write(run_dir / "logs", error) from None

    def scalars(self, metrics: Mapping[str, float], step: int) -> None:
        if self.logger is None:
            return
        for name, value in metrics.items():
            try:
                self.logger.log_scalar(name, float(value), step=step)
            except OSError as error:
                self._drop_unwritten()
                raise _cannot_write(self.scalars_dir / f"{name}.csv", error) from None

    def _drop_unwritten(self) -> None:
        """Close TorchRL's CSV files, whose unwritten rows would otherwise fail again at exit,
        printing a traceback (the rows are after the last checkpoint: a resume rewrites them)."""
        for file in getattr(getattr(self.logger, "experiment", None), "files", {}).values():
            with contextlib.suppress(OSError):
                file.close()


def _torchrl_logger(kind: str):
    def build(cfg: DictConfig, run_dir: Path) -> Logger:
        kwargs = {}
        if kind == "wandb":
            kwargs["wandb_kwargs"] = {
                "project": cfg.logger.project,
                "config": OmegaConf.to_container(cfg),
            }
        return get_logger(kind, logger_name=str(run_dir), experiment_name="logs", **kwargs)

    return build


#: ``logger.kind``: TorchRL's loggers (``get_logger``), or none.
LOGGERS = Registry(
    "logger",
    {kind: _torchrl_logger(kind) for kind in ("csv", "tensorboard", "wandb")},
    optional=True,
)


def make_logger(cfg: DictConfig, run_dir: Path) -> Logger | None:
    if not LOGGERS.enabled(cfg.logger):
        return None
    return LOGGERS.get(cfg.logger.kind)(cfg, run_dir)
