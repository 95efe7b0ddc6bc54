"""Evaluation reports: ``episodes.csv``, ``report.md`` and PNG plots.

Statistics: the collision rate of a group pools its episodes, with a Wilson 95% interval; every
other metric is a mean with a percentile-bootstrap 95% interval whose unit is the training seed
(each seed's episodes are averaged first, then the seeds are resampled). A group with a single
training seed, and the rule-based baselines, resample episodes instead; the tables say which.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from safelane import metrics as episode
from safelane.evaluation.metrics import bootstrap_interval, nanmean, wilson_interval
from safelane.metrics import EpisodeMetric

PLOTS = (
    "learning_curves.png",
    "collision_vs_density.png",
    "ttc_vs_density.png",
    "training_blocks.png",
)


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


def resampling_unit(group_rows: pd.DataFrame) -> str:
    """What a group's bootstrap resamples: training seeds (>= 2 of them), else episodes."""
    seeds = group_rows["training_seed"].dropna().unique()
    if len(seeds) >= 2:
        return f"{len(seeds)} training seeds"
    if len(seeds) == 1:
        return "episodes (1 training seed)"
    return "episodes (rule-based, no training)"


def mean_interval(
    group_rows: pd.DataFrame, column: str, report_cfg: Mapping[str, Any]
) -> tuple[float, float, float]:
    """Mean of ``column`` and its bootstrap interval, the unit chosen by :func:`resampling_unit`."""
    seeds = group_rows["training_seed"].dropna().unique()
    if len(seeds) >= 2:
        values = group_rows.groupby("training_seed")[column].mean().tolist()
    else:
        values = group_rows[column].tolist()
    low, high = bootstrap_interval(
        values,
        float(report_cfg["confidence"]),
        int(report_cfg["bootstrap_resamples"]),
        int(report_cfg["bootstrap_seed"]),
    )
    return nanmean(values), low, high


def collision_interval(rows: pd.DataFrame, confidence: float) -> tuple[float, float, float]:
    n = len(rows)
    k = int(rows[episode.COLLISION].sum())
    low, high = wilson_interval(k, n, confidence)
    return (k / n if n else math.nan), low, high


def summary_table(
    episodes: pd.DataFrame, metrics: Sequence[EpisodeMetric], report_cfg: Mapping[str, Any]
) -> str:
    """Markdown: agents x metrics, with intervals."""
    confidence = float(report_cfg["confidence"])
    header = ["agent", "episodes", "interval unit", *(m.label for m in metrics)]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for group in group_order(episodes):
        rows = episodes[episodes["group"] == group]
        cells = [group, str(len(rows)), resampling_unit(rows)]
        for metric in metrics:
            if metric.name == episode.COLLISION:
                cells.append(fmt(*collision_interval(rows, confidence)))
            else:
                cells.append(fmt(*mean_interval(rows, metric.name, report_cfg)))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def collision_by_density_table(episodes: pd.DataFrame, confidence: float) -> str:
    groups = group_order(episodes)
    header = ["density (vehicles)", *groups]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for density in sorted(episodes["density"].unique()):
        at = episodes[episodes["density"] == density]
        vehicles = "/".join(str(v) for v in sorted(at["vehicles"].unique()))
        cells = [f"{density:g} ({vehicles})"]
        for group in groups:
            rows = at[at["group"] == group]
            cells.append(fmt(*collision_interval(rows, confidence)) if len(rows) else "n/a")
        lines.append("| " + " | ".join(cells) + " |")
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
    """Per frame bin: the mean over seeds of each run's bin mean, and its bootstrap interval."""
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
        lo, hi = bootstrap_interval(
            values,
            float(report_cfg["confidence"]),
            int(report_cfg["bootstrap_resamples"]),
            int(report_cfg["bootstrap_seed"]),
        )
        low.append(lo)
        high.append(hi)
    return edges[1:], np.asarray(mean), np.asarray(low), np.asarray(high)


