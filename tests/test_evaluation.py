"""evaluate.py and safelane.evaluation: metrics on hand-checked episodes, seed disjointness,
reports from real checkpoints (groups, headline scenario, seed-level intervals, the reference
driver, feature horizons, videos), reproducibility, and one-line errors for bad input."""

import copy
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
import pytest
import torch
from conftest import REPO_ROOT, run_script
from tensordict import TensorDict

from safelane.env import make_env
from safelane.evaluation.config import (
    EvaluationError,
    check_disjoint_seeds,
    evaluation_seeds,
    training_seeds,
)
from safelane.evaluation.metrics import bootstrap_interval, wilson_interval
from safelane.evaluation.policies import KeepLanePolicy, MobilPolicy, one_hot_action
from safelane.evaluation.runner import Cell, cell_env_config, grid_cells, run_episode
from safelane.metrics import compute, episode_metrics
from safelane.transforms import EpisodeStatistics

matplotlib.use("Agg")

METRICS = {"ttc_thresholds": [1.5, 3.0], "headway_thresholds": [1.0]}
TABLE = episode_metrics(METRICS)
STEP = 1.0  # seconds per decision of the smoke env (policy_frequency 1 Hz)
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PLOTS = ["learning_curves", "collision_vs_density", "ttc_vs_density", "training_blocks"]
ID_COLUMNS = [
    "group",
    "training_seed",
    "checkpoint",
    "scenario",
    "env_id",
    "density",
    "vehicles",
    "lanes",
    "eval_seed",
    "video",
]
ADAPTIVE, STATIC = "smoke [reward.name=adaptive]", "smoke [reward.name=static]"
RULES = ["rule_idm_mobil", "rule_keep_lane", "rule_mobil"]


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """Two tiny agents with the same experiment_name that differ in their reward, two training
    seeds each, from one train.py sweep (run dirs named by job number)."""
    sweep_dir = tmp_path_factory.mktemp("sweep")
    out = run_script(
        "train.py",
        "-m",
        "experiment=smoke",
        "reward=adaptive,static",
        "seed=0,1",
        f"hydra.sweep.dir={sweep_dir}",
        "hydra.sweep.subdir=${hydra.job.num}",
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    return sweep_dir


def checkpoint_of(sweep: Path, reward: str = "adaptive", seed: int = 0) -> Path:
    """The sweep's checkpoint of the run with this reward and seed."""
    from safelane.checkpoint import load_agent

    for path in sorted(sweep.rglob("checkpoint_60.pt")):
        config = load_agent(path).config
        if config["reward"]["name"] == reward and config["seed"] == seed:
            return path
    raise AssertionError(f"no run with reward {reward} and seed {seed} in {sweep}")


@pytest.fixture(scope="module")
def sweep_evaluation(sweep, tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("evaluation")
    out = run_script("evaluate.py", f"sweep_dir={sweep}", "eval=smoke", f"hydra.run.dir={out_dir}")
    assert out.returncode == 0, out.stderr
    return out_dir, out


@pytest.fixture
def smoke_cfg(compose_config):
    return compose_config("experiment=smoke")


# -- metrics on hand-checked episodes ---------------------------------------------------------------
def test_weaving_policy_changes_lane_every_step(smoke_cfg):
    """From any lane of a 3-lane road, 'left unless in the leftmost lane, then right' changes lane
    at every 1 Hz decision (a lane change completes within one step): lane changes == steps."""
    env_cfg = dict(smoke_cfg.env, vehicles_count=1, duration=8)
    env = make_env(env_cfg, smoke_cfg.reward, METRICS)

    def weave(td):
        td["action"] = one_hot_action(env, 2 if int(td["ego_lane"]) == 0 else 0)
        return td

    for seed in (1_000_001, 1_000_002):
        metrics = run_episode(env, weave, seed, 100, TABLE, STEP)
        assert metrics["length"] == 8  # the full duration: 8 s at 1 Hz
        assert metrics["lane_changes"] == metrics["length"]
        assert metrics["mean_speed"] == pytest.approx(metrics["distance"] / metrics["length"])
    keep = run_episode(env, KeepLanePolicy(env), 1_000_002, 100, TABLE, STEP)
    assert keep["lane_changes"] == 0
    env.close()


def test_forced_collision_counts_once(smoke_cfg):
    """Dense traffic at 25 m/s held speed, never changing lane: the ego rear-ends a slower car;
    the episode ends at that step and counts one collision."""
    env_cfg = dict(
        smoke_cfg.env, vehicles_count=50, vehicles_density=3.0, duration=20, longitudinal="fixed"
    )
    env = make_env(env_cfg, smoke_cfg.reward, METRICS)
    policy = KeepLanePolicy(env)
    for seed in (1_000_000, 1_000_002):
        env.set_seed(seed)
        rollout = env.rollout(100, policy, break_when_any_done=True)
        crashed = rollout["next", "crashed"].squeeze(-1)
        assert crashed[-1] and not crashed[:-1].any()  # the crash ends the episode
        assert rollout["next", "terminated"].squeeze(-1).nonzero().flatten().tolist() == [
            len(rollout) - 1
        ]
        metrics = run_episode(env, policy, seed, 100, TABLE, STEP)
        assert metrics["collision"] == 1.0
        assert metrics["length"] == len(rollout) < 20
        assert metrics["min_ttc"] < 1.5
    env.close()


def test_ttc_and_headway_violations_counted_on_a_constructed_episode():
    stats = EpisodeStatistics(ttc_thresholds=(1.5, 3.0), headway_thresholds=(1.0,), step_duration=1)
    ttc = [5.0, 2.0, 1.0, 0.5, 4.0]
    headway = [2.0, 0.8, 0.9, 3.0, 0.5]

    def step(t, h):
        values = dict(
            time_to_collision=t,
            time_headway=h,
            ego_speed=20.0,
            reward=-1.0,
            env_reward=0.5,
            lane_change=float(t < 1.5),
            crashed=0.0,
            reward_progress=0.0,
            reward_safety=0.0,
            reward_comfort=0.0,
            reward_efficiency=0.0,
        )
        return TensorDict({k: torch.tensor([v]) for k, v in values.items()}, batch_size=[])

    state = stats._reset(TensorDict(), step(10.0, 10.0))
    for t, h in zip(ttc, headway, strict=True):
        state = stats._step(state, step(t, h))
    values = compute(TABLE, state, 1.0, dtype=torch.float64)
    metrics = {name: float(value) for name, value in values.items()}
    assert metrics["ttc_violations_1.5s"] == 2  # 1.0, 0.5
    assert metrics["ttc_violations_3s"] == 3  # 2.0, 1.0, 0.5
    assert metrics["unsafe_headway_1s"] == 3  # 0.8, 0.9, 0.5
    assert metrics["min_ttc"] == 0.5
    assert metrics["length"] == 5 and metrics["distance"] == 100.0
    assert metrics["mean_speed"] == 20.0
    assert metrics["lane_changes"] == 2 and metrics["collision"] == 0.0
    assert metrics["env_return"] == 2.5 and metrics["shaped_return"] == -5.0


def test_intervals():
    low, high = wilson_interval(1, 2)
    assert (low, high) == (pytest.approx(0.0945, abs=1e-4), pytest.approx(0.9055, abs=1e-4))
    assert wilson_interval(0, 10)[0] == 0.0
    low, high = bootstrap_interval([1.0, 2.0, 3.0, 4.0], n_resamples=500, seed=0)
    assert 1.0 <= low < 2.5 < high <= 4.0
    assert bootstrap_interval([1.0, 2.0, 3.0, 4.0], n_resamples=500, seed=0) == (low, high)
    assert bootstrap_interval([2.0, 2.0]) == (2.0, 2.0)


def test_grid_scales_vehicles_with_density(smoke_cfg):
    grid = {"densities": [0.5, 2.0], "lanes": [3, 4]}
    cells = grid_cells(grid, smoke_cfg.env)  # smoke: 10 vehicles at density 1
    assert cells == [Cell(0.5, 5, 3), Cell(0.5, 5, 4), Cell(2.0, 20, 3), Cell(2.0, 20, 4)]
    env_cfg = cell_env_config(smoke_cfg.env, cells[-1], {"duration": 5})
    assert (env_cfg["vehicles_count"], env_cfg["lanes_count"], env_cfg["duration"]) == (20, 4, 5)


def test_mobil_baseline_drives(smoke_cfg):
    env = make_env(dict(smoke_cfg.env, duration=5), smoke_cfg.reward, METRICS)
    metrics = run_episode(env, MobilPolicy(env), 1_000_000, 100, TABLE, STEP)
    assert 1 <= metrics["length"] <= 5
    env.close()


# -- seeds ------------------------------------------------------------------------------------------
def test_evaluation_seeds_never_overlap_training_seeds(compose_config):
    grid = compose_config("eval=default", config_name="evaluate").eval
    seeds = evaluation_seeds(grid)  # every seed of the grid cells and the scenarios
    assert len(seeds) == max(grid.episodes_per_cell, grid.episodes_per_scenario)
    assert evaluation_seeds(grid, grid.episodes_per_cell) == seeds[: grid.episodes_per_cell]
    offset = compose_config().greedy_eval.seed_offset  # the in-training greedy episodes' offset
    for seed in range(0, 100_000, 7):
        train = {"seed": seed, "greedy_eval": {"seed_offset": offset}}
        assert not set(seeds) & training_seeds(train)
        check_disjoint_seeds(seeds, [("agent", train)])
    train = compose_config("seed=5")
    assert training_seeds(train) == {5} | {100005 + i for i in range(train.greedy_eval.episodes)}
    with pytest.raises(EvaluationError, match=r"eval.seed_base.*training seeds"):
        check_disjoint_seeds(evaluation_seeds(dict(grid, seed_base=100000)), [("agent", train)])


# -- evaluate.py end to end -------------------------------------------------------------------------
def test_sweep_evaluation_writes_reports_and_plots(sweep_evaluation):
    out_dir, out = sweep_evaluation
    episodes = pd.read_csv(out_dir / "episodes.csv")
    # 4 trained agents + 3 rule-based baselines; 2 scenarios + 1 grid cell, 2 episodes each
    assert len(episodes) == 7 * 3 * 2
    assert sorted(episodes["group"].unique()) == sorted([ADAPTIVE, STATIC, *RULES])
    trained = episodes[~episodes["group"].str.startswith("rule_")]
    assert set(zip(trained["group"], trained["training_seed"], strict=True)) == {
        (ADAPTIVE, 0),
        (ADAPTIVE, 1),
        (STATIC, 0),
        (STATIC, 1),
    }
    # every agent meets the same seeds in every scenario and cell
    for _, rows in episodes.groupby(["group", "training_seed", "scenario"], dropna=False):
        assert sorted(rows["eval_seed"]) == [1_000_000, 1_000_001]
    assert set(episodes["scenario"]) == {"highway-v0", "highway-fast-v0", "grid"}
    assert {"collision", "env_return", "mean_speed", "ttc_violations_1.5s", "min_ttc"} <= set(
        episodes.columns
    )
    assert set(episodes["collision"]) <= {0.0, 1.0}
    report = (out_dir / "report.md").read_text()
    assert f"| {ADAPTIVE} | 2 | 4 | seeds (t, n=2) |" in report
    assert "rule_keep_lane" in report and "not comparable" in report
    assert "Collision rate per density" in report and "Table 1 analogue" in report
    assert "| agent |" in out.stdout  # the tables are printed
    for name in PLOTS:
        path = out_dir / f"{name}.png"
        assert path.read_bytes()[:8] == PNG_SIGNATURE, name
        image = matplotlib.image.imread(path)
        assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert not [p for p in out_dir.iterdir() if p.name.startswith((".report-", ".videos-"))]
    # video=0 (the default) records nothing
    assert not (out_dir / "videos").exists() and episodes["video"].isna().all()


def test_runs_are_grouped_by_config_not_by_experiment_name(sweep_evaluation):
    """The sweep's four runs share experiment_name 'smoke'; the two rewards are two agents, each
    with its two seeds, named by the key in which they differ."""
    out_dir, _ = sweep_evaluation
    episodes = pd.read_csv(out_dir / "episodes.csv")
    for group in (ADAPTIVE, STATIC):
        rows = episodes[episodes["group"] == group]
        assert sorted(rows["training_seed"].unique()) == [0, 1]
        assert len(rows["checkpoint"].unique()) == 2
    report = (out_dir / "report.md").read_text()
    assert f"| {ADAPTIVE} | 2 |" in report and f"| {STATIC} | 2 |" in report


def test_headline_is_stock_highway_v0_printed_first_with_seed_level_rates(sweep_evaluation):
    out_dir, out = sweep_evaluation
    episodes = pd.read_csv(out_dir / "episodes.csv")
    headline = episodes[episodes["scenario"] == "highway-v0"]
    assert set(headline["env_id"]) == {"highway-v0"}
    assert set(headline["lanes"]) == {4} and set(headline["vehicles"]) == {50}
    assert set(headline["group"]) == {ADAPTIVE, STATIC, *RULES}
    printed = out.stdout
    assert printed.index("Headline: `highway-v0`") < printed.index("Whole grid")
    table = printed[printed.index("Headline") : printed.index("Whole grid")]
    header = next(line for line in table.splitlines() if line.startswith("| agent |"))
    for column in (
        "interval unit",
        "collision rate",
        "per-seed collision rates",
        "seed-level 95% (t-interval over seed means)",
        "pooled 95% (Wilson)",
        "mean speed [m/s]",
        "native return",
    ):
        assert f"| {column} |" in header, column
    row = next(line for line in table.splitlines() if line.startswith(f"| {ADAPTIVE} |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    rates = headline[headline["group"] == ADAPTIVE].groupby("training_seed")["collision"].mean()
    assert cells[3] == "seeds (t, n=2)"  # the interval unit
    assert cells[5] == ", ".join(f"{r:.2f}" for r in rates)  # per-seed rates, seed 0 then 1
    assert cells[6].startswith("**[")  # the seed-level interval is the one to quote
    assert any(line.startswith("| rule_idm_mobil |") for line in table.splitlines())
    assert "quote the **bold** interval" in table


def test_same_checkpoint_twice_gives_identical_numbers(sweep, sweep_evaluation, tmp_path):
    checkpoint = checkpoint_of(sweep)
    runs = []
    for i in range(2):
        out = run_script(
            "evaluate.py",
            f"checkpoint={checkpoint}",
            "eval=smoke",
            "include_rule_based=false",
            f"hydra.run.dir={tmp_path / str(i)}",
        )
        assert out.returncode == 0, out.stderr
        runs.append(pd.read_csv(tmp_path / str(i) / "episodes.csv"))
    first, second = runs
    assert len(first) == 6  # 2 scenarios + 1 grid cell, 2 episodes each
    pd.testing.assert_frame_equal(first, second)
    # the same episodes as in the sweep's evaluation: other agents do not change an agent's numbers
    in_sweep = pd.read_csv(sweep_evaluation[0] / "episodes.csv")
    in_sweep = in_sweep[in_sweep["checkpoint"] == str(checkpoint)].reset_index(drop=True)
    metric_columns = [c for c in first.columns if c not in ID_COLUMNS]
    pd.testing.assert_frame_equal(first[metric_columns], in_sweep[metric_columns])


def test_batched_episodes_give_the_same_rows(sweep, tmp_path):
    """Episodes run together as a batched env (``batch_envs``) give the rows of one episode at a
    time, in the same order: the trained agent, every rule baseline, shielded ones included. With
    batches of 3, one batch holds the two density cells' episodes (3 of the 4: simulations of
    different traffic in one batched env) and another the rest with the next cell's. The same
    with the batches in two processes forked from ``evaluate.py``'s."""
    runs = []
    for batch, workers in ((1, 1), (3, 1), (3, 2)):
        out = run_script(
            "evaluate.py",
            f"checkpoint={checkpoint_of(sweep)}",
            "eval=smoke",
            "eval.densities=[0.5,1.5]",
            "shield@rule_shield=ttc",
            f"batch_envs={batch}",
            f"workers={workers}",
            f"hydra.run.dir={tmp_path / f'{batch}-{workers}'}",
        )
        assert out.returncode == 0, out.stderr
        runs.append(pd.read_csv(tmp_path / f"{batch}-{workers}" / "episodes.csv"))
    one_at_a_time, batched, in_two_processes = runs
    assert len(one_at_a_time) == 6 * 8  # the agent, 3 rule baselines, 2 shielded ones
    assert one_at_a_time.groupby("scenario")["vehicles"].nunique()["grid"] == 2  # two traffics
    pd.testing.assert_frame_equal(one_at_a_time, batched)
    # the batches of every agent shared by two processes forked from evaluate.py's
    assert "batches in 2 processes (forked)" in out.stdout
    pd.testing.assert_frame_equal(one_at_a_time, in_two_processes)


def children_of(pid: int) -> list[int]:
    """The live child processes of ``pid`` (from /proc: field 4 of ``stat`` is the parent)."""
    children = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            children.append(int(stat.parent.name))
    return children


def test_ctrl_c_stops_every_worker_and_writes_no_report(sweep, tmp_path):
    """Ctrl-C (SIGINT to the terminal's process group) during a parallel evaluation: the worker
    processes stop at once, evaluate.py exits 130 with one line, and no report is left."""
    out_dir, log = tmp_path / "out", tmp_path / "console.log"
    with open(log, "w") as console:
        process = subprocess.Popen(
            [sys.executable, "-u", "evaluate.py", f"checkpoint={checkpoint_of(sweep)}"]
            + ["workers=2", f"hydra.run.dir={out_dir}"],  # the default grid: minutes of episodes
            cwd=REPO_ROOT,
            env=dict(os.environ, SDL_VIDEODRIVER="dummy", OMP_NUM_THREADS="1"),
            stdout=console,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
    try:
        deadline = time.monotonic() + 120
        while "batches in 2 processes (forked)" not in log.read_text():
            assert process.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.2)
        while len(children := children_of(process.pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.1)  # the pool forks its workers right after that line
        assert len(children) == 2
        time.sleep(2)  # into their first batches
        os.killpg(process.pid, signal.SIGINT)
        process.wait(timeout=60)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    lines = log.read_text().strip().splitlines()
    assert process.returncode == 130, lines[-20:]
    assert lines[-1] == "error: interrupted: the evaluation stopped before its report was complete"
    assert not any(Path(f"/proc/{child}").exists() for child in children)
    assert not out_dir.exists()


def test_metrics_use_the_evaluations_feature_horizons_for_every_agent(
    sweep, compose_config, tmp_path
):
    """TTC and headway are capped at ``eval.features``' horizons whatever the agent's own
    ``env.features``: the same policy recorded as trained with a 3 s TTC horizon gets the same
    metrics. Changing the evaluation's horizon changes the TTC metrics only: the policy's input
    does not depend on it (the same episodes), only its shaped return (its own reward) may change."""
    from omegaconf import OmegaConf

    from safelane.checkpoint import load_agent
    from safelane.evaluation.runner import Agent, evaluate_agents

    state = load_agent(checkpoint_of(sweep))
    own = Agent("own", 0, state.config, state.path, state)
    short = copy.deepcopy(state.config)
    short["env"]["features"]["ttc_horizon"] = 3.0  # its env.features as if trained with 3 s
    shorter = Agent("short", 0, short, state.path, state)

    def evaluate(*overrides):
        cfg = compose_config("eval=smoke", *overrides, config_name="evaluate")
        cfg = OmegaConf.to_container(cfg, resolve=False)
        cfg.pop("output_dir")
        frame = pd.DataFrame(evaluate_agents(cfg, [own, shorter], log=lambda *_: None))
        return [
            rows.drop(columns="group").reset_index(drop=True) for _, rows in frame.groupby("group")
        ]

    a, b = evaluate()
    pd.testing.assert_frame_equal(a, b)
    assert (a["min_ttc"] > 3.0).any()  # capped at the evaluation's 10 s, not the agent's 3 s
    capped, _ = evaluate("eval.features.ttc_horizon=3.0")
    assert (capped["min_ttc"] <= 3.0).all() and not capped["min_ttc"].equals(a["min_ttc"])
    same = ["collision", "env_return", "distance", "length", "lane_changes", "unsafe_headway_1s"]
    pd.testing.assert_frame_equal(capped[same], a[same])


def test_video_records_the_first_headline_episodes(
    sweep, sweep_evaluation, compose_config, tmp_path
):
    import imageio

    from safelane.checkpoint import load_agent
    from safelane.env import highway_config
    from safelane.evaluation.runner import cell_env_config, scenario_cells
    from safelane.evaluation.video import headless_viewer
    from safelane.sim import make_highway

    checkpoint = checkpoint_of(sweep)
    out_dir = tmp_path / "video"
    out = run_script(
        "evaluate.py",
        f"checkpoint={checkpoint}",
        "eval=smoke",
        "eval.rule_policies=[idm_mobil]",
        "video=1",
        f"hydra.run.dir={out_dir}",
    )
    assert out.returncode == 0, out.stderr
    episodes = pd.read_csv(out_dir / "episodes.csv")
    recorded = episodes[episodes["video"].notna()]
    assert len(recorded) == 2  # the first headline episode of each agent
    assert set(recorded["scenario"]) == {"highway-v0"} and set(recorded["eval_seed"]) == {1_000_000}
    report = (out_dir / "report.md").read_text()
    for row in recorded.itertuples():
        path = out_dir / row.video
        assert f"`{row.video}`" in report
        reader = imageio.get_reader(path)
        frames = reader.count_frames()
        first = reader.get_data(0).astype(float)
        reader.close()
        # every 15 Hz simulation frame of the episode, and its first (MoviePy 1 repeats the last)
        assert int(row.length) * 15 + 1 <= frames <= int(row.length) * 15 + 2, (path, frames)
        assert first.shape[:2] == (150, 600) and first.std() > 10  # a drawn road, not black
    # the video shows the episode that was played: the scene of the rollout's reset, not that of
    # TorchRL's seeding reset before it
    grid = compose_config("eval=smoke", config_name="evaluate").eval
    config = load_agent(checkpoint).config
    env_cfg = cell_env_config(
        config["env"], scenario_cells(grid)[0], grid.env_overrides, grid.features
    )
    highway = make_highway(
        "highway-v0", config=highway_config(env_cfg), fast_sim=True, render_mode="rgb_array"
    )
    headless_viewer(highway)
    highway.reset(seed=1_000_000)
    seeded = highway.render().astype(float)
    highway.reset()
    played = highway.render().astype(float)
    highway.close()
    assert np.abs(first - played).mean() < 0.5 * np.abs(first - seeded).mean()
    # recording changes nothing: the metrics are those of the run without video
    without = pd.read_csv(sweep_evaluation[0] / "episodes.csv")
    without = without[without["checkpoint"] == str(checkpoint)].reset_index(drop=True)
    trained = episodes[episodes["checkpoint"] == str(checkpoint)].reset_index(drop=True)
    metric_columns = [c for c in trained.columns if c not in ID_COLUMNS]
    pd.testing.assert_frame_equal(trained[metric_columns], without[metric_columns])


# -- bad input --------------------------------------------------------------------------------------
def bad_inputs(sweep: Path, tmp: Path) -> dict[str, tuple[list[str], str]]:
    checkpoint = next(sweep.rglob("checkpoint_60.pt"))
    truncated, corrupt = tmp / "truncated.pt", tmp / "corrupt.pt"
    data = checkpoint.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    corrupt.write_bytes(b"not a checkpoint" * 100)
    (tmp / "empty_sweep").mkdir()
    seed0 = checkpoint_of(sweep, seed=0)
    # the same run twice in one sweep: the same training config and seed
    for copy_name in ("run", "run_copy"):
        shutil.copytree(seed0.parent.parent, tmp / "twice" / copy_name)
    return {
        "missing": ([f"checkpoint={tmp / 'nope.pt'}"], "checkpoint not found"),
        "truncated": ([f"checkpoint={truncated}"], "corrupt or truncated"),
        "corrupt": ([f"checkpoint={corrupt}"], "corrupt or truncated"),
        "observation_size": (
            [f"checkpoint={checkpoint}", "+eval.env_overrides.observation_vehicles=5"],
            "observation shape",
        ),
        "action_size": (
            [f"checkpoint={checkpoint}", "+eval.env_overrides.actions=meta"],
            "actions",
        ),
        "neither": ([], "give checkpoint"),
        "both": ([f"checkpoint={checkpoint}", f"sweep_dir={sweep}"], "not both"),
        "empty_sweep": ([f"sweep_dir={tmp / 'empty_sweep'}"], "empty sweep"),
        "zero_episodes": (
            [f"checkpoint={checkpoint}", "eval.episodes_per_cell=0"],
            "episodes_per_cell",
        ),
        "empty_grid": ([f"checkpoint={checkpoint}", "eval.densities=[]"], "eval.densities"),
        "seed_overlap": ([f"checkpoint={seed0}", "eval.seed_base=0"], "eval.seed_base"),
        "same_config_and_seed": ([f"sweep_dir={tmp / 'twice'}"], "same training config and seed"),
        "scenario_key": (
            [f"checkpoint={checkpoint}", "+eval.scenarios.highway-v0.actions=meta"],
            "eval.scenarios.highway-v0.actions",
        ),
    }


@pytest.mark.parametrize(
    "case",
    [
        "missing",
        "truncated",
        "corrupt",
        "observation_size",
        "action_size",
        "neither",
        "both",
        "empty_sweep",
        "zero_episodes",
        "empty_grid",
        "seed_overlap",
        "same_config_and_seed",
        "scenario_key",
    ],
)
def test_bad_input_exits_2_with_one_line(sweep, tmp_path, case):
    args, message = bad_inputs(sweep, tmp_path)[case]
    out_dir = tmp_path / "out"
    out = run_script("evaluate.py", *args, "eval=smoke", f"hydra.run.dir={out_dir}")
    assert out.returncode == 2, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), out.stderr
    assert message in lines[0]
    assert "Traceback" not in out.stderr + out.stdout
    written = {p.name for p in out_dir.iterdir()} if out_dir.exists() else set()
    assert not written & {"episodes.csv", "report.md", "videos", *(f"{n}.png" for n in PLOTS)}
    assert not [name for name in written if name.startswith((".report-", ".videos-"))]
    shutil.rmtree(out_dir, ignore_errors=True)


@pytest.mark.parametrize(
    "override, message",
    [
        (
            "eval.scenarios.highway-v0.id=merge-v0",
            "eval.scenarios.highway-v0.id='merge-v0' is unknown",
        ),
        ("~eval.scenarios.highway-v0.duration", "does not fix ['duration']"),
        ("eval.scenarios.highway-v0.simulation_frequency=0", "simulation_frequency=0"),
        ("eval.headline=nowhere", "eval.headline='nowhere' is not a scenario"),
        ("eval.episodes_per_scenario=0", "eval.episodes_per_scenario=0"),
        ("eval.features.ttc_horizon=-1", "ttc_horizon"),
        ("+eval.features.lanes_count=3", "eval.features.lanes_count is not a known setting"),
        ("eval.report.infeasible_above=1.5", "eval.report.infeasible_above"),
        ("video=3", "more than the headline's eval.episodes_per_scenario=2"),
        ("video=-1", "video=-1"),
        ("batch_envs=0", "batch_envs=0"),
    ],
)
def test_bad_evaluation_settings_are_one_line_errors(compose_config, override, message):
    """Checked before any env is built (evaluate.py prints them as ``error: ...``, exit code 2,
    like the cases above)."""
    from omegaconf import OmegaConf

    from safelane.evaluation.config import validate_config

    cfg = compose_config("eval=smoke", "checkpoint=x.pt", override, config_name="evaluate")
    cfg = OmegaConf.to_container(cfg, resolve=False)
    cfg.pop("output_dir")
    with pytest.raises(EvaluationError) as error:
        validate_config(cfg)
    assert message in str(error.value) and "\n" not in str(error.value)
