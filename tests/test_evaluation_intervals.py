"""Intervals that mean what they say: the t-interval over a few training seeds' means (and
Welch's for a difference), its coverage, the exact permutation test's count, and where the report
and ``benchmarks/study_compare.py`` use them."""

import importlib.util
import itertools
import math
from fractions import Fraction

import numpy as np
import pandas as pd
import pytest
from conftest import REPO_ROOT
from scipy import stats

from safelane.evaluation.metrics import (
    bootstrap_interval,
    permutation_count,
    t_interval,
    welch_interval,
    wilson_interval,
)

REPORT = {"confidence": 0.95, "bootstrap_resamples": 2000, "bootstrap_seed": 0}


# -- the t-interval over seed means ----------------------------------------------------------------
def test_t_interval_is_scipys_student_t_over_the_values():
    values = [0.06, 0.05, 0.05, 0.13, 0.04]
    n, mean, sd = len(values), np.mean(values), np.std(values, ddof=1)
    half = stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n)  # t_{4, 0.975} = 2.776
    assert t_interval(values) == pytest.approx((mean - half, mean + half), rel=1e-12)
    expected = stats.t.interval(0.9, n - 1, loc=mean, scale=stats.sem(values))
    assert t_interval(values, 0.9) == pytest.approx(expected, rel=1e-12)
    assert t_interval([1.0, math.nan, 3.0]) == pytest.approx(t_interval([1.0, 3.0]))  # NaN dropped
    # one seed: no seed-to-seed spread to estimate, so no interval; equal seeds: a point
    assert all(math.isnan(v) for v in t_interval([0.25]))
    assert t_interval([0.0, 0.0, 0.0]) == (0.0, 0.0)


def coverage(interval, n_seeds, experiments=2000, seed=0):
    """The fraction of simulated experiments (n_seeds normal seed means, true mean 1) whose
    interval holds the true mean."""
    rng = np.random.default_rng(seed)
    hits = 0
    for _ in range(experiments):
        low, high = interval(rng.normal(1.0, 0.5, n_seeds))
        hits += low <= 1.0 <= high
    return hits / experiments


def test_t_interval_covers_95_percent_with_5_seeds_where_the_bootstrap_does_not():
    assert 0.93 <= coverage(t_interval, 5) <= 0.97
    assert 0.93 <= coverage(t_interval, 2) <= 0.97
    # the interval it replaces: a percentile bootstrap over 5 seed means undercovers (~0.85)
    boot = coverage(lambda v: bootstrap_interval(v, n_resamples=400), 5, experiments=500)
    assert boot < 0.90


def test_welch_interval_is_scipys_and_covers_the_difference():
    a, b = [28.4, 28.9, 27.9, 28.6, 28.3], [28.1, 29.5, 27.2, 28.8, 28.6]
    expected = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.95)
    assert welch_interval(a, b) == pytest.approx((expected.low, expected.high), rel=1e-12)
    # by hand: Welch-Satterthwaite degrees of freedom
    va, vb = np.var(a, ddof=1) / 5, np.var(b, ddof=1) / 5
    df = (va + vb) ** 2 / (va**2 / 4 + vb**2 / 4)
    half = stats.t.ppf(0.975, df) * math.sqrt(va + vb)
    diff = np.mean(a) - np.mean(b)
    assert welch_interval(a, b) == pytest.approx((diff - half, diff + half), rel=1e-12)
    assert all(math.isnan(v) for v in welch_interval([1.0], [1.0, 2.0]))
    assert welch_interval([1.0, 1.0], [0.5, 0.5]) == (0.5, 0.5)
    # coverage with unequal spreads, 5 seeds against 5, true difference 0.3
    rng = np.random.default_rng(1)
    hits = 0
    for _ in range(2000):
        low, high = welch_interval(rng.normal(1.3, 0.2, 5), rng.normal(1.0, 0.8, 5))
        hits += low <= 0.3 <= high
    assert 0.93 <= hits / 2000 <= 0.97


# -- the exact permutation test --------------------------------------------------------------------
def brute_force_count(a, b):
    """k of the two-sided exact test of mean(a) - mean(b) (scipy's definition, 2 x the smaller
    tail, at most N), by enumerating every relabelling with exact rational arithmetic."""
    pooled = list(a) + list(b)
    n, na = len(pooled), len(a)

    def statistic(in_a):
        xa = [pooled[i] for i in in_a]
        xb = [pooled[i] for i in range(n) if i not in in_a]
        return sum(xa) / len(xa) - sum(xb) / len(xb)

    observed = statistic(set(range(na)))
    null = [statistic(set(c)) for c in itertools.combinations(range(n), na)]
    greater = sum(v >= observed for v in null)
    less = sum(v <= observed for v in null)
    return min(2 * min(greater, less), len(null)), len(null)


