"""Evaluation reports: ``episodes.csv``, ``report.md``, PNG plots and the videos' list.

Statistics: a group's collision rate is given with its per-seed rates and two 95% intervals: the
seed-level one, a Student t-interval over the training seeds' collision rates (mean +- t_{n-1} *
s / sqrt(n)), and the pooled Wilson interval, which treats every episode as independent. The
seed-level one is the one to quote when a group has >= 2 training seeds (episodes of one seed
share its weights and are not independent); with one seed, and for the rule-based baselines, only
the Wilson interval exists. Every other metric is a mean with a 95% interval whose unit is the
training seed (each seed's episodes averaged first; a t-interval over the seed means); a group with
a single training seed, and the rule-based baselines, have no seed-level interval and get a
percentile bootstrap over their episodes instead; the "interval unit" column says which. The
per-cell and per-density collision tables give the pooled Wilson interval and, with >= 2 seeds,
the t-interval over the seeds' rates in that cell. (A percentile bootstrap over 5 seed means
covers ~85% instead of 95%, over 2 ~50%: hence the t-interval wherever the unit is the seed.)
"""

from __future__ import annotations

import math
import os
import re
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pandas as pd

from safelane import metrics as episode
from safelane.evaluation.config import GRID, PLOTS
from safelane.evaluation.metrics import bootstrap_interval, nanmean, t_interval, wilson_interval
from safelane.metrics import EpisodeMetric

REFERENCE = "rule_idm_mobil"  # the reference driver: highway-env's IDM + MOBIL drives the ego

# -- markdown --------------------------------------------------------------------------------------
#: Line breaks (as ``str.splitlines`` counts them): in a table cell, each would end the row.
_LINE_BREAK = re.compile(r"\r\n|[\n\r\v\f\x1c\x1d\x1e\x85\u2028\u2029]")


def md_cell(value: Any) -> str:
    """A markdown table cell's text: ``\\`` and ``|`` escaped and line breaks written ``<br>``,
    so no name (an experiment name, a group, a checkpoint path) can split the cell or the row."""
    text = str(value).replace("\\", "\\\\").replace("|", "\\|")
    return _LINE_BREAK.sub("<br>", text)


def md_row(cells: Sequence[Any]) -> str:
    """One markdown table row (the header's too): every table's cells are escaped here."""
    return "| " + " | ".join(md_cell(cell) for cell in cells) + " |"


# -- numbers ---------------------------------------------------------------------------------------
def fmt(value: float, low: float = math.nan, high: float = math.nan, digits: int = 2) -> str:
    if value is None or math.isnan(value):
        return "n/a"
    text = f"{value:.{digits}f}"
    if not (math.isnan(low) or math.isnan(high)):
        text += f" [{low:.{digits}f}, {high:.{digits}f}]"
    return text


def group_order(episodes: pd.DataFrame) -> list[str]:
    groups = list(dict.fromkeys(episodes["group"]))
    trained = sorted(g for g in groups if not g.startswith("rule_"))
    return trained + sorted(g for g in groups if g.startswith("rule_"))


def seed_count(rows: pd.DataFrame) -> int:
    """How many training seeds ``rows`` hold (0 for a rule-based baseline)."""
    return len(rows["training_seed"].dropna().unique())


def interval_unit(group_rows: pd.DataFrame) -> str:
    """What a group's intervals are over: its training seeds (t-interval over the seed means,
    >= 2 seeds), else its episodes (Wilson for the collision rate, bootstrap for the rest)."""
    seeds = seed_count(group_rows)
    if seeds >= 2:
        return f"seeds (t, n={seeds})"
    if seeds == 1:
        return "episodes (Wilson / bootstrap; 1 training seed)"
    return "episodes (Wilson / bootstrap; rule-based)"


def episode_bootstrap(
    values: Sequence[float], report_cfg: Mapping[str, Any]
) -> tuple[float, float]:
    """The percentile-bootstrap interval over episodes, with the report's settings."""
    return bootstrap_interval(
        values,
        float(report_cfg["confidence"]),
        int(report_cfg["bootstrap_resamples"]),
        int(report_cfg["bootstrap_seed"]),
    )


