"""train.py end to end, through Hydra, as a user runs it."""

import os
from pathlib import Path

import numpy as np
import pytest
import tensordict.utils as tensordict_utils
import torch
from conftest import REPO_ROOT, run_script
from torchrl.envs.transforms import ExcludeTransform

from safelane import trainer
from safelane.checkpoint import load_agent
from safelane.env import longitudinal

PRESETS = ["baseline", "full", "no_adaptive", "no_per", "single_objective"]  # the paper's agents
#: every preset in conf/experiment/ (the paper's, smoke, issue #21's candidates)
ALL_PRESETS = sorted(p.stem for p in (REPO_ROOT / "conf" / "experiment").glob("*.yaml"))
SMALL = [
    "budget=smoke",
    "replay.capacity=1000",
    "env.vehicles_count=10",
    "env.duration=10",
    "greedy_eval.episodes=1",
    "greedy_eval.interval_frames=40",
    "checkpoint.interval_frames=40",
    "progress_bar=false",
]


def run_train(*args, cwd=REPO_ROOT, timeout=300):
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", HYDRA_FULL_ERROR="1")
    return run_script("train.py", *args, cwd=cwd, env=env, timeout=timeout)


def scalars(run_dir: Path) -> dict[str, list[tuple[int, float]]]:
    out = {}
    root = run_dir / "logs" / "scalars"
    for path in root.rglob("*.csv"):
        rows = [line.split(",") for line in path.read_text().splitlines()]
        out[str(path.relative_to(root).with_suffix(""))] = [(int(s), float(v)) for s, v in rows]
    return out


@pytest.mark.parametrize("preset", ALL_PRESETS)
def test_every_preset_composes(preset):
    out = run_train(f"experiment={preset}", "--cfg", "job")
    assert out.returncode == 0, out.stderr
    assert f"experiment_name: {preset}" in out.stdout


def test_presets_select_the_paper_components(compose_config):
    baseline = compose_config("experiment=baseline")
    assert (baseline.reward.name, baseline.replay.kind, baseline.agent.target_updater.kind) == (
        "static",
        "uniform",
        "hard",
    )
    full = compose_config("experiment=full")
    assert (full.reward.name, full.replay.kind, full.agent.target_updater.kind) == (
        "adaptive",
        "prioritized",
        "soft",
    )
    assert full.agent.double_dqn and full.agent.gamma == 0.99 and full.agent.lr == 1e-3
    assert compose_config("experiment=no_adaptive").reward.name == "fixed_thresholds"
    assert compose_config("experiment=no_per").replay.kind == "uniform"
    assert compose_config("experiment=single_objective").reward.name == "single_objective"
    default = compose_config()
    assert (default.reward.name, default.replay.kind) == ("adaptive", "prioritized")


def test_the_best_agent_candidates_build_on_the_shielded_baseline(compose_config):
    """Issue #21's presets: the static-reward baseline on highway-v0 with IDM braking and the TTC
    shield, within the 30-minute training budget's frames."""
    shielded = compose_config("experiment=shielded")
    assert (shielded.reward.name, shielded.replay.kind, shielded.shield.kind) == (
        "static",
        "uniform",
        "ttc",
    )
    assert (shielded.env.id, longitudinal(shielded.env), shielded.env.num_envs) == (
        "highway-v0",
        "idm",
        10,
    )
    assert shielded.budget.total_frames == 150_000
    speed = compose_config("experiment=shielded_speed")
    assert (speed.reward.progress_weight, list(speed.reward.speed_range)) == (2.0, [20.0, 25.0])
    assert speed.shield.kind == "ttc" and speed.budget.total_frames == 150_000