def decimals(offset, hundredths):
    """Seed means offset + k/100: exact rationals for the brute force, floats for scipy."""
    exact = [offset + Fraction(k, 100) for k in hundredths]
    return exact, np.array([offset + k / 100 for k in hundredths])


def uncentred_count(a, b):
    result = stats.permutation_test(
        (a, b),
        lambda x, y, axis: np.mean(x, axis=axis) - np.mean(y, axis=axis),
        permutation_type="independent",
        n_resamples=np.inf,
    )
    return round(result.pvalue * len(result.null_distribution))


@pytest.mark.parametrize(
    "offset, a, b, uncentred",
    [
        (21, [2, 5, 1, 2, 5], [11, 4, 11, 6, 7], 6),  # 8/252: uncentred scipy counts 6
        (100, [7, 3, 7, 2, 6], [12, 11, 5, 8, 11], 10),  # 14/252 = 0.056, uncentred 10/252 = 0.040
    ],
)
def test_centred_permutation_test_counts_the_ties_the_uncentred_one_misses(offset, a, b, uncentred):
    (exact_a, float_a), (exact_b, float_b) = decimals(offset, a), decimals(offset, b)
    k, n = brute_force_count(exact_a, exact_b)
    assert permutation_count(float_a, float_b) == (k, n)
    assert n == math.comb(10, 5) == 252
    assert uncentred_count(float_a, float_b) == uncentred != k  # the miscount centring removes


@pytest.mark.parametrize(
    "a, b",
    [
        ([6, 5, 5, 13, 4], [6, 3, 1, 7, 8]),  # collision rates in hundredths, with ties
        ([3, 3, 7, 1, 4], [4, 2, 9, 2, 4]),  # many near-ties
        ([0, 0, 0, 0, 0], [6, 5, 5, 13, 4]),  # fully separated: the smallest p, 2/252
        ([5, 5, 5, 5, 5], [5, 5, 5, 5, 5]),  # all equal: p = 1
        ([1, 2, 3], [4, 5, 6, 7]),  # unequal sizes
    ],
)
def test_permutation_count_is_the_brute_force_enumeration(a, b):
    (exact_a, float_a), (exact_b, float_b) = decimals(0, a), decimals(0, b)
    assert permutation_count(float_a, float_b) == brute_force_count(exact_a, exact_b)