def mean_interval(
    group_rows: pd.DataFrame, column: str, report_cfg: Mapping[str, Any]
) -> tuple[float, float, float]:
    """Mean of ``column`` and its interval, over the unit :func:`interval_unit` names: with >= 2
    training seeds a t-interval over the seed means (the seed is the independent unit), else a
    bootstrap over the episodes."""
    if seed_count(group_rows) >= 2:
        values = group_rows.groupby("training_seed")[column].mean().tolist()
        low, high = t_interval(values, float(report_cfg["confidence"]))
    else:
        values = group_rows[column].tolist()
        low, high = episode_bootstrap(values, report_cfg)
    return nanmean(values), low, high


def collision_interval(rows: pd.DataFrame, confidence: float) -> tuple[float, float, float]:
    """Pooled collision rate of ``rows`` and its Wilson interval (episodes as independent)."""
    n = len(rows)
    k = int(rows[episode.COLLISION].sum())
    low, high = wilson_interval(k, n, confidence)
    return (k / n if n else math.nan), low, high


def seed_collision_rates(rows: pd.DataFrame) -> pd.Series:
    """Each training seed's collision rate (its episodes pooled), by seed; empty for rule-based
    baselines."""
    return rows.dropna(subset=["training_seed"]).groupby("training_seed")[episode.COLLISION].mean()


def seed_level_interval(rows: pd.DataFrame, report_cfg: Mapping[str, Any]) -> tuple[float, float]:
    """The seed-level interval of the collision rate: a t-interval over the training seeds'
    collision rates, clipped to [0, 1] (a rate cannot leave it, so clipping loses no coverage);
    NaN with fewer than 2 seeds."""
    low, high = t_interval(seed_collision_rates(rows).tolist(), float(report_cfg["confidence"]))
    if math.isnan(low):
        return (low, high)
    return (max(low, 0.0), min(high, 1.0))


def bracket(low: float, high: float) -> str:
    """``[low, high]`` with two decimals, ``n/a`` where there is no interval."""
    return "n/a" if math.isnan(low) else f"[{low:.2f}, {high:.2f}]"


def collision_cell(rows: pd.DataFrame, report_cfg: Mapping[str, Any]) -> str:
    """One group's collision rate in a cell or density: the pooled Wilson interval and, with >= 2
    seeds, the seed-level t-interval beside it (one seed's episodes are not independent)."""
    if not len(rows):
        return "n/a"
    rate, w_low, w_high = collision_interval(rows, float(report_cfg["confidence"]))
    text = f"{rate:.2f} Wilson {bracket(w_low, w_high)}"
    s_low, s_high = seed_level_interval(rows, report_cfg)
    if not math.isnan(s_low):
        text += f", seeds (t, n={seed_count(rows)}) {bracket(s_low, s_high)}"
    return text


def collision_cells(rows: pd.DataFrame, report_cfg: Mapping[str, Any]) -> list[str]:
    """Table cells: collision rate, per-seed rates, seed-level interval, pooled Wilson interval;
    the interval to quote in bold (seed-level with >= 2 seeds, else Wilson)."""
    rate, w_low, w_high = collision_interval(rows, float(report_cfg["confidence"]))
    per_seed = seed_collision_rates(rows)
    s_low, s_high = seed_level_interval(rows, report_cfg)
    seed_text = bracket(s_low, s_high)
    wilson_text = bracket(w_low, w_high)
    if math.isnan(s_low):
        wilson_text = f"**{wilson_text}**"
    else:
        seed_text = f"**{seed_text}**"
    rates = ", ".join(f"{r:.2f}" for r in per_seed.tolist()) or "n/a"
    return [fmt(rate), rates, seed_text, wilson_text]


def n_seeds(rows: pd.DataFrame) -> str:
    seeds = rows["training_seed"].dropna().unique()
    return str(len(seeds)) if len(seeds) else "—"


COLLISION_HEADER = [
    "collision rate",
    "per-seed collision rates",
    "seed-level {pct} (t-interval over seed means)",
    "pooled {pct} (Wilson)",
]


