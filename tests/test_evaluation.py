"""evaluate.py and safelane.evaluation: metrics on hand-checked episodes, seed disjointness,
reports from real checkpoints, reproducibility, and one-line errors for bad input."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib
import pandas as pd
import pytest
import torch
from conftest import REPO_ROOT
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
ID_COLUMNS = ["group", "training_seed", "checkpoint", "density", "vehicles", "lanes", "eval_seed"]


def run_script(script, *args, timeout=300):
    env = dict(os.environ, SDL_VIDEODRIVER="dummy")
    return subprocess.run(
        [sys.executable, str(REPO_ROOT / script), *args],
        capture_output=True,
        text=True,
        cwd=REPO_ROOT,
        env=env,
        timeout=timeout,
    )


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """Two tiny agents (groups a and b), two training seeds each, from one train.py sweep."""
    sweep_dir = tmp_path_factory.mktemp("sweep")
    out = run_script(
        "train.py",
        "-m",
        "experiment=smoke",
        "experiment_name=a,b",
        "seed=0,1",
        f"hydra.sweep.dir={sweep_dir}",
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    return sweep_dir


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
    env_cfg = dict(smoke_cfg.env, vehicles_count=50, vehicles_density=3.0, duration=20)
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
    seeds = evaluation_seeds(grid)
    assert len(seeds) == grid.episodes_per_cell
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
    # 4 trained agents + 2 rule-based baselines, 1 cell, 2 episodes each
    assert len(episodes) == 12
    assert sorted(episodes["group"].unique()) == ["a", "b", "rule_keep_lane", "rule_mobil"]
    trained = episodes[~episodes["group"].str.startswith("rule_")]
    assert set(zip(trained["group"], trained["training_seed"], strict=True)) == {
        ("a", 0),
        ("a", 1),
        ("b", 0),
        ("b", 1),
    }
    assert set(episodes["eval_seed"]) == {1_000_000, 1_000_001}
    assert {"collision", "env_return", "mean_speed", "ttc_violations_1.5s", "min_ttc"} <= set(
        episodes.columns
    )
    assert set(episodes["collision"]) <= {0.0, 1.0}
    report = (out_dir / "report.md").read_text()
    assert "| a | 4 | 2 training seeds |" in report
    assert "rule_keep_lane" in report and "not comparable" in report
    assert "Collision rate per density" in report and "Table 1 analogue" in report
    assert "| agent |" in out.stdout  # the table is printed
    for name in PLOTS:
        path = out_dir / f"{name}.png"
        assert path.read_bytes()[:8] == PNG_SIGNATURE, name
        image = matplotlib.image.imread(path)
        assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    assert not [p for p in out_dir.iterdir() if p.name.startswith(".report-")]


def test_same_checkpoint_twice_gives_identical_numbers(sweep, sweep_evaluation, tmp_path):
    checkpoint = next(sweep.rglob("checkpoint_60.pt"))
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
    assert len(first) == 2
    pd.testing.assert_frame_equal(first, second)
    # the same episodes as in the sweep's evaluation: other agents do not change an agent's numbers
    in_sweep = pd.read_csv(sweep_evaluation[0] / "episodes.csv")
    in_sweep = in_sweep[in_sweep["checkpoint"] == str(checkpoint)].reset_index(drop=True)
    metric_columns = [c for c in first.columns if c not in ID_COLUMNS]
    pd.testing.assert_frame_equal(first[metric_columns], in_sweep[metric_columns])


# -- bad input --------------------------------------------------------------------------------------
def bad_inputs(sweep: Path, tmp: Path) -> dict[str, tuple[list[str], str]]:
    checkpoint = next(sweep.rglob("checkpoint_60.pt"))
    truncated, corrupt = tmp / "truncated.pt", tmp / "corrupt.pt"
    data = checkpoint.read_bytes()
    truncated.write_bytes(data[: len(data) // 2])
    corrupt.write_bytes(b"not a checkpoint" * 100)
    (tmp / "empty_sweep").mkdir()
    seed0 = next(p for p in sweep.rglob("checkpoint_60.pt") if p.parts[-3] == "seed0")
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
    assert not written & {"episodes.csv", "report.md", *(f"{n}.png" for n in PLOTS)}
    shutil.rmtree(out_dir, ignore_errors=True)