def test_train_adaptive_prioritized_logs_and_checkpoints(tmp_path):
    run_dir = tmp_path / "run"
    out = run_train("reward=adaptive", "replay=prioritized", *SMALL, f"hydra.run.dir={run_dir}")
    assert out.returncode == 0, out.stderr
    assert (run_dir / ".hydra" / "config.yaml").is_file()  # the resolved config
    logs = scalars(run_dir)
    for name in [
        "train/shaped_return",
        "train/env_return",
        "train/collision",
        "train/mean_speed",
        "train/return_safety",
        "train/ttc_violations_1.5s",
        "train/unsafe_headway_1s",
        "train/loss",
        "train/q_values",
        "train/epsilon",
        "train/beta",
        "time/fps",
        "greedy_eval/shaped_return",
        "greedy_eval/collision",
    ]:
        assert logs.get(name), f"{name} not logged"
    beta = [v for _, v in logs["train/beta"]]
    assert beta[-1] > beta[0]  # annealed towards 1
    epsilon = [v for _, v in logs["train/epsilon"]]
    assert epsilon == sorted(epsilon, reverse=True)
    checkpoint = load_agent(run_dir / "checkpoints" / "checkpoint_60.pt")
    assert checkpoint.frames == 60
    resume = torch.load(run_dir / "checkpoints" / "resume_60.pt", weights_only=False)
    header, *episodes = (run_dir / "episodes.csv").read_text().splitlines()
    assert header.startswith("episode,frame,collision,env_return")
    assert "shaped_return" in header.split(",")
    assert len(episodes) == resume["counters"]["episodes"] > 0
    assert checkpoint.config["reward"]["name"] == "adaptive"
    assert {"optimizer", "egreedy", "simulators", "collector_step", "rng"} <= resume.keys()
    target_keys = [k for k in checkpoint.loss_module if k.startswith("target_value_network")]
    assert target_keys, "the target network is saved"
    assert all(torch.isfinite(v).all() for v in checkpoint.actor.values())