def summary_table(
    episodes: pd.DataFrame, metrics: Sequence[EpisodeMetric], report_cfg: Mapping[str, Any]
) -> str:
    """Markdown: agents x metrics, with intervals."""
    pct = f"{float(report_cfg['confidence']):.0%}"
    header = [
        "agent",
        "training seeds",
        "episodes",
        "interval unit",
        *(h.format(pct=pct) for h in COLLISION_HEADER),
        *(m.label for m in metrics if m.name != episode.COLLISION),
    ]
    lines = [md_row(header), "|" + "---|" * len(header)]
    for group in group_order(episodes):
        rows = episodes[episodes["group"] == group]
        cells = [group, n_seeds(rows), str(len(rows)), interval_unit(rows)]
        cells += collision_cells(rows, report_cfg)
        for metric in metrics:
            if metric.name != episode.COLLISION:
                cells.append(fmt(*mean_interval(rows, metric.name, report_cfg)))
        lines.append(md_row(cells))
    return "\n".join(lines)


def headline_table(episodes: pd.DataFrame, report_cfg: Mapping[str, Any]) -> str:
    """Markdown: the headline scenario's agents with collision rate, per-seed rates, both
    intervals, mean speed and native return, and the unit the intervals are over."""
    pct = f"{float(report_cfg['confidence']):.0%}"
    header = [
        "agent",
        "training seeds",
        "episodes",
        "interval unit",
        *(h.format(pct=pct) for h in COLLISION_HEADER),
        "mean speed [m/s]",
        "native return",
    ]
    lines = [md_row(header), "|" + "---|" * len(header)]
    for group in group_order(episodes):
        rows = episodes[episodes["group"] == group]
        cells = [group, n_seeds(rows), str(len(rows)), interval_unit(rows)]
        cells += collision_cells(rows, report_cfg)
        cells += [
            fmt(*mean_interval(rows, m, report_cfg))
            for m in (episode.MEAN_SPEED, episode.ENV_RETURN)
        ]
        lines.append(md_row(cells))
    return "\n".join(lines)


def cell_label(rows: pd.DataFrame) -> str:
    """A cell's name: its scenario, or ``density d, n lanes`` (vehicles) for a grid cell."""
    scenario = rows["scenario"].iloc[0]
    vehicles = "/".join(str(v) for v in sorted(rows["vehicles"].unique()))
    if scenario != GRID:
        return f"{scenario} ({vehicles} vehicles)"
    return (
        f"density {rows['density'].iloc[0]:g}, {rows['lanes'].iloc[0]} lanes ({vehicles} vehicles)"
    )


def cells_table(episodes: pd.DataFrame, report_cfg: Mapping[str, Any]) -> tuple[str, list[str]]:
    """Markdown: collision rate per cell (scenarios, then grid cells) and agent (pooled Wilson
    and, with >= 2 seeds, the t-interval over the seeds' rates: :func:`collision_cell`), with a
    flag where the reference driver collides in more than ``infeasible_above`` of its episodes;
    returns the table and the flagged cells' names."""
    threshold = float(report_cfg["infeasible_above"])
    groups = group_order(episodes)
    reference = [g for g in groups if g.startswith(REFERENCE)]
    header = ["cell", *groups, f"flag ({REFERENCE} collision rate > {threshold:g})"]
    lines = [md_row(header), "|" + "---|" * len(header)]
    flagged = []
    keys = episodes[["scenario", "density", "lanes"]].drop_duplicates()
    scenarios = list(dict.fromkeys(keys["scenario"]))  # in evaluation order: the headline first
    keys = keys.assign(
        order=[scenarios.index(s) if s != GRID else len(scenarios) for s in keys["scenario"]]
    )
    keys = keys.sort_values(["order", "density", "lanes"], kind="stable")
    for scenario, density, lanes in keys[["scenario", "density", "lanes"]].itertuples(index=False):
        at = episodes[
            (episodes["scenario"] == scenario)
            & (episodes["density"] == density)
            & (episodes["lanes"] == lanes)
        ]
        label = cell_label(at)
        cells = [label]
        for group in groups:
            rows = at[at["group"] == group]
            cells.append(collision_cell(rows, report_cfg))
        ref = at[at["group"].isin(reference)]
        if not len(ref):
            cells.append(f"n/a ({REFERENCE} not evaluated)")
        else:
            rate = float(ref[episode.COLLISION].mean())
            if rate > threshold:
                flagged.append(label)
                cells.append(f"**infeasible for the reference driver** ({rate:.2f})")
            else:
                cells.append("")
        lines.append(md_row(cells))
    return "\n".join(lines), flagged


