"""Checkpoints that are safe to share: the agent file loads without running code and is checked
entry by entry; the pickled resume state is read only from the run's own directory."""

import os
import shutil
from pathlib import Path

import pytest
import torch
from conftest import run_script

from safelane import load_agent, load_policy
from safelane.checkpoint import FORMAT_VERSION, CheckpointError, CheckpointManager

SMOKE = ["experiment=smoke", "progress_bar=false"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run") / "smoke"
    out = run_script("train.py", *SMOKE, f"hydra.run.dir={run_dir}")
    assert out.returncode == 0, out.stderr
    return run_dir


@pytest.fixture(scope="module")
def checkpoint(run_dir):
    return CheckpointManager(run_dir / "checkpoints").latest()


class WritesAFile:
    """A pickle payload: unpickling it calls ``Path.touch`` on the marker."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def crafted(checkpoint: Path, path: Path, marker: Path) -> Path:
    """A real agent file whose actor entry unpickles to code (a complete, valid torch file)."""
    state = torch.load(checkpoint, weights_only=True)
    state["actor"] = WritesAFile(marker)
    torch.save(state, path)
    return path


def assert_one_line_error(out, message: str) -> None:
    assert out.returncode == 2, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), out.stderr
    assert message in lines[0], lines[0]
    assert "Traceback" not in out.stderr + out.stdout


def test_the_agent_file_loads_with_weights_only(checkpoint):
    state = torch.load(checkpoint, weights_only=True)  # raises if any entry needs pickle
    assert state["format_version"] == FORMAT_VERSION
    assert {"actor", "loss_module", "config", "observation_shape", "num_actions"} <= state.keys()
    assert not {"simulators", "collector_step", "rng", "optimizer"} & state.keys()


def test_a_pickle_payload_never_runs(checkpoint, tmp_path):
    marker = tmp_path / "payload_ran"
    bad = crafted(checkpoint, tmp_path / "checkpoint_60.pt", marker)
    # the payload is real: loading it the unsafe way runs it
    torch.load(bad, weights_only=False)
    assert marker.exists()
    marker.unlink()

    with pytest.raises(CheckpointError, match="not a safe SafeLane agent file"):
        load_policy(bad)
    assert not marker.exists()
    out = run_script("evaluate.py", f"checkpoint={bad}", "eval=smoke", f"output_dir={tmp_path}/e")
    assert_one_line_error(out, "not a safe SafeLane agent file")
    assert not marker.exists(), "the payload ran"


def test_resume_state_outside_the_run_directory_is_refused(checkpoint, tmp_path):
    """A run dir whose resume file is a link to a file elsewhere (someone else's) is refused
    before it is unpickled; so is a resume file passed to evaluate.py."""
    marker = tmp_path / "payload_ran"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    payload = elsewhere / "resume_60.pt"
    torch.save({"optimizer": WritesAFile(marker)}, payload)

    run_dir = tmp_path / "run"
    shutil.copytree(checkpoint.parent.parent, run_dir)
    (run_dir / "checkpoints" / "resume_60.pt").unlink()
    (run_dir / "checkpoints" / "resume_60.pt").symlink_to(payload)
    out = run_script("train.py", *SMOKE, f"hydra.run.dir={run_dir}", timeout=120)
    assert_one_line_error(out, "is not a file of the run's own")
    assert not marker.exists(), "the payload ran"

    out = run_script(
        "evaluate.py", f"checkpoint={payload}", "eval=smoke", f"output_dir={tmp_path}/e"
    )
    assert_one_line_error(out, "not a safe SafeLane agent file")
    assert not marker.exists(), "the payload ran"


def damaged_agents(checkpoint: Path, tmp: Path) -> dict[str, tuple[Path, str]]:
    good = torch.load(checkpoint, weights_only=True)
    data = checkpoint.read_bytes()

    def variant(name: str, change) -> Path:
        state = torch.load(checkpoint, weights_only=True)
        change(state)
        torch.save(state, tmp / f"{name}.pt")
        return tmp / f"{name}.pt"

    first_weight = next(iter(good["actor"]))
    cases = {
        "missing_actor": (lambda s: s.pop("actor"), "the entry 'actor' is missing"),
        "missing_config": (lambda s: s.pop("config"), "the entry 'config' is missing"),
        "wrong_shape": (
            lambda s: s["actor"].__setitem__(first_weight, torch.zeros(3, 3)),
            "the actor cannot be built from it",
        ),
        "wrong_type": (lambda s: s.__setitem__("num_actions", "three"), "num_actions"),
        "actor_not_tensors": (
            lambda s: s["actor"].__setitem__(first_weight, [1.0, 2.0]),
            "'actor' is not a state dict of tensors",
        ),
        "no_seed": (lambda s: s["config"].pop("seed"), "config.seed"),
        "no_env": (lambda s: s["config"].pop("env"), "config.env is missing"),
        "bad_env": (
            lambda s: s["config"]["env"].__setitem__("lanes_count", 0),
            "env.lanes_count=0",
        ),
        "future_version": (
            lambda s: s.__setitem__("format_version", FORMAT_VERSION + 1),
            "newer than this SafeLane's",
        ),
        "old_version": (
            lambda s: s.__setitem__("format_version", 1),
            "python -m safelane.convert_checkpoint",
        ),
        "not_an_agent": (lambda s: s.pop("format"), "not a SafeLane agent file"),
    }
    out = {name: (variant(name, change), message) for name, (change, message) in cases.items()}
    (tmp / "truncated.pt").write_bytes(data[: len(data) // 2])
    (tmp / "random.pt").write_bytes(os.urandom(len(data)))
    out["truncated"] = (tmp / "truncated.pt", "corrupt or truncated")
    out["random_bytes"] = (tmp / "random.pt", "corrupt or truncated")
    out["missing_file"] = (tmp / "nope.pt", "checkpoint not found")
    return out


def test_damaged_agents_give_one_line_and_exit_2(checkpoint, tmp_path):
    cases = damaged_agents(checkpoint, tmp_path)
    for name, (path, message) in cases.items():
        with pytest.raises(CheckpointError, match="checkpoint") as error:
            load_policy(path)
        assert message in str(error.value) and "\n" not in str(error.value), name
    # evaluate.py on each
    env = dict(os.environ, SDL_VIDEODRIVER="dummy", OMP_NUM_THREADS="1")
    for name, (path, message) in cases.items():
        out = run_script(
            "evaluate.py",
            f"checkpoint={path}",
            "eval=smoke",
            f"hydra.run.dir={tmp_path / 'out' / name}",  # not one timestamped dir for all
            env=env,
        )
        assert_one_line_error(out, message)
        assert not (tmp_path / "out" / name / "report.md").exists()


def test_load_policy_runs_greedily_on_its_env(checkpoint):
    from torchrl.envs import ExplorationType, set_exploration_type

    from safelane.env import make_env

    agent = load_agent(checkpoint)
    env = make_env(agent.config["env"], agent.config["reward"], agent.config["metrics"], seed=5)
    policy = load_policy(checkpoint)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        rollout = env.rollout(5, policy)
        values = policy(rollout.select("observation"))["action_value"]
    env.close()
    assert rollout["action"].shape[-1] == agent.num_actions
    assert torch.equal(rollout["action"].argmax(-1), values.argmax(-1))  # greedy


def test_an_old_checkpoint_converts_to_the_same_agent(checkpoint, tmp_path):
    """A SafeLane 0.1 checkpoint (one pickled file; flat observation; MLP keys without the
    flatten layer) converts into an agent file whose policy gives the same Q-values."""
    from torchrl.data import OneHot
    from torchrl.modules import MLP, QValueActor
    from torchrl.objectives import DQNLoss

    agent = load_agent(checkpoint)
    rows, features = agent.observation_shape
    old_config = {k: v for k, v in agent.config.items() if k not in ("greedy_eval", "shield")}
    old_config["eval"] = agent.config["greedy_eval"]
    old_config["agent"] = dict(agent.config["agent"])
    old_config["agent"]["hidden_sizes"] = old_config["agent"].pop("network")["hidden_sizes"]
    spec = OneHot(agent.num_actions)
    old_actor = QValueActor(
        MLP(
            rows * features,
            agent.num_actions,
            num_cells=old_config["agent"]["hidden_sizes"],
            activation_class=torch.nn.ReLU,
        ),
        in_keys=["observation"],
        spec=spec,
    )
    old_loss = DQNLoss(old_actor, delay_value=True, double_dqn=True, action_space=spec)
    old_loss.make_value_estimator(gamma=agent.config["agent"]["gamma"])
    old = {
        "config": old_config,
        "observation_size": rows * features,
        "num_actions": agent.num_actions,
        "actor": old_actor.state_dict(),
        "loss_module": old_loss.state_dict(),
        "rng": {"numpy": __import__("numpy").random.get_state()},  # pickled: not weights_only
        "counters": {"frames": 60, "episodes": 3, "updates": 2},
    }
    old_path = tmp_path / "checkpoint_60.pt"
    torch.save(old, old_path)
    with pytest.raises(CheckpointError, match="convert it with 'python -m safelane"):
        load_agent(old_path)

    out = run_script("-m", "safelane.convert_checkpoint", str(old_path))
    assert out.returncode == 0, out.stderr
    converted = tmp_path / "checkpoint_60.agent.pt"
    assert load_agent(converted).config["greedy_eval"] == agent.config["greedy_eval"]
    observation = torch.rand(7, rows, features)
    from tensordict import TensorDict

    new_values = load_policy(converted)(TensorDict(observation=observation, batch_size=[7]))
    old_values = old_actor(TensorDict(observation=observation.flatten(-2), batch_size=[7]))
    torch.testing.assert_close(new_values["action_value"], old_values["action_value"])
