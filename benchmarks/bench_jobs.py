"""Jobs that share the machine: one training job alone vs two at once, and a 2-job sweep run
one after another vs in parallel.

    python benchmarks/bench_jobs.py                          # 2000 frames of highway-fast-v0 per job
    python benchmarks/bench_jobs.py --frames 3000 env=highway

Every job is ``python train.py`` in a subprocess (nothing else should run meanwhile). Measured:

1. one job alone, ``threads=1`` (the default);
2. two jobs started together, ``threads=1`` each (what ``hydra/launcher=local_parallel`` runs);
3. two jobs started together, ``threads=0`` (torch's default: one intra-op thread per core each),
   the oversubscription the ``threads`` key exists to avoid;
4. the sweep ``seed=0,1`` through Hydra's basic launcher (one after another) and through
   ``hydra/launcher=local_parallel`` (joblib, 2 at a time): wall time of each.

Training frames/s are each job's own (``time/fps``, evaluation and checkpoints excluded).
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from safelane.cli import positive_int

ROOT = Path(__file__).resolve().parents[1]


def job_command(run_dir: Path, args: list[str]) -> list[str]:
    return [sys.executable, str(ROOT / "train.py"), *args, f"hydra.run.dir={run_dir}"]


def fps_of(run_dir: Path) -> float:
    """The run's last logged training frames/s."""
    (path,) = (run_dir / "logs").rglob("fps.csv")
    with open(path) as f:
        return float(list(csv.reader(f))[-1][-1])


def run_together(run_dirs: list[Path], args: list[str]) -> tuple[float, list[float]]:
    """Starts one job per run dir at once; returns the wall time and each job's frames/s."""
    environment = dict(os.environ, SDL_VIDEODRIVER="dummy")
    environment.pop("OMP_NUM_THREADS", None)  # the jobs' own ``threads`` key decides
    start = time.perf_counter()
    processes = [
        subprocess.Popen(
            job_command(d, [*args, f"seed={i}"]),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            env=environment,
        )
        for i, d in enumerate(run_dirs)
    ]
    for p in processes:
        _, error = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"a training job failed:\n{error.decode()[-2000:]}")
    return time.perf_counter() - start, [fps_of(d) for d in run_dirs]


def sweep_seconds(sweep_dir: Path, args: list[str], parallel: bool) -> float:
    launcher = ["hydra/launcher=local_parallel"] if parallel else []
    command = [
        sys.executable,
        str(ROOT / "train.py"),
        "-m",
        *launcher,
        *args,
        "seed=0,1",
        f"hydra.sweep.dir={sweep_dir}",
    ]
    environment = dict(os.environ, SDL_VIDEODRIVER="dummy")
    environment.pop("OMP_NUM_THREADS", None)
    start = time.perf_counter()
    out = subprocess.run(command, capture_output=True, text=True, env=environment)
    if out.returncode != 0:
        raise SystemExit(f"the sweep failed:\n{out.stderr[-2000:]}")
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--frames", type=positive_int, default=2000, help="training frames per job")
    parser.add_argument("overrides", nargs="*", help="Hydra overrides for every job")
    args = parser.parse_args()
    common = [
        f"budget.total_frames={args.frames}",
        "progress_bar=false",
        f"greedy_eval.interval_frames={10 * args.frames}",  # only the final evaluation
        "greedy_eval.episodes=1",
        *args.overrides,
    ]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        alone_wall, (alone,) = run_together([tmp / "alone"], [*common, "threads=1"])
        pair_wall, pair = run_together([tmp / "a1", tmp / "b1"], [*common, "threads=1"])
        over_wall, over = run_together([tmp / "a0", tmp / "b0"], [*common, "threads=0"])
        sequential = sweep_seconds(tmp / "sweep_sequential", common, parallel=False)
        parallel = sweep_seconds(tmp / "sweep_parallel", common, parallel=True)
    print(f"\n{args.frames} frames per job; overrides: {' '.join(args.overrides) or '(defaults)'}")
    print("| jobs at once | threads per job | training frames/s per job | job wall time [s] |")
    print("|---|---|---|---:|")
    print(f"| 1 | 1 | {alone:.1f} | {alone_wall:.0f} |")
    print(f"| 2 | 1 | {', '.join(f'{v:.1f}' for v in pair)} | {pair_wall:.0f} |")
    print(
        f"| 2 | torch default ({os.cpu_count()} cores) | "
        f"{', '.join(f'{v:.1f}' for v in over)} | {over_wall:.0f} |"
    )
    print(
        f"\nsweep seed=0,1: one after another {sequential:.0f} s, local_parallel {parallel:.0f} s "
        f"({sequential / parallel:.2f}x sooner); two jobs at once keep "
        f"{sum(pair) / alone:.2f}x one job's frames/s in total (threads=1), "
        f"{sum(over) / alone:.2f}x with torch's default threads"
    )


if __name__ == "__main__":
    main()