def collision_by_density_table(episodes: pd.DataFrame, report_cfg: Mapping[str, Any]) -> str:
    """Markdown: grid cells' collision rate per density (lane counts pooled) and agent, as
    :func:`collision_cell` gives it."""
    episodes = episodes[episodes["scenario"] == GRID]
    groups = group_order(episodes)
    header = ["density (vehicles)", *groups]
    lines = [md_row(header), "|" + "---|" * len(header)]
    for density in sorted(episodes["density"].unique()):
        at = episodes[episodes["density"] == density]
        vehicles = "/".join(str(v) for v in sorted(at["vehicles"].unique()))
        cells = [f"{density:g} ({vehicles})"]
        for group in groups:
            rows = at[at["group"] == group]
            cells.append(collision_cell(rows, report_cfg))
        lines.append(md_row(cells))
    return "\n".join(lines)


# -- training logs ---------------------------------------------------------------------------------
def training_logs(agents) -> dict[str, list[pd.DataFrame]]:
    """Each trained group's runs' ``episodes.csv`` (written by the trainer next to
    ``checkpoints/``), one DataFrame per run."""
    logs: dict[str, list[pd.DataFrame]] = {}
    for agent in agents:
        if agent.rule is not None or agent.run_dir is None:
            continue
        path = agent.run_dir / "episodes.csv"
        if not path.is_file():
            continue
        try:
            log = pd.read_csv(path)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError):
            continue
        if {"episode", "frame"} <= set(log.columns) and len(log):
            logs.setdefault(agent.group, []).append(log)
    return logs