# -- study_compare.py ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def study_compare():
    path = REPO_ROOT / "benchmarks" / "study_compare.py"
    spec = importlib.util.spec_from_file_location("study_compare", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_study_compare_prints_welch_intervals_and_exact_p_as_counts(
    study_compare, tmp_path, capsys
):
    rates = {"shield": [0.0] * 5, "baseline": [0.06, 0.05, 0.05, 0.13, 0.04]}
    rows = []
    for group, per_seed in rates.items():
        for seed, rate in enumerate(per_seed):
            for i in range(100):
                rows.append(
                    {
                        "group": group,
                        "training_seed": seed,
                        "scenario": "highway-v0",
                        "collision": float(i < round(rate * 100)),
                        "env_return": 28.0 + seed + (group == "shield"),
                        "mean_speed": 21.0,
                        "ttc_violations_3s": 0.0,
                        "unsafe_headway_1s": 0.0,
                        "lane_changes": 1.0,
                    }
                )
    csv = tmp_path / "episodes.csv"
    pd.DataFrame(rows).to_csv(csv, index=False)
    assert study_compare.main([str(csv), "--pairs", "shield:baseline"]) == 0
    out = capsys.readouterr().out
    assert "Welch t-interval" in out and "bootstrap" not in out
    line = next(row for row in out.splitlines() if "| collision rate |" in row)
    low, high = welch_interval(rates["shield"], rates["baseline"])
    assert f"-0.066 [{low:+.3f}, {high:+.3f}] | 2/252 | A better |" in line  # 0.008, not 0.01
    speed = next(row for row in out.splitlines() if "| mean speed [m/s] |" in row)
    assert "+0.000 [+0.000, +0.000] | 252/252 | not distinguishable |" in speed
    ret = next(row for row in out.splitlines() if "| native return |" in row)
    assert "| 112/252 |" in ret  # shifted by 1, seeds 0-4 on both sides: k from the enumeration
    exact = [Fraction(28 + s) for s in range(5)]
    assert brute_force_count([v + 1 for v in exact], exact) == (112, 252)
    assert study_compare.p_text(2, 252) == "2/252"


# -- the report ------------------------------------------------------------------------------------
def seed_episodes(rates_per_seed, group, episodes=20, scenario="highway-v0", density=1.0):
    rows = []
    for seed, rate in enumerate(rates_per_seed):
        crashes = round(rate * episodes)
        rows += [
            {
                "group": group,
                "training_seed": seed if rate is not None else None,
                "scenario": scenario,
                "density": density,
                "vehicles": round(20 * density),
                "lanes": 3,
                "collision": float(i < crashes),
                "mean_speed": 20.0 + seed + i / episodes,
                "env_return": 28.0 - seed,
            }
            for i in range(episodes)
        ]
    return rows


def frame(rows):
    episodes = pd.DataFrame(rows)
    episodes["training_seed"] = episodes["training_seed"].astype("Int64")
    return episodes


FIVE = [0.05, 0.10, 0.0, 0.15, 0.05]


def row_cells(table, group):
    line = next(row for row in table.splitlines() if row.startswith(f"| {group} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_headline_table_names_the_interval_unit_and_gives_t_intervals_over_seeds():
    from safelane.evaluation.report import headline_table

    rows = seed_episodes(FIVE, "full") + seed_episodes([0.2], "one_seed")
    rows += [dict(r, training_seed=None) for r in seed_episodes([0.0], "rule_idm_mobil")]
    table = headline_table(frame(rows), REPORT)
    header = [c.strip() for c in table.splitlines()[0].strip("|").split("|")]
    assert header[:7] == [
        "agent",
        "training seeds",
        "episodes",
        "interval unit",
        "collision rate",
        "per-seed collision rates",
        "seed-level 95% (t-interval over seed means)",
    ]
    full = row_cells(table, "full")
    assert full[3] == "seeds (t, n=5)"
    low, high = t_interval(FIVE)
    assert low < 0  # clipped: a collision rate cannot be negative
    assert full[6] == f"**[0.00, {high:.2f}]**"
    speed_means = [20.0 + s + 0.475 for s in range(5)]  # each seed's episodes averaged first
    s_low, s_high = t_interval(speed_means)
    assert full[8] == f"{np.mean(speed_means):.2f} [{s_low:.2f}, {s_high:.2f}]"
    one = row_cells(table, "one_seed")
    assert one[3] == "episodes (Wilson / bootstrap; 1 training seed)"
    assert one[6] == "n/a" and one[7].startswith("**")  # no fake seed-level interval
    rule = row_cells(table, "rule_idm_mobil")
    assert rule[3] == "episodes (Wilson / bootstrap; rule-based)" and rule[6] == "n/a"


def test_cell_and_density_tables_give_the_seed_level_interval_beside_wilson():
    from safelane.evaluation.report import cells_table, collision_by_density_table

    rows = []
    for density, rates in ((1.0, FIVE), (2.0, [0.2, 0.4, 0.3, 0.5, 0.3])):
        rows += seed_episodes(rates, "full", scenario="grid", density=density)
        rows += seed_episodes([rates[0]], "one_seed", scenario="grid", density=density)
    episodes = frame(rows)
    table, _ = cells_table(episodes, dict(REPORT, infeasible_above=0.1))
    by_density = collision_by_density_table(episodes, REPORT)
    rates = [0.2, 0.4, 0.3, 0.5, 0.3]
    w_low, w_high = wilson_interval(round(np.mean(rates) * 100), 100)
    s_low, s_high = t_interval(rates)
    expected = (
        f"0.34 Wilson [{w_low:.2f}, {w_high:.2f}], seeds (t, n=5) [{s_low:.2f}, {s_high:.2f}]"
    )
    for text, label in ((table, "| density 2, 3 lanes"), (by_density, "| 2 (40)")):
        line = next(row for row in text.splitlines() if row.startswith(label))
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[1] == expected
        o_low, o_high = wilson_interval(4, 20)
        assert cells[2] == f"0.20 Wilson [{o_low:.2f}, {o_high:.2f}]"  # one seed: Wilson only


def test_learning_curve_bands_are_t_intervals_over_seeds():
    from safelane.evaluation.report import learning_curves

    runs = [
        pd.DataFrame({"frame": [10.0, 20.0], "env_return": [1.0 + s, 2.0 * s]}) for s in range(4)
    ]
    x, mean, low, high = learning_curves(runs, "env_return", 2, REPORT)
    for b, values in enumerate(([1.0, 2.0, 3.0, 4.0], [0.0, 2.0, 4.0, 6.0])):
        assert mean[b] == pytest.approx(np.mean(values))
        assert (low[b], high[b]) == pytest.approx(t_interval(values))
    _, _, low, high = learning_curves(runs[:1], "env_return", 2, REPORT)
    assert np.isnan(low).all() and np.isnan(high).all()  # one seed: no band
