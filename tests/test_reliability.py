"""Reliable runs: resume after SIGKILL, atomic checkpoints, validated configs, determinism."""

import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from conftest import REPO_ROOT, run_script

from safelane.checkpoint import CheckpointError, CheckpointManager, load_agent
from safelane.trainer import has_cpp_compiler

RUN = [
    "experiment=smoke",
    "budget.total_frames=200",
    "budget.frames_per_batch=20",
    "budget.init_random_frames=40",
    "budget.updates_per_batch=4",
    "checkpoint.interval_frames=20",
    "checkpoint.keep=2",
    "greedy_eval.interval_frames=100",
    "replay.capacity=500",
]


def command(*args):
    return [sys.executable, str(REPO_ROOT / "train.py"), *args]


def environment():
    return dict(os.environ, SDL_VIDEODRIVER="dummy")


def train(run_dir, *args, timeout=300, env=None):
    return run_script(
        "train.py",
        *RUN,
        *args,
        f"hydra.run.dir={run_dir}",
        env=environment() if env is None else env,
        timeout=timeout,
    )


def kill_after_checkpoint(run_dir: Path, frames: int, *args) -> None:
    """Start training, SIGKILL it as soon as ``checkpoint_<frames>.pt`` exists."""
    process = subprocess.Popen(
        command(*RUN, *args, f"hydra.run.dir={run_dir}"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=environment(),
    )
    target = run_dir / "checkpoints" / f"checkpoint_{frames}.pt"
    deadline = time.time() + 240
    while not target.exists():
        assert process.poll() is None, "training ended before it could be killed"
        assert time.time() < deadline
        time.sleep(0.02)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()


def final_weights(run_dir: Path):
    return load_agent(CheckpointManager(run_dir / "checkpoints").latest())


def logs(run_dir: Path) -> dict[str, list[str]]:
    root = run_dir / "logs" / "scalars"
    out = {
        str(p.relative_to(root)): p.read_text().splitlines()
        for p in sorted(root.rglob("*.csv"))
        if not str(p.relative_to(root)).startswith("time")  # wall clock
    }
    out["episodes.csv"] = (run_dir / "episodes.csv").read_text().splitlines()
    return out


def assert_same_weights(a, b) -> None:
    for part in ("actor", "loss_module"):
        weights_a, weights_b = getattr(a, part), getattr(b, part)
        assert weights_a.keys() == weights_b.keys()
        for key in weights_a:
            assert torch.equal(weights_a[key], weights_b[key]), f"{part}.{key} differs"


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("uninterrupted") / "run"
    out = train(run_dir)
    assert out.returncode == 0, out.stderr
    return run_dir


def test_same_seed_twice_gives_identical_logs_and_weights(uninterrupted, tmp_path):
    out = train(tmp_path / "again")
    assert out.returncode == 0, out.stderr
    assert logs(tmp_path / "again") == logs(uninterrupted)
    assert_same_weights(final_weights(tmp_path / "again"), final_weights(uninterrupted))


def test_fast_and_stock_simulation_train_identically(uninterrupted, tmp_path):
    out = train(tmp_path / "stock", "env.fast_sim=false")
    assert out.returncode == 0, out.stderr
    assert logs(tmp_path / "stock") == logs(uninterrupted)
    assert_same_weights(final_weights(tmp_path / "stock"), final_weights(uninterrupted))


def test_resume_after_two_sigkills_matches_the_uninterrupted_run(uninterrupted, tmp_path):
    run_dir = tmp_path / "killed"
    kill_after_checkpoint(run_dir, 40)  # during the random warm-up frames
    kill_after_checkpoint(run_dir, 120)  # later, while learning
    out = train(run_dir)  # the same command again: resumes from the last checkpoint
    assert out.returncode == 0, out.stderr
    assert "resuming" in out.stdout
    state = final_weights(run_dir)
    assert state.frames == 200
    resumed_logs, reference = logs(run_dir), logs(uninterrupted)
    for name, rows in resumed_logs.items():
        steps = [row.split(",")[0 if name != "episodes.csv" else 0] for row in rows]
        assert len(steps) == len(set(steps)), f"duplicated rows in {name}"
    assert resumed_logs == reference  # nothing missing, nothing repeated
    assert_same_weights(state, final_weights(uninterrupted))
    # only the last K checkpoints are kept, each complete
    names = sorted(p.name for p in (run_dir / "checkpoints").iterdir())
    assert names == [
        "checkpoint_180.pt",
        "checkpoint_200.pt",
        "replay_180",
        "replay_200",
        "resume_180.pt",
        "resume_200.pt",
    ]


def test_resuming_a_finished_run_does_nothing(uninterrupted):
    before = logs(uninterrupted)
    out = train(uninterrupted)
    assert out.returncode == 0, out.stderr
    assert "nothing to do" in out.stdout
    assert logs(uninterrupted) == before


def test_resume_refuses_a_different_config(uninterrupted):
    out = train(uninterrupted, "agent.lr=0.5")
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0
    assert "agent.lr" in out.stderr and "Traceback" not in out.stderr


def test_resume_false_refuses_to_overwrite(uninterrupted):
    out = train(uninterrupted, "resume=false")
    assert out.returncode == 2 and "resume=true" in out.stderr


def test_kill_during_checkpoint_write_keeps_previous(uninterrupted, tmp_path):
    agent = load_agent(CheckpointManager(uninterrupted / "checkpoints").latest())
    manager = CheckpointManager(tmp_path, keep=2)
    entries = {
        "config": agent.config,
        "observation_shape": list(agent.observation_shape),
        "num_actions": agent.num_actions,
        "actor": agent.actor,
        "loss_module": agent.loss_module,
    }
    manager.save(entries, {"counters": {}}, 10)
    # a write killed midway leaves only temporary files behind
    (tmp_path / "resume_20.pt.tmp").write_bytes(b"partial")
    (tmp_path / "checkpoint_20.pt.tmp").write_bytes(b"partial")
    assert manager.latest() == tmp_path / "checkpoint_10.pt"
    assert load_agent(manager.latest()).frames == 10


@pytest.mark.parametrize("damage", ["truncate", "random"])
def test_corrupt_checkpoint_is_detected(uninterrupted, tmp_path, damage):
    good = CheckpointManager(uninterrupted / "checkpoints").latest()
    bad = tmp_path / "checkpoint_200.pt"
    data = good.read_bytes()
    bad.write_bytes(data[: len(data) // 2] if damage == "truncate" else os.urandom(len(data)))
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_agent(bad)
    with pytest.raises(CheckpointError, match="not found"):
        load_agent(tmp_path / "missing.pt")
    # resuming a run whose latest checkpoint is damaged fails with one line
    run_dir = tmp_path / "run"
    (run_dir / "checkpoints").mkdir(parents=True)
    (run_dir / "checkpoints" / "checkpoint_200.pt").write_bytes(bad.read_bytes())
    out = train(run_dir)
    assert out.returncode == 2
    assert out.stderr.startswith("error:") and "corrupt or truncated" in out.stderr
    assert "Traceback" not in out.stderr


def test_non_finite_loss_stops_and_keeps_last_good_checkpoint(tmp_path):
    run_dir = tmp_path / "diverging"
    out = train(run_dir, "agent.lr=1e30")
    assert out.returncode == 3, out.stderr
    assert "non-finite" in out.stderr and "Traceback" not in out.stderr
    kept = CheckpointManager(run_dir / "checkpoints").latest()
    assert kept is not None
    state = load_agent(kept)
    assert all(torch.isfinite(v).all() for v in state.actor.values())


BAD_INPUTS = [
    ("agent.gamma=0", "agent.gamma"),
    ("agent.gamma=1.5", "agent.gamma"),
    ("agent.lr=-0.001", "agent.lr"),
    ("replay.alpha=-0.5", "replay.alpha"),
    ("replay.beta_start=1.5", "replay.beta_start"),
    ("replay.beta_end=-0.1", "replay.beta_end"),
    ("agent.target_updater.tau=0", "agent.target_updater.tau"),
    ("agent.target_updater.tau=1.5", "agent.target_updater.tau"),
    ("agent/target_updater=hard agent.target_updater.interval=0", "agent.target_updater.interval"),
    ("agent.eps_end=0.9", "agent.eps_end"),  # above eps_start ...
    ("budget.frames_per_batch=400", "budget.frames_per_batch"),  # > total_frames (200)
    ("greedy_eval.episodes=0", "greedy_eval.episodes"),
    ("env.id=merge-v0", "env.id"),
    ("reward=fancy", "reward/fancy"),
    ("experiment=fancy", "experiment/fancy"),
    ("reward.ttc_weight=-1", "reward.ttc_weight"),
    ("reward.collision_penalty=-5", "reward.collision_penalty"),
    ("agent.lrr=0.1", "agent.lrr"),
    ("env.lanes_count=0", "env.lanes_count"),
    ("replay.kind=lifo", "replay.kind"),
    ("budget.updates_per_batch=0", "budget.updates_per_batch"),
    ("+env.features.lane_width=0", "env.features.lane_width"),
    ("env.longitudinal=warp", "env.longitudinal"),
    ("env.idm_target_speed=0", "env.idm_target_speed"),
    ("env.idm_time_gap=0", "env.idm_time_gap"),
    ("env.idm_time_gap=1.0 env.actions=meta", "env.idm_time_gap=1.0 needs the IDM ego"),
    ("env.idm_acceleration_exponent=21", "env.idm_acceleration_exponent"),
    ("env.idm_acceleration_exponent=8 env.longitudinal=fixed", "exponent=8 needs the IDM ego"),
    ("env.observation_scales.y_scale=0", "env.observation_scales.y_scale"),
    ("shield=ttc shield.min_front_ttc=-1", "shield.min_front_ttc"),
    ("shield=ttc shield.merge_alongside=-1", "shield.merge_alongside"),
    # values a loose check would read as something else
    ("env.fast_sim=1", "env.fast_sim=1 is not a boolean"),
    ("agent.double_dqn=yes", "agent.double_dqn='yes' is not a boolean"),
    ("reward.proximity_scaling=yes", "reward.proximity_scaling='yes' is not a boolean"),
    ("reward.lane_change_window=5.5", "reward.lane_change_window=5.5 is not an integer"),
    ("env.idm_target_speed=1e300", "env.idm_target_speed=1e+300 is out of range"),
    ("seed=4294967296", "seed=4294967296 is out of range"),
    ("agent.compile=yes", "agent.compile='yes' is not a boolean: must be true or false (or auto)"),
]


@pytest.mark.parametrize("override, key", BAD_INPUTS)
def test_bad_input_fails_fast_with_one_line(tmp_path, override, key):
    run_dir = tmp_path / "run"
    args = [override, "agent.eps_start=0.5"] if "eps_end" in override else override.split()
    out = train(run_dir, *args, timeout=60)
    assert out.returncode == 2, out.stderr
    message = out.stderr.strip()
    assert message.startswith("error:") and "\n" not in message, message
    assert key in message and "Traceback" not in message
    assert not run_dir.exists(), "no run directory is left behind"


@pytest.mark.parametrize(
    "sweep, message",
    [
        (["experiment=full,fancy", "seed=0", *RUN[1:]], "experiment/fancy"),
        (["reward=adaptive,static", *RUN], "share the run directory"),
    ],
)
def test_bad_sweep_fails_before_any_run(tmp_path, sweep, message):
    sweep_dir = tmp_path / "sweep"
    out = run_script(
        "train.py", "-m", *sweep, f"hydra.sweep.dir={sweep_dir}", env=environment(), timeout=60
    )
    assert out.returncode == 2 and message in out.stderr
    assert not sweep_dir.exists()


@pytest.mark.skipif(
    not has_cpp_compiler(),
    reason="torch.compile needs a C++ compiler on a CPU (the test below checks the refusal)",
)
def test_a_compiled_update_trains_and_resumes_exactly_after_a_sigkill(uninterrupted, tmp_path):
    """``agent.compile=true``: the update step runs as ``torch.compile``'d programs. Each
    process compiles afresh, and a run killed mid-learning resumes to the uninterrupted compiled
    run's logs and weights, bit for bit; against eager, the same maths to float rounding."""
    compiled = ["agent.compile=true"]
    out = train(tmp_path / "reference", *compiled)
    assert out.returncode == 0, out.stderr
    run_dir = tmp_path / "killed"
    kill_after_checkpoint(run_dir, 120, *compiled)
    out = train(run_dir, *compiled)
    assert out.returncode == 0 and "resuming" in out.stdout, out.stderr
    assert logs(run_dir) == logs(tmp_path / "reference")
    assert_same_weights(final_weights(run_dir), final_weights(tmp_path / "reference"))
    eager, fast = final_weights(uninterrupted).actor, final_weights(run_dir).actor
    for key, value in eager.items():
        torch.testing.assert_close(fast[key], value, rtol=1e-3, atol=1e-4)


def test_refused_resume_leaves_the_run_directory_untouched(uninterrupted):
    saved = (uninterrupted / ".hydra" / "config.yaml").read_text()
    for args in (["resume=false"], ["agent.lr=0.5"]):
        out = train(uninterrupted, *args)
        assert out.returncode == 2, out.stderr
        assert (uninterrupted / ".hydra" / "config.yaml").read_text() == saved


def test_batched_shielded_run_resumes_exactly_after_sigkills(tmp_path):
    """env.num_envs=2 (a SerialEnv) with shield=ttc in dense traffic: two simulations step side by
    side, and the action mask (in the replay buffer, the collector's step and the env's action spec,
    which ActionMask updates) and both simulators survive two SIGKILLs: the run ends exactly as the
    uninterrupted one. (One test for both: each costs four training runs.)"""
    batched = ["env.num_envs=2", "shield=ttc", "env.vehicles_count=30", "env.vehicles_density=2.0"]
    out = train(tmp_path / "reference", *batched)
    assert out.returncode == 0, out.stderr
    run_dir = tmp_path / "killed"
    kill_after_checkpoint(run_dir, 40, *batched)  # during the random warm-up
    kill_after_checkpoint(run_dir, 120, *batched)
    state = torch.load(run_dir / "checkpoints" / "resume_120.pt", weights_only=False)
    simulators = pickle.loads(state["simulators"])
    egos = [simulator.unwrapped.vehicle.position.tolist() for simulator in simulators]
    assert len(egos) == 2 and egos[0] != egos[1]  # two different simulations
    out = train(run_dir, *batched)
    assert out.returncode == 0 and "resuming" in out.stdout, out.stderr
    assert logs(run_dir) == logs(tmp_path / "reference")
    assert_same_weights(final_weights(run_dir), final_weights(tmp_path / "reference"))
    # evaluation runs the agent in one simulation, whatever env.num_envs it trained with
    checkpoint = CheckpointManager(run_dir / "checkpoints").latest()
    evaluated = run_script(
        "evaluate.py",
        f"checkpoint={checkpoint}",
        "eval=smoke",
        "include_rule_based=false",
        f"hydra.run.dir={tmp_path / 'evaluation'}",
        env=environment(),
        timeout=300,
    )
    assert evaluated.returncode == 0, evaluated.stderr
    assert (tmp_path / "evaluation" / "report.md").is_file()


def test_num_envs_must_divide_the_batch(tmp_path):
    out = train(tmp_path / "run", "env.num_envs=3")
    assert out.returncode == 2
    assert (
        "budget.frames_per_batch=20 is out of range: must be a multiple of env.num_envs (3)"
        in out.stderr
    )


def test_compile_true_without_a_cpp_compiler_is_one_line_and_auto_runs_eager(tmp_path, monkeypatch):
    """torch.compile needs a C++ compiler on a CPU: ``agent.compile=true`` without one is a
    config error before training; ``auto`` trains eagerly."""
    from safelane.trainer import AUTO_COMPILE_MIN_UPDATES, compiles

    no_compiler = str(Path(sys.executable).parent)  # the venv's bin: python, no g++
    out = train(
        tmp_path / "run",
        "agent.compile=true",
        timeout=120,
        env=dict(environment(), PATH=no_compiler),
    )
    assert out.returncode == 2, out.stderr
    assert out.stderr.startswith("error: agent.compile=true needs a C++ compiler")
    assert out.stderr.count("\n") == 1 and not (tmp_path / "run").exists()
    monkeypatch.setenv("PATH", no_compiler)
    monkeypatch.delenv("CXX", raising=False)
    assert not compiles("auto", AUTO_COMPILE_MIN_UPDATES)