def test_multirun_sweeps_the_five_presets(tmp_path):
    sweep_dir = tmp_path / "sweep"
    out = run_train(
        "-m",
        f"experiment={','.join(PRESETS)}",
        "seed=0",
        *SMALL,
        f"hydra.sweep.dir={sweep_dir}",
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    for preset in PRESETS:
        run_dir = sweep_dir / preset / "seed0"
        assert (run_dir / "checkpoints" / "checkpoint_60.pt").is_file(), preset
        assert (
            load_agent(run_dir / "checkpoints" / "checkpoint_60.pt").config["experiment_name"]
            == preset
        )


def test_slurm_launcher_config_composes():
    out = run_train("hydra/launcher=slurm", "experiment=smoke", "--cfg", "hydra")
    assert out.returncode == 0, out.stderr
    assert "SlurmLauncher" in out.stdout and "cpus_per_task: 2" in out.stdout


@pytest.mark.parametrize("launcher", ["local_parallel", "submitit_local"])
def test_parallel_launchers_run_a_sweep(tmp_path, launcher):
    sweep_dir = tmp_path / "sweep"
    out = run_train(
        "-m",
        f"hydra/launcher={launcher}",
        "experiment=smoke",
        "seed=0,1",
        f"hydra.sweep.dir={sweep_dir}",
        timeout=600,
    )
    assert out.returncode == 0, out.stderr
    for seed in (0, 1):
        assert (sweep_dir / "smoke" / f"seed{seed}" / "checkpoints" / "checkpoint_60.pt").is_file()


def test_epsilon_decays_after_the_warm_up_and_beta_reaches_one_at_the_last_update(tmp_path):
    """Epsilon stays at its start during the random warm-up and then decays linearly over
    ``eps_decay_frames`` policy frames; beta is annealed over exactly the run's updates."""
    run_dir = tmp_path / "run"
    out = run_train(
        *SMALL,
        "budget.total_frames=200",
        "budget.frames_per_batch=20",
        "budget.init_random_frames=60",
        "budget.updates_per_batch=2",
        "agent.eps_start=1.0",
        "agent.eps_end=0.1",
        "agent.eps_decay_frames=100",
        "replay.beta_start=0.4",
        f"hydra.run.dir={run_dir}",
    )
    assert out.returncode == 0, out.stderr
    logs = scalars(run_dir)
    epsilon = dict(logs["train/epsilon"])
    for frame, value in epsilon.items():
        expected = 1.0 - 0.9 * min(max(frame - 60, 0), 100) / 100
        assert value == pytest.approx(expected, abs=1e-6), frame
    beta = dict(logs["train/beta"])  # logged after each batch's updates: 2 per batch from frame 60
    assert sorted(beta) == list(range(20, 201, 20))
    updates = {frame: 2 * ((frame - 60) // 20 + 1) if frame >= 60 else 0 for frame in beta}
    for frame, value in beta.items():
        assert value == pytest.approx(0.4 + 0.6 * updates[frame] / 16, abs=1e-5), frame
    assert beta[180] < 0.99 and beta[200] == pytest.approx(1.0, abs=1e-5)


def test_greedy_evaluation_batched_gives_the_single_env_metrics(compose_config):
    """The in-training greedy evaluation runs its episodes as one batched env
    (``greedy_eval.episodes`` sub-envs): the metrics of the same episodes one at a time."""
    from safelane import metrics as episode
    from safelane.env import make_env, step_duration
    from safelane.torchrl_access import sub_envs
    from safelane.trainer import evaluate_greedy, greedy_eval_batch, make_parts

    cfg = compose_config("experiment=smoke", "greedy_eval.episodes=3", "env.vehicles_count=20")
    parts = make_parts(cfg)
    assert len(sub_envs(parts.eval_env)) == 3
    single = make_env(cfg.env, cfg.reward, cfg.metrics, shield_cfg=cfg.shield)
    table, seconds = episode.episode_metrics(cfg.metrics), step_duration(cfg.env)
    seeds = [100, 101, 102]
    batched = evaluate_greedy(parts.eval_env, parts.actor, seeds, table, seconds)
    one_at_a_time = evaluate_greedy(single, parts.actor, seeds, table, seconds)
    assert batched == one_at_a_time
    # and the seeds matter: other episodes, other metrics
    assert batched != evaluate_greedy(single, parts.actor, [7, 8, 9], table, seconds)
    # more episodes than the batch: batch after batch, the same episodes
    six = [100, 101, 102, 7, 8, 9]
    assert evaluate_greedy(parts.eval_env, parts.actor, six, table, seconds) == evaluate_greedy(
        single, parts.actor, six, table, seconds
    )
    assert [greedy_eval_batch(n) for n in (1, 5, 37, 64, 100)] == [1, 5, 1, 32, 25]


@pytest.mark.skipif(
    not trainer.has_cpp_compiler(), reason="torch.compile needs a C++ compiler on a CPU"
)
@pytest.mark.parametrize("replay", ["prioritized", "uniform"])
def test_the_compiled_update_replays_the_batches_the_eager_one_samples(compose_config, replay):
    """The compiled step draws its indices from the buffer's sampler and gathers the rows
    inside the compiled program: the same batches as ``replay_buffer.sample()`` (indices and
    importance weights), the same priorities written, the same weights up to float rounding."""
    runs = {}
    for compiled in (False, True):
        cfg = compose_config("experiment=smoke", f"replay={replay}", f"agent.compile={compiled}")
        torch.manual_seed(0)
        parts = trainer.make_parts(cfg)
        torch.manual_seed(1)
        parts.replay_buffer.extend(parts.env.rollout(60, break_when_any_done=False))
        seen = []
        # PER's sampler draws from numpy's global stream, the uniform one from torch's
        np.random.seed(2)
        torch.manual_seed(2)
        for _ in range(12):
            loss, grad_norm, index, td_error = parts.update_step()
            trainer.write_priorities(parts.replay_buffer, index, td_error)
            seen.append((index.clone(), loss.item(), td_error.reshape(-1).clone()))
        runs[compiled] = (seen, [p.detach().clone() for p in parts.loss_module.parameters()])
    (eager, eager_params), (compiled, compiled_params) = runs[False], runs[True]
    for (i_e, loss_e, td_e), (i_c, loss_c, td_c) in zip(eager, compiled, strict=True):
        assert torch.equal(i_e, i_c)  # the same draws, so the same priorities were consulted
        assert loss_c == pytest.approx(loss_e, rel=1e-4)
        torch.testing.assert_close(td_c, td_e, rtol=1e-4, atol=1e-6)
    for p_e, p_c in zip(eager_params, compiled_params, strict=True):
        torch.testing.assert_close(p_c, p_e, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize(
    "compiled",
    [
        False,
        pytest.param(
            True,
            marks=pytest.mark.skipif(
                not trainer.has_cpp_compiler(), reason="torch.compile needs a C++ compiler"
            ),
        ),
    ],
)
def test_a_non_finite_loss_is_never_applied(compose_config, compiled):
    """A NaN reward makes the loss NaN: the update step returns it for :func:`trainer.learn` to
    raise on, and neither the Q-network, its target nor Adam's state has moved (eager and
    compiled alike)."""
    from safelane.torchrl_access import stored_steps

    parts = trainer.make_parts(compose_config("experiment=smoke", f"agent.compile={compiled}"))
    parts.replay_buffer.extend(parts.env.rollout(40, break_when_any_done=False))
    parts.update_step()  # a finite step first: Adam's state exists
    before = [t.detach().clone() for t in parts.loss_module.parameters()]
    adam = [v.clone() for s in parts.optimizer.state.values() for v in s.values()]
    stored_steps(parts.replay_buffer)["next", "reward"].fill_(float("nan"))
    loss, _, _, _ = parts.update_step()
    assert not torch.isfinite(loss)
    for old, new in zip(before, parts.loss_module.parameters(), strict=True):
        assert torch.equal(old, new)
    now = [v for s in parts.optimizer.state.values() for v in s.values()]
    assert all(torch.equal(a, b) for a, b in zip(adam, now, strict=True))
    with pytest.raises(trainer.NonFiniteError, match="non-finite loss"):
        trainer.learn(parts, 1, 0)


def test_the_compiled_update_refuses_a_buffer_whose_sample_it_cannot_reproduce(compose_config):
    """The compiled step gathers the stored rows itself: a buffer whose ``sample()`` does more
    (here a transform) is refused in one line instead of being sampled without it."""
    parts = trainer.make_parts(compose_config("experiment=smoke"))
    parts.replay_buffer.append_transform(ExcludeTransform(("next", "reward")))
    with pytest.raises(ValueError, match="transform"):
        trainer.make_update_step(
            parts.loss_module,
            parts.optimizer,
            parts.target_updater,
            parts.replay_buffer,
            8,
            10.0,
            compiled=True,
        )


@pytest.mark.skipif(
    not trainer.has_cpp_compiler(), reason="torch.compile needs a C++ compiler on a CPU"
)
def test_the_compiled_update_does_not_recompile_when_tensordict_meets_a_new_type(compose_config):
    """Dynamo guards on the size of tensordict's tensorclass memo, which grows with every new
    type a TensorDict meets (an evaluation, a checkpoint): the compiled step drops that guard,
    so it compiles once per run instead of ~11 s per new type, then eager past Dynamo's limit."""
    from tensordict import is_tensorclass
    from torch._dynamo.utils import counters

    cfg = compose_config("experiment=smoke", "agent.compile=true")
    parts = trainer.make_parts(cfg)
    parts.replay_buffer.extend(parts.env.rollout(40, break_when_any_done=False))
    parts.update_step()  # compiles
    compiled_graphs = counters["stats"]["unique_graphs"]
    assert compiled_graphs > 0

    class NewType:  # a type the memo has not seen
        pass

    memo = len(tensordict_utils._TENSORCLASS_MEMO)
    assert not is_tensorclass(NewType) and len(tensordict_utils._TENSORCLASS_MEMO) == memo + 1
    loss, grad_norm, _, _ = parts.update_step()
    assert torch.isfinite(loss) and torch.isfinite(grad_norm)
    assert counters["stats"]["unique_graphs"] == compiled_graphs  # no graph compiled again