def learning_curves(
    runs: list[pd.DataFrame], column: str, bins: int, report_cfg
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per frame bin: the mean over seeds of each run's bin mean, and its t-interval over the
    seeds (NaN, no band, where fewer than 2 seeds reach the bin)."""
    top = max(float(run["frame"].max()) for run in runs)
    edges = np.linspace(0.0, top, int(bins) + 1)
    per_run = []
    for run in runs:
        index = np.clip(np.searchsorted(edges, run["frame"].to_numpy(), side="left") - 1, 0, None)
        per_run.append([nanmean(run[column].to_numpy()[index == b]) for b in range(len(edges) - 1)])
    per_run = np.asarray(per_run, dtype=float)
    mean, low, high = [], [], []
    for b in range(per_run.shape[1]):
        values = [v for v in per_run[:, b] if not math.isnan(v)]
        mean.append(nanmean(values))
        lo, hi = t_interval(values, float(report_cfg["confidence"]))
        low.append(lo)
        high.append(hi)
    return edges[1:], np.asarray(mean), np.asarray(low), np.asarray(high)


#: the Table 1 analogue's columns: (name in the table, episodes.csv column)
BLOCK_COLUMNS = (
    ("shaped", episode.SHAPED_RETURN),
    ("native", episode.ENV_RETURN),
    ("collision", "collision"),
)


def block_table(logs: Mapping[str, list[pd.DataFrame]], block: int) -> tuple[str, pd.DataFrame]:
    """The paper's Table 1 analogue: mean shaped and native training return and collision rate
    per block of ``block`` episodes; each cell the mean over a group's seeds of each run's block
    mean, with the range of those seed means where there are two or more."""
    records = []
    for group, runs in logs.items():
        for seed_index, run in enumerate(runs):
            if not all(column in run for _, column in BLOCK_COLUMNS):
                continue
            blocks = run.assign(block=run["episode"] // block).groupby("block")
            for b, rows in blocks:
                record = {"group": group, "run": seed_index, "block": int(b)}
                record.update({name: rows[column].mean() for name, column in BLOCK_COLUMNS})
                records.append(record)
    if not records:
        return "_no training episode logs found_", pd.DataFrame()
    frame = pd.DataFrame(records)
    aggregates = {"seeds": ("run", "nunique")}
    for name, _ in BLOCK_COLUMNS:
        aggregates.update({name: (name, "mean"), f"{name}_min": (name, "min")})
        aggregates[f"{name}_max"] = (name, "max")
    table = frame.groupby(["block", "group"]).agg(**aggregates)
    groups = sorted(frame["group"].unique())
    header = ["training episodes"]
    for group in groups:
        header += [f"{group} shaped†", f"{group} native", f"{group} collision rate"]
    lines = [md_row(header), "|" + "---|" * len(header)]
    for b in sorted(frame["block"].unique()):
        cells = [f"{b * block + 1}-{(b + 1) * block}"]
        for group in groups:
            if (b, group) not in table.index:
                cells += ["n/a"] * len(BLOCK_COLUMNS)
                continue
            row = table.loc[(b, group)]
            seeds = int(row["seeds"])
            for name, _ in BLOCK_COLUMNS:
                spread = (
                    f" [{fmt(row[f'{name}_min'])}, {fmt(row[f'{name}_max'])}]" if seeds > 1 else ""
                )
                cells.append(f"{fmt(row[name])}{spread} (n={seeds})")
        lines.append(md_row(cells))
    return "\n".join(lines), table.reset_index()


# -- plots -----------------------------------------------------------------------------------------
def _pyplot():
    matplotlib.use("Agg")  # headless; chosen before pyplot is imported (so, here)
    import matplotlib.pyplot as plt

    return plt


def _empty(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes)


def plot_learning_curves(logs, path: Path, report_cfg) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, (column, title) in zip(
        axes,
        [
            (episode.ENV_RETURN, "native return (training episodes)"),
            (episode.COLLISION, "collision"),
        ],
        strict=True,
    ):
        for group, runs in sorted(logs.items()):
            runs = [run for run in runs if column in run]
            if not runs:
                continue
            x, mean, low, high = learning_curves(
                runs, column, int(report_cfg["curve_bins"]), report_cfg
            )
            ax.plot(x, mean, marker=".", label=f"{group} ({len(runs)} seeds)")
            ax.fill_between(x, low, high, alpha=0.2)
        if not logs:
            _empty(ax, "no training logs (episodes.csv) found")
        ax.set(xlabel="frame", ylabel=column, title=title)
        if logs:
            ax.legend(fontsize=8)
    pct = f"{float(report_cfg['confidence']):.0%}"
    fig.suptitle(f"learning curves: mean over training seeds, {pct} t-interval band over seeds")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def error_bars(rate: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """``errorbar``'s yerr from interval bounds; no bar (0) where there is no interval."""
    return np.nan_to_num(np.array([rate - low, high - rate]), nan=0.0)


def plot_collision_vs_density(episodes: pd.DataFrame, path: Path, report_cfg) -> None:
    """Collision rate per density: pooled Wilson bars (thin) and, for groups with >= 2 seeds, the
    t-interval over the seeds' rates (thick, behind)."""
    plt = _pyplot()
    confidence = float(report_cfg["confidence"])
    fig, ax = plt.subplots(figsize=(6, 4))
    for group in group_order(episodes):
        rows = episodes[episodes["group"] == group]
        densities = sorted(rows["density"].unique())
        at = [rows[rows["density"] == d] for d in densities]
        rate, w_low, w_high = np.array([collision_interval(r, confidence) for r in at]).T
        line = ax.errorbar(
            densities,
            rate,
            yerr=error_bars(rate, w_low, w_high),
            marker="o",
            capsize=3,
            label=group,
        )
        if seed_count(rows) >= 2:
            s_low, s_high = np.array([seed_level_interval(r, report_cfg) for r in at]).T
            ax.errorbar(
                densities,
                rate,
                yerr=error_bars(rate, s_low, s_high),
                fmt="none",
                elinewidth=5,
                alpha=0.3,
                color=line.lines[0].get_color(),
            )
    pct = f"{confidence:.0%}"
    ax.set(
        xlabel="vehicles_density",
        ylabel="collision rate",
        title=f"collision rate vs density: pooled Wilson {pct} (thin),\nt over seeds {pct} (thick)",
        ylim=(-0.05, 1.05),
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_ttc_vs_density(
    episodes: pd.DataFrame, thresholds: Sequence[float], path: Path, report_cfg
) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(thresholds), figsize=(5.5 * len(thresholds), 4), squeeze=False)
    for ax, t in zip(axes[0], thresholds, strict=True):
        column = episode.ttc_violations(t)
        for group in group_order(episodes):
            rows = episodes[episodes["group"] == group]
            densities = sorted(rows["density"].unique())
            stats = [
                mean_interval(rows[rows["density"] == d], column, report_cfg) for d in densities
            ]
            mean = np.array([s[0] for s in stats])
            low = np.array([s[1] if not math.isnan(s[1]) else s[0] for s in stats])
            high = np.array([s[2] if not math.isnan(s[2]) else s[0] for s in stats])
            ax.errorbar(
                densities, mean, yerr=[mean - low, high - mean], marker="o", capsize=3, label=group
            )
        ax.set(xlabel="vehicles_density", ylabel="steps per episode", title=f"TTC < {t:g} s")
        ax.legend(fontsize=8)
    pct = f"{float(report_cfg['confidence']):.0%}"
    fig.suptitle(
        f"TTC violations vs density (mean, {pct} t-interval over seeds; one seed or rule-based: "
        "bootstrap over episodes)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_training_blocks(table: pd.DataFrame, block: int, path: Path) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, column in zip(axes, ["shaped", "native"], strict=True):
        if table.empty:
            _empty(ax, "no training logs (episodes.csv) found")
        for group in sorted(table["group"].unique()) if not table.empty else []:
            rows = table[table["group"] == group]
            ax.plot((rows["block"] + 1) * block, rows[column], marker="o", label=group)
        ax.set(
            xlabel="training episodes",
            ylabel=f"mean {column} return",
            title=f"{column} return per block of {block} episodes"
            + (" (own reward, not comparable)" if column == "shaped" else ""),
        )
        if not table.empty:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


# -- writing ---------------------------------------------------------------------------------------
def describe_scenario(name: str, scenario: Mapping[str, Any]) -> str:
    return (
        f"`{name}`: {scenario['id']}, {scenario['lanes_count']} lanes, "
        f"{scenario['vehicles_count']} vehicles, density {float(scenario['vehicles_density']):g}, "
        f"{scenario['simulation_frequency']} Hz simulation, {scenario['policy_frequency']} Hz "
        f"policy, {scenario['duration']} s"
    )


QUOTE_NOTE = (
    "Collision rate: quote the **bold** interval: the seed-level one (a Student t-interval over "
    "the training seeds' collision rates, n - 1 degrees of freedom, clipped to [0, 1]) when an "
    "agent has >= 2 training seeds; the pooled Wilson interval treats every episode as "
    "independent, which episodes of one seed (the same weights) are not. With one seed, and for "
    "the rule-based baselines, there is no seed-level interval (n/a): only the Wilson one, over "
    "episodes. The t-interval assumes roughly normal seed rates and is a point when they all "
    "agree (e.g. all 0): read it with the per-seed rates."
)


CELLS_NOTE = (
    "Each entry: the pooled collision rate with its Wilson {pct} interval (every episode as "
    "independent) and, for an agent with >= 2 training seeds, the {pct} t-interval over its "
    "seeds' collision rates in that cell (`seeds (t, n=...)`), the one to quote."
)


def headline_text(episodes: pd.DataFrame, cfg: Mapping[str, Any]) -> str:
    """The headline scenario's section (printed first by ``evaluate.py``); empty without one."""
    grid = cfg["eval"]
    headline = grid.get("headline")
    if headline is None:
        return ""
    rows = episodes[episodes["scenario"] == headline]
    return (
        f"Headline: {describe_scenario(headline, grid['scenarios'][headline])}; "
        f"{int(grid['episodes_per_scenario'])} episodes per agent and training seed.\n\n"
        f"{headline_table(rows, grid['report'])}\n\n{QUOTE_NOTE}"
    )


def flag_text(rules: list[str], flagged: list[str], threshold: float) -> str:
    """Which grid cells the reference driver finds infeasible (or why none is flagged)."""
    if not any(g.startswith(REFERENCE) for g in rules):
        return f"No cell is flagged: {REFERENCE} was not evaluated."
    if flagged:
        return (
            f"Flagged (the reference driver {REFERENCE} collides in more than {threshold:g} of its "
            f"episodes: the traffic itself is dangerous there, read agents' collisions in these "
            f"cells against it): {'; '.join(flagged)}."
        )
    return f"No cell is flagged ({REFERENCE} collides in at most {threshold:g} of its episodes everywhere)."


def video_list_text(episodes: pd.DataFrame) -> str:
    """One line per recorded video: its file, agent and seeds."""
    videos = episodes[episodes["video"].fillna("") != ""] if "video" in episodes else episodes[:0]
    if not len(videos):
        return "_none recorded (`video=N` records the first N headline episodes of each agent)_"
    return "\n".join(
        f"- `{row.video}`: {row.group}"
        + ("" if pd.isna(row.training_seed) else f" (training seed {int(row.training_seed)})")
        + f", evaluation seed {int(row.eval_seed)}"
        for row in videos.itertuples()
    )


def setup_text(grid: Mapping[str, Any], seeds: list, checkpoints: int, rules: list[str]) -> str:
    """The report's opening bullets: scenarios, grid, seeds, features, agents."""
    features = dict(grid.get("features") or {})
    scenarios = "; ".join(
        describe_scenario(n, sc) for n, sc in (grid.get("scenarios") or {}).items()
    )
    return f"""- Scenarios (each fixes the env id and its traffic; every agent keeps its own action set and
  observation), {int(grid.get("episodes_per_scenario") or 0)} episodes each: {scenarios or "none"}.
- Grid: densities {list(grid["densities"])} (vehicles_count scaled from each agent's training
  env) x lanes {list(grid["lanes"])}, {int(grid["episodes_per_cell"])} episodes per cell.
- Evaluation seeds {seeds[0]}..{seeds[-1]}: episode i of every scenario and cell is seeded with
  seed_base + i, for every agent; disjoint from every training seed. Env overrides:
  {dict(grid.get("env_overrides") or {})}. Greedy policies (deterministic exploration).
- Safety features of the metrics, the same for every agent: {features} (TTC and headway are
  capped at these horizons). The agents' input does not depend on them; their own shaped
  return (not comparable anyway) does.
- {checkpoints} checkpoint(s), grouped by training config minus the seed and the keys that do
  not change the agent; rule-based baselines: {rules or "none"}."""


def grid_note(pct: str) -> str:
    """How to read the agents x metrics tables."""
    return f"""{QUOTE_NOTE} Other columns: mean per episode and its {pct} interval over the "interval
unit": with >= 2 training seeds a t-interval over the seed means (each seed's episodes averaged
first); a single seed or a rule-based baseline: a percentile bootstrap over episodes. TTC / headway columns count steps below the threshold. The shaped
return is each agent's own training reward: it is not comparable across agents (rule-based
baselines have none). `{REFERENCE}` is the reference driver: highway-env's IDM + MOBIL drives the
ego, as it drives the traffic."""


def build_report(
    episodes: pd.DataFrame, agents, cfg: Mapping[str, Any], directory: Path
) -> tuple[str, str]:
    """Writes every report file into ``directory``; returns (report.md text, what
    ``evaluate.py`` prints: the headline table, then the grid's agents x metrics table)."""
    grid = cfg["eval"]
    report_cfg = grid["report"]
    confidence = float(report_cfg["confidence"])
    ttc = [float(t) for t in cfg["metrics"]["ttc_thresholds"]]
    metrics = [m for m in episode.episode_metrics(cfg["metrics"]) if m.label is not None]
    episodes.to_csv(directory / "episodes.csv", index=False)
    on_grid = episodes[episodes["scenario"] == GRID]

    headline = headline_text(episodes, cfg)
    summary = summary_table(on_grid, metrics, report_cfg)
    scenario_sections = []
    for name, scenario in (grid.get("scenarios") or {}).items():
        rows = episodes[episodes["scenario"] == name]
        scenario_sections.append(
            f"### {describe_scenario(name, scenario)}\n\n{summary_table(rows, metrics, report_cfg)}"
        )
    cells, flagged = cells_table(episodes, report_cfg)
    by_density = collision_by_density_table(episodes, report_cfg)
    logs = training_logs(agents)
    block = int(report_cfg["block_episodes"])
    blocks_md, blocks = block_table(logs, block)

    plot_learning_curves(logs, directory / PLOTS[0], report_cfg)
    plot_collision_vs_density(on_grid, directory / PLOTS[1], report_cfg)
    plot_ttc_vs_density(on_grid, ttc, directory / PLOTS[2], report_cfg)
    plot_training_blocks(blocks, block, directory / PLOTS[3])

    seeds = sorted(episodes["eval_seed"].unique())
    checkpoints = sorted(c for c in episodes["checkpoint"].unique() if c)
    rules = sorted(g for g in episodes["group"].unique() if g.startswith("rule_"))
    pct = f"{confidence:.0%}"
    flag_note = flag_text(rules, flagged, float(report_cfg["infeasible_above"]))
    text = f"""# SafeLane evaluation

{setup_text(grid, seeds, len(checkpoints), rules)}

## Headline

{headline or "_no headline scenario (eval.headline is null)_"}

## Agents x metrics, whole grid

{grid_note(pct)}

{summary}

## Agents x metrics per scenario

{(chr(10) * 2).join(scenario_sections) if scenario_sections else "_no scenarios_"}

## Collision rate per cell and cells infeasible even for the reference driver

{CELLS_NOTE.format(pct=pct)}

{flag_note}

{cells}

## Collision rate per density (grid cells, all lane counts pooled)

{CELLS_NOTE.format(pct=pct)}

{by_density}

## Training return and collisions per block of {block} episodes (the paper's Table 1 analogue)

Mean over a group's training runs (n = runs with episodes in the block) of each run's block mean,
in brackets the range of those run means (the lowest and highest seed), from the runs' training
`episodes.csv`; collision rate = the share of the block's episodes that ended in a crash.
† shaped = the agent's own reward, not comparable across agents.

{blocks_md}

## Plots

{chr(10).join(f"- `{name}`" for name in PLOTS)}

## Videos

{video_list_text(episodes)}
"""
    (directory / "report.md").write_text(text)
    printed = f"{headline}\n\nWhole grid:\n\n{summary}\n\n{flag_note}" if headline else summary
    return text, printed


def write_reports(
    rows: list[dict], agents, cfg: Mapping[str, Any], output_dir: Path, videos: Path | None = None
) -> str:
    """Builds the reports in a temporary folder (``videos``: a folder of recorded videos, moved
    in as ``videos/``), then moves them into ``output_dir``: an error half-way leaves no
    half-written report. Returns what ``evaluate.py`` prints."""
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    episodes = pd.DataFrame(rows)
    episodes["training_seed"] = episodes["training_seed"].astype("Int64")  # empty: rule-based
    tmp = Path(tempfile.mkdtemp(prefix=".report-", dir=output_dir))
    try:
        _, printed = build_report(episodes, agents, cfg, tmp)
        if videos is not None and Path(videos).is_dir() and any(Path(videos).iterdir()):
            os.replace(videos, tmp / "videos")
        for path in tmp.iterdir():
            target = output_dir / path.name
            if path.is_dir() and target.is_dir():
                shutil.rmtree(target)
            os.replace(path, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return printed
