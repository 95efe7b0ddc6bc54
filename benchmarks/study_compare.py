"""The study's verdicts: one agent against another, training seed against training seed.

Reads ``evaluate.py``'s ``episodes.csv`` and, for each pair ``A:B``, compares the agents' per-seed
means (each training seed's episodes averaged first, as the report's seed-level intervals do) in one
scenario: the difference A - B, its 95% Welch t-interval (each agent's seed means with their own
spread; a percentile bootstrap over 5 seeds per agent undercovers) and an exact permutation test over
the seed labels (two-sided p = k/N: k of the N relabellings at least as extreme; it decides the
verdict at 0.05). Lower is better for collisions and the
TTC / headway counts, higher for the native return and speed.

    python benchmarks/study_compare.py outputs/study_eval/episodes.csv \\
        --pairs full:baseline,full:no_adaptive,full:no_per,full:single_objective
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import pandas as pd

from safelane.evaluation.metrics import permutation_count, welch_interval

METRICS = {  # column: (label, higher is better)
    "collision": ("collision rate", False),
    "env_return": ("native return", True),
    "mean_speed": ("mean speed [m/s]", True),
    "ttc_violations_3s": ("TTC < 3 s [steps]", False),
    "unsafe_headway_1s": ("headway < 1 s [steps]", False),
    "lane_changes": ("lane changes", None),
}


def difference(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float, int, int]:
    """A - B of the means, its 95% Welch t-interval and the exact permutation test's (k, N):
    p = k / N."""
    diff = float(a.mean() - b.mean())
    low, high = welch_interval(a, b, 0.95)
    k, n = permutation_count(a, b)
    return diff, low, high, k, n


def p_text(k: int, n: int) -> str:
    """The exact test's p as the count it is, ``k/N`` (2/252, not a rounded 0.01)."""
    return f"{k}/{n}"


def verdict(diff: float, p: float, higher_is_better: bool | None) -> str:
    """By the exact permutation test (p < 0.05), which assumes nothing about the seeds'
    distribution; the Welch interval, which assumes roughly normal seed means, is shown beside it
    and may disagree near the threshold."""
    if higher_is_better is None:
        return "-"
    if p >= 0.05 or diff == 0:
        return "not distinguishable"
    return "A better" if (diff > 0) == higher_is_better else "A worse"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("episodes_csv")
    parser.add_argument("--pairs", required=True, help="comma-separated A:B agent (group) names")
    parser.add_argument("--scenario", default="highway-v0", help="a scenario, or 'grid'")
    args = parser.parse_args(argv)
    episodes = pd.read_csv(args.episodes_csv)
    episodes = episodes[episodes["scenario"] == args.scenario]
    per_seed = episodes.groupby(["group", "training_seed"])[list(METRICS)].mean()
    print(f"Scenario `{args.scenario}`; A - B of per-seed means, 95% Welch t-interval, p = k/N")
    print("(exact permutation test over the seeds: k of the N relabellings as extreme).\n")
    print("| A | B | metric | A | B | A - B [95%] | p | verdict |")
    print("|---|---|---|---|---|---|---|---|")
    for pair in args.pairs.split(","):
        name_a, _, name_b = pair.partition(":")
        groups = per_seed.index.get_level_values("group")
        for name in (name_a, name_b):
            if name not in set(groups):
                print(f"error: no trained agent {name!r} in {args.episodes_csv}", file=sys.stderr)
                return 2
        for column, (label, higher) in METRICS.items():
            a = per_seed.loc[name_a, column].to_numpy(float)
            b = per_seed.loc[name_b, column].to_numpy(float)
            diff, low, high, k, n = difference(a, b)
            print(
                f"| {name_a} | {name_b} | {label} | {a.mean():.3f} | {b.mean():.3f} | "
                f"{diff:+.3f} [{low:+.3f}, {high:+.3f}] | {p_text(k, n)} | "
                f"{verdict(diff, k / n, higher)} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
