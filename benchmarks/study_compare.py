"""The study's verdicts: one agent against another, training seed against training seed.

Reads ``evaluate.py``'s ``episodes.csv`` and, for each pair ``A:B``, compares the agents' per-seed
means (each training seed's episodes averaged first, as the report's seed-level intervals do) in one
scenario: the difference A - B, its 95% bootstrap interval (seeds resampled within each agent) and an
exact permutation test over the seed labels (two-sided p, which decides the verdict at 0.05).
Lower is better for collisions and the
TTC / headway counts, higher for the native return and speed.

    python benchmarks/study_compare.py outputs/study_eval/episodes.csv \\
        --pairs full:baseline,full:no_adaptive,full:no_per,full:single_objective
"""

from __future__ import annotations

import argparse
import sys
import warnings

import numpy as np
import pandas as pd
from scipy import stats

METRICS = {  # column: (label, higher is better)
    "collision": ("collision rate", False),
    "env_return": ("native return", True),
    "mean_speed": ("mean speed [m/s]", True),
    "ttc_violations_3s": ("TTC < 3 s [steps]", False),
    "unsafe_headway_1s": ("headway < 1 s [steps]", False),
    "lane_changes": ("lane changes", None),
}


def difference(a: np.ndarray, b: np.ndarray, seed: int = 0) -> tuple[float, float, float, float]:
    """A - B of the means, its percentile-bootstrap interval and the permutation test's p."""
    diff = float(a.mean() - b.mean())
    if np.ptp(np.concatenate([a, b])) == 0:
        return diff, diff, diff, 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # degenerate resamples of tiny samples
        boot = stats.bootstrap(
            (a, b),
            lambda x, y, axis: np.mean(x, axis=axis) - np.mean(y, axis=axis),
            method="percentile",
            n_resamples=5000,
            random_state=np.random.default_rng(seed),
        )
        perm = stats.permutation_test(
            (a, b),
            lambda x, y, axis: np.mean(x, axis=axis) - np.mean(y, axis=axis),
            permutation_type="independent",
            n_resamples=np.inf,
            random_state=np.random.default_rng(seed),
        )
    low, high = boot.confidence_interval
    return diff, float(low), float(high), float(perm.pvalue)


def verdict(diff: float, p: float, higher_is_better: bool | None) -> str:
    """By the permutation test (p < 0.05), the conservative one: with 5 seeds per agent the
    percentile bootstrap's interval is too narrow to decide on its own."""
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
    print(f"Scenario `{args.scenario}`; A - B of per-seed means, 95% bootstrap interval, p (exact")
    print("permutation test over the seeds).\n")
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
            diff, low, high, p = difference(a, b)
            print(
                f"| {name_a} | {name_b} | {label} | {a.mean():.3f} | {b.mean():.3f} | "
                f"{diff:+.3f} [{low:+.3f}, {high:+.3f}] | {p:.2f} | {verdict(diff, p, higher)} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