def block_table(logs: Mapping[str, list[pd.DataFrame]], block: int) -> tuple[str, pd.DataFrame]:
    """The paper's Table 1 analogue: mean shaped and native training return per block of
    ``block`` episodes, averaged over a group's seeds."""
    records = []
    for group, runs in logs.items():
        for seed_index, run in enumerate(runs):
            if episode.SHAPED_RETURN not in run or episode.ENV_RETURN not in run:
                continue
            blocks = run.assign(block=run["episode"] // block).groupby("block")
            for b, rows in blocks:
                records.append(
                    {
                        "group": group,
                        "run": seed_index,
                        "block": int(b),
                        "shaped": rows[episode.SHAPED_RETURN].mean(),
                        "native": rows[episode.ENV_RETURN].mean(),
                    }
                )
    if not records:
        return "_no training episode logs found_", pd.DataFrame()
    frame = pd.DataFrame(records)
    table = frame.groupby(["block", "group"]).agg(
        shaped=("shaped", "mean"), native=("native", "mean"), seeds=("run", "nunique")
    )
    groups = sorted(frame["group"].unique())
    header = ["training episodes"]
    for group in groups:
        header += [f"{group} shaped†", f"{group} native"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for b in sorted(frame["block"].unique()):
        cells = [f"{b * block + 1}-{(b + 1) * block}"]
        for group in groups:
            if (b, group) in table.index:
                row = table.loc[(b, group)]
                seeds = f" (n={int(row['seeds'])})"
                cells += [fmt(row["shaped"]) + seeds, fmt(row["native"]) + seeds]
            else:
                cells += ["n/a", "n/a"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines), table.reset_index()


# -- plots -----------------------------------------------------------------------------------------
def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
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
    fig.suptitle("learning curves: mean over training seeds, 95% bootstrap band")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_collision_vs_density(episodes: pd.DataFrame, path: Path, confidence: float) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for group in group_order(episodes):
        rows = episodes[episodes["group"] == group]
        densities = sorted(rows["density"].unique())
        stats = [collision_interval(rows[rows["density"] == d], confidence) for d in densities]
        rate = np.array([s[0] for s in stats])
        err = np.array([[s[0] - s[1] for s in stats], [s[2] - s[0] for s in stats]])
        ax.errorbar(densities, rate, yerr=err, marker="o", capsize=3, label=group)
    ax.set(
        xlabel="vehicles_density",
        ylabel="collision rate",
        title="collision rate vs density (Wilson 95%)",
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
    fig.suptitle("TTC violations vs density (mean, 95% bootstrap)")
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
def build_report(
    episodes: pd.DataFrame, agents, cfg: Mapping[str, Any], directory: Path
) -> tuple[str, str]:
    """Writes every report file into ``directory``; returns (report.md text, summary table)."""
    grid = cfg["eval"]
    report_cfg = grid["report"]
    confidence = float(report_cfg["confidence"])
    ttc = [float(t) for t in cfg["metrics"]["ttc_thresholds"]]
    metrics = [m for m in episode.episode_metrics(cfg["metrics"]) if m.label is not None]
    episodes.to_csv(directory / "episodes.csv", index=False)

    summary = summary_table(episodes, metrics, report_cfg)
    by_density = collision_by_density_table(episodes, confidence)
    logs = training_logs(agents)
    block = int(report_cfg["block_episodes"])
    blocks_md, blocks = block_table(logs, block)

    plot_learning_curves(logs, directory / PLOTS[0], report_cfg)
    plot_collision_vs_density(episodes, directory / PLOTS[1], confidence)
    plot_ttc_vs_density(episodes, ttc, directory / PLOTS[2], report_cfg)
    plot_training_blocks(blocks, block, directory / PLOTS[3])

    seeds = sorted(episodes["eval_seed"].unique())
    checkpoints = sorted(c for c in episodes["checkpoint"].unique() if c)
    pct = f"{confidence:.0%}"
    text = f"""# SafeLane evaluation

Grid: densities {list(grid["densities"])} (vehicles_count scaled from each agent's training env),
lanes {list(grid["lanes"])}, {int(grid["episodes_per_cell"])} episodes per cell, evaluation seeds
{seeds[0]}..{seeds[-1]} (the same seeds for every agent and cell; disjoint from every training seed),
env overrides {dict(grid.get("env_overrides") or {})}. Greedy policies (deterministic exploration).
{len(checkpoints)} checkpoint(s); rule-based baselines: {sorted(g for g in episodes["group"].unique() if g.startswith("rule_")) or "none"}.

## Agents x metrics

Collision rate: pooled episodes, Wilson {pct} interval. Other columns: mean per episode,
percentile-bootstrap {pct} interval over the "interval unit" (training seeds: each seed's episodes
averaged first; a single seed or a rule-based baseline: episodes). TTC / headway columns count steps
below the threshold. The shaped return is each agent's own training reward: it is not comparable
across agents (rule-based baselines have none).

{summary}

## Collision rate per density (all lane counts pooled; Wilson {pct})

{by_density}

## Training return per block of {block} episodes (the paper's Table 1 analogue)

Mean over a group's training runs (n = runs with episodes in the block) of each run's block mean,
from the runs' training `episodes.csv`. † shaped = the agent's own reward, not comparable across agents.

{blocks_md}

## Plots

{chr(10).join(f"- `{name}`" for name in PLOTS)}
"""
    (directory / "report.md").write_text(text)
    return text, summary


def write_reports(rows: list[dict], agents, cfg: Mapping[str, Any], output_dir: Path) -> str:
    """Builds the reports in a temporary folder, then moves them into ``output_dir``: an error
    half-way leaves no half-written report. Returns the agents x metrics table."""
    output_dir = Path(output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    episodes = pd.DataFrame(rows)
    episodes["training_seed"] = episodes["training_seed"].astype("Int64")  # empty: rule-based
    tmp = Path(tempfile.mkdtemp(prefix=".report-", dir=output_dir))
    try:
        _, summary = build_report(episodes, agents, cfg, tmp)
        for path in tmp.iterdir():
            os.replace(path, output_dir / path.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return summary
