"""Pick the study's best agent from training-time data only, never from the evaluation's seeds.

Reads each run's greedy evaluations during training (``logs/scalars/greedy_eval/*.csv``: episodes
on the training env seeded ``seed + greedy_eval.seed_offset``, disjoint from ``evaluate.py``'s
``eval.seed_base`` seeds) and ranks the experiments of a sweep by the collision rate over the last
``--last`` evaluations of all their seeds, then by the native (env) return.

    python benchmarks/study_select.py multirun/study --groups baseline,full,no_adaptive,no_per,single_objective
"""

from __future__ import annotations

import argparse
import csv
import statistics
import sys
from pathlib import Path


def last_values(run: Path, metric: str, last: int) -> list[float]:
    path = run / "logs" / "scalars" / "greedy_eval" / f"{metric}.csv"
    with path.open() as handle:
        rows = [(int(float(frame)), float(value)) for frame, value in csv.reader(handle)]
    return [value for _, value in sorted(rows)[-last:]]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", type=Path)
    parser.add_argument(
        "--groups", default="", help="comma-separated experiment names (all: empty)"
    )
    parser.add_argument("--last", type=int, default=3, help="greedy evaluations per run, the last")
    args = parser.parse_args(argv)
    groups = [g for g in args.groups.split(",") if g] or sorted(
        p.name for p in args.sweep_dir.iterdir() if p.is_dir()
    )
    table = []
    for group in groups:
        runs = sorted((args.sweep_dir / group).glob("seed*"))
        if not runs:
            print(f"error: no runs under {args.sweep_dir / group}", file=sys.stderr)
            return 2
        collisions = [statistics.mean(last_values(r, "collision", args.last)) for r in runs]
        returns = [statistics.mean(last_values(r, "env_return", args.last)) for r in runs]
        speeds = [statistics.mean(last_values(r, "mean_speed", args.last)) for r in runs]
        table.append(
            (
                statistics.mean(collisions),
                -statistics.mean(returns),
                group,
                runs,
                collisions,
                speeds,
            )
        )
    table.sort()
    print("| experiment | seeds | collision (last greedy evals) | per seed | env return | speed |")
    print("|---|---|---|---|---|---|")
    for collision, neg_return, group, runs, collisions, speeds in table:
        per_seed = ", ".join(f"{c:.2f}" for c in collisions)
        print(
            f"| {group} | {len(runs)} | {collision:.3f} | {per_seed} | {-neg_return:.2f} | "
            f"{statistics.mean(speeds):.2f} |"
        )
    print(f"best: {table[0][2]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
