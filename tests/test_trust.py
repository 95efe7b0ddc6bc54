"""Files a user is given run no code, and a shared agent drives as it was evaluated.

Every crafted agent file here is a real agent file (a real shielded training run's) with one entry
changed; each payload would create a marker file if it ran.
"""

import csv
import functools
import math
import os
import re
import shutil
import sys
from pathlib import Path

import pytest
import torch
from conftest import REPO_ROOT, run_script
from torchrl.envs import ExplorationType, set_exploration_type

import safelane
from safelane import load_agent, load_env, load_policy
from safelane.checkpoint import CheckpointError, CheckpointManager
from safelane.validation import LOADED_BOUNDS

SEED_BASE = 1_000_000


@pytest.fixture(scope="module")
def shielded(tmp_path_factory) -> Path:
    """A real agent file of a run trained with ``shield=ttc``."""
    run_dir = tmp_path_factory.mktemp("trust") / "shielded"
    out = run_script(
        "train.py",
        "experiment=smoke",
        "shield=ttc",
        "progress_bar=false",
        f"hydra.run.dir={run_dir}",
    )
    assert out.returncode == 0, out.stderr
    return CheckpointManager(run_dir / "checkpoints").latest()


def crafted(agent_file: Path, path: Path, change) -> Path:
    """``agent_file`` with ``change(state)`` applied, saved as a valid torch file at ``path``."""
    state = torch.load(agent_file, weights_only=True)
    change(state)
    torch.save(state, path)
    return path


def setting(dotted: str, value):
    """A change that sets ``config.<dotted>`` to ``value``."""

    def change(state):
        node = state["config"]
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node[key]
        node[leaf] = value

    return change


def assert_refused(path: Path, message: str) -> None:
    with pytest.raises(CheckpointError) as error:
        load_agent(path)
    text = str(error.value)
    assert "\n" not in text and text.startswith(f"checkpoint {path}"), text
    assert message in text, text


def assert_one_line(out, message: str) -> None:
    assert out.returncode == 2, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: checkpoint "), out.stderr
    assert message in lines[0], lines[0]
    assert "Traceback" not in out.stdout + out.stderr


def gadgets(marker: Path) -> dict:
    """``config`` entries that would run code through Hydra's ``instantiate`` or ``get_class``,
    or name a callable where a component's registered ``kind`` goes."""
    touch = {"_target_": "pathlib.Path.touch", "self": str(marker)}
    refused = "is not allowed in a SafeLane config"
    return {
        "nested _target_ in the network": (
            setting("agent.network.hidden_sizes", touch),
            f"'_target_' {refused}",
        ),
        "nested _target_ in a list": (
            setting("agent.network.hidden_sizes", [64, touch]),
            f"'_target_' {refused}",
        ),
        "a callable as the network": (
            setting("agent.network", {**touch}),
            "config.agent.network is missing or names no kind",
        ),
        "a callable's name as the network's kind": (
            setting("agent.network", {"kind": "pathlib.Path.touch", "self": str(marker)}),
            "agent.network.kind='pathlib.Path.touch' is not a registered agent.network",
        ),
        "a callable as the shield": (
            setting(
                "shield",
                {"_target_": "shutil.copyfile", "src": __file__, "dst": str(marker)},
            ),
            f"shield._target_: Hydra's '_target_' {refused}",
        ),
        "a callable's name as the shield's kind": (
            setting("shield", {"kind": "shutil.copyfile", "src": __file__, "dst": str(marker)}),
            "shield.kind='shutil.copyfile' is not a registered shield",
        ),
        "a callable in the reward": (
            setting("reward.ttc_weight", {"_target_": "os.makedirs", "name": str(marker)}),
            refused,
        ),
        "a callable in the features": (
            setting("env.features", {"_target_": "os.makedirs", "name": str(marker)}),
            refused,
        ),
        "_partial_ on the network": (
            setting("agent.network._partial_", True),
            f"'_partial_' {refused}",
        ),
        "_args_ on the shield": (
            setting("shield._args_", [str(marker)]),
            f"'_args_' {refused}",
        ),
        "an interpolation": (
            setting("experiment_name", "${oc.env:HOME}"),
            "holds an interpolation",
        ),
    }


def test_no_gadget_in_an_agent_file_runs(shielded, tmp_path):
    marker = tmp_path / "pwned"
    for name, (change, message) in gadgets(marker).items():
        path = crafted(shielded, tmp_path / f"{name.replace(' ', '_')}.pt", change)
        assert_refused(path, message)
        with pytest.raises(CheckpointError):
            load_policy(path)
        with pytest.raises(CheckpointError):
            load_env(path)
        assert not marker.exists(), f"{name}: the payload ran"


def test_a_network_target_is_never_imported(shielded, tmp_path):
    """``kind: evil_module.Net`` must not import ``evil_module`` (importing a module runs it)."""
    marker = tmp_path / "imported"
    (tmp_path / "evil_module.py").write_text(
        f"import pathlib\npathlib.Path({str(marker)!r}).touch()\nNet = object\n"
    )
    path = crafted(
        shielded,
        tmp_path / "import.pt",
        setting("agent.network", {"kind": "evil_module.Net", "hidden_sizes": [8]}),
    )
    out = run_script(
        "evaluate.py",
        f"checkpoint={path}",
        "eval=smoke",
        f"hydra.run.dir={tmp_path / 'eval'}",
        "include_rule_based=false",
        env=dict(os.environ, SDL_VIDEODRIVER="dummy", PYTHONPATH=str(tmp_path)),
    )
    assert_one_line(out, "is not a registered agent.network")
    assert not marker.exists(), "evil_module was imported"
    assert not (tmp_path / "eval").exists(), "evaluate.py left a run directory behind"


def test_evaluate_refuses_a_gadget_in_one_line(shielded, tmp_path):
    marker = tmp_path / "pwned"
    change, message = gadgets(marker)["nested _target_ in the network"]
    path = crafted(shielded, tmp_path / "nested.pt", change)
    out = run_script(
        "evaluate.py", f"checkpoint={path}", "eval=smoke", f"hydra.run.dir={tmp_path / 'e'}"
    )
    assert_one_line(out, message)
    assert not marker.exists()


def test_command_line_kinds_are_resolved_against_the_registry(tmp_path):
    marker = tmp_path / "pwned"
    for overrides, message in (
        (
            [f"agent.network.hidden_sizes=[{{_target_: pathlib.Path.touch, self: {marker}}}]"],
            "hidden_sizes[0]._target_: a nested '_target_' is not allowed",
        ),
        (["agent.network.kind=os.getcwd"], "agent.network.kind='os.getcwd' is not a registered"),
        (["+agent.network._target_=os.getcwd"], "agent.network._target_ is not a known key"),
        (["shield=ttc", "shield.kind=os.getcwd"], "shield.kind='os.getcwd' is not a registered"),
        (["+shield._target_=os.getcwd"], "shield._target_ is not a known key"),
    ):
        out = run_script("train.py", *overrides, f"hydra.run.dir={tmp_path / 'run'}")
        assert out.returncode == 2, out.stderr
        assert out.stderr.strip().count("\n") == 0 and out.stderr.startswith("error: ")
        assert message in out.stderr, out.stderr
        assert not marker.exists() and not (tmp_path / "run").exists()
    out = run_script(
        "evaluate.py",
        f"sweep_dir={tmp_path}",
        "shield@rule_shield=ttc",
        "rule_shield.kind=os.getcwd",
        f"hydra.run.dir={tmp_path / 'eval'}",
    )
    assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
    assert out.stderr.startswith("error: rule_shield.kind='os.getcwd' is not a registered")
    assert not (tmp_path / "eval").exists()


# -- bounds ------------------------------------------------------------------------------------
def bounds_cases(shielded_state) -> dict:
    first = next(iter(shielded_state["actor"]))
    actor_key = first

    def weights(value):
        def change(state):
            state["actor"][actor_key] = torch.full_like(state["actor"][actor_key], value)

        return change

    return {
        "env.vehicles_count": (setting("env.vehicles_count", 100_000), "env.vehicles_count=100000"),
        "env.duration": (setting("env.duration", 10**9), "env.duration=1000000000"),
        "frequency": (setting("env.simulation_frequency", 10**6), "env.simulation_frequency"),
        "vehicle steps": (
            lambda s: s["config"]["env"].update(vehicles_count=500, duration=3600),
            "simulated vehicle steps",
        ),
        "width": (
            setting("agent.network.hidden_sizes", [10**6, 10**6]),
            "agent.network.hidden_sizes=[1000000, 1000000] is out of range",
        ),
        "parameters": (setting("agent.network.hidden_sizes", [8000, 8000]), "parameters"),
        "a long list": (setting("metrics.ttc_thresholds", [1.0] * 100_000), "items"),
        "a long string": (setting("experiment_name", "x" * 100_000), "characters"),
        "NaN weights": (weights(math.nan), "non-finite"),
        "inf weights": (weights(math.inf), "non-finite"),
        "shape": (setting("env.observation_vehicles", 7), "observation_shape"),
        "a tiny density (huge grid cells)": (setting("env.vehicles_density", 1e-5), "density"),
        "a stride-0 tensor": (
            lambda s: s["actor"].update(x=torch.zeros(1).expand(2**28)),
            "repeats its elements",
        ),
        "complex weights": (
            lambda s: s["actor"].update({actor_key: s["actor"][actor_key].to(torch.complex64)}),
            "not a floating-point weight",
        ),
        "an int where a list goes": (setting("agent.network.hidden_sizes", 5), "hidden_sizes"),
        "a list where a name goes": (setting("env.actions", ["meta"]), "env.actions"),
        "no feature settings": (setting("env.features", None), "env.features"),
    }


def test_a_deeply_nested_entry_is_one_line(shielded, tmp_path):
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(20_000)  # torch.save of the crafted file needs it; loading does not
    try:
        deep = functools.reduce(lambda inner, _: [inner], range(3000), 1)
        path = crafted(shielded, tmp_path / "deep.pt", lambda s: s.update(observation_shape=deep))
    finally:
        sys.setrecursionlimit(limit)
    assert_refused(path, "observation_shape=")


def test_loaded_configs_are_bounded_before_anything_is_built(shielded, tmp_path):
    state = torch.load(shielded, weights_only=True)
    for name, (change, message) in bounds_cases(state).items():
        path = crafted(shielded, tmp_path / f"{name.replace(' ', '_')}.pt", change)
        assert_refused(path, message)
    assert LOADED_BOUNDS["env.vehicles_count"] >= 100  # the grid's densest cells fit


def test_evaluate_refuses_an_unbounded_agent_in_one_line(shielded, tmp_path):
    path = crafted(shielded, tmp_path / "big.pt", setting("env.vehicles_count", 100_000))
    out = run_script(
        "evaluate.py", f"checkpoint={path}", "eval=smoke", f"hydra.run.dir={tmp_path / 'e'}"
    )
    assert_one_line(out, "env.vehicles_count=100000 is out of range")


def test_an_oversized_file_is_refused_before_it_is_read(shielded, tmp_path, monkeypatch):
    import safelane.checkpoint as checkpoint

    monkeypatch.setattr(checkpoint, "MAX_AGENT_FILE_BYTES", shielded.stat().st_size - 1)
    assert_refused(shielded, "an agent file is at most")


# -- registration --------------------------------------------------------------------------------
class TinyQNetwork(torch.nn.Sequential):
    def __init__(self, observation_shape, num_actions, width: int = 4):
        rows, features = observation_shape
        super().__init__(
            torch.nn.Flatten(-2),
            torch.nn.Linear(rows * features, width),
            torch.nn.Linear(width, num_actions),
        )


def test_a_users_network_loads_only_once_registered(shielded, tmp_path):
    state = torch.load(shielded, weights_only=True)
    shape = tuple(state["observation_shape"])
    net = TinyQNetwork(shape, state["num_actions"])

    def change(state):
        state["config"]["agent"]["network"] = {"kind": "my_project.TinyQNetwork", "width": 4}
        weights = {f"module.0.module.{k}": v for k, v in net.state_dict().items()}
        state["actor"] = weights
        state["loss_module"] = {
            f"{which}.{k}": v
            for which in ("value_network_params", "target_value_network_params")
            for k, v in weights.items()
        }

    path = crafted(shielded, tmp_path / "tiny.pt", change)
    assert_refused(path, "'my_project.TinyQNetwork' is not a registered agent.network")
    from safelane.registry import NETWORKS

    try:
        assert safelane.register_network(TinyQNetwork, "my_project.TinyQNetwork")
        agent = load_agent(path)
        assert agent.config["agent"]["network"]["kind"] == "my_project.TinyQNetwork"
        with pytest.raises(ValueError, match="already registered"):
            safelane.register_network(torch.nn.Linear, "my_project.TinyQNetwork")
        with pytest.raises(TypeError):
            safelane.register_shield(TinyQNetwork)  # a shield is a TorchRL Transform
    finally:
        NETWORKS.unregister("my_project.TinyQNetwork")


# -- a shared shielded agent drives as it was evaluated ------------------------------------------
def readme_block() -> str:
    readme = (REPO_ROOT / "README.md").read_text()
    match = re.search(r"<!-- readme-load-policy -->\s*```python\n(.*?)```", readme, re.S)
    assert match, "README lost its load_policy example"
    return match.group(1)


def test_the_readme_block_takes_evaluate_pys_actions(shielded, tmp_path, capsys):
    code = re.sub(r'^path = "[^"]*"', f'path = "{shielded}"', readme_block(), flags=re.M)
    assert str(shielded) in code and "load_env" in code and "load_policy" in code
    exec(compile(code, "README.md", "exec"), {})
    printed = re.findall(
        r"seed (\d+): (\d+) steps, return ([-\d.]+), crashed: (True|False)", capsys.readouterr().out
    )
    assert len(printed) == 3

    out = run_script(
        "evaluate.py",
        f"checkpoint={shielded}",
        "eval=smoke",
        "eval.episodes_per_scenario=3",
        "eval.scenarios.highway-v0.duration=40",  # the stock duration, as the README block's env
        "include_rule_based=false",
        f"hydra.run.dir={tmp_path / 'eval'}",
    )
    assert out.returncode == 0, out.stderr
    with open(tmp_path / "eval" / "episodes.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["scenario"] == "highway-v0"]
    assert [int(r["eval_seed"]) for r in rows] == [int(p[0]) for p in printed]
    for row, (_, _steps, native_return, crashed) in zip(rows, printed, strict=True):
        assert float(row["env_return"]) == pytest.approx(float(native_return), abs=1e-3)
        assert bool(float(row["collision"])) == (crashed == "True")


def recorded_actions(env, policy, seed: int) -> list[int]:
    env.set_seed(seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        rollout = env.rollout(1000, policy, break_when_any_done=True)
    return rollout["action"].argmax(-1).tolist()


def test_load_policy_and_load_env_take_the_evaluations_actions(shielded):
    """Action by action, against the evaluation's own env and policy for the headline scenario;
    and the shield is what makes the difference: forced left, the mask holds."""
    from hydra import compose, initialize_config_dir

    from safelane.evaluation.runner import (
        Agent,
        build_policy,
        cell_env_config,
        make_cell_env,
        scenario_cells,
    )

    with initialize_config_dir(str(REPO_ROOT / "conf"), version_base="1.3"):
        cfg = compose("evaluate")
    grid = cfg.eval
    agent_file = load_agent(shielded)
    agent = Agent("smoke", 0, agent_file.config, shielded, agent_file)
    cell = scenario_cells(grid)[0]
    assert cell.scenario == "highway-v0"
    env_cfg = cell_env_config(agent.config["env"], cell, grid.env_overrides, grid.features)
    eval_env = make_cell_env(agent, env_cfg, cfg.metrics, None)
    eval_policy = build_policy(agent, eval_env)
    policy, env = load_policy(shielded), load_env(shielded, scenario="highway-v0")

    # force "left" everywhere: only the shield's mask keeps the agent on the road and out of gaps
    with torch.no_grad():
        for actor in (policy, eval_policy):
            last = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)][-1]
            last.bias.copy_(torch.tensor([100.0, 0.0, 0.0]))
    masked = 0
    for seed in range(SEED_BASE, SEED_BASE + 3):
        ours = recorded_actions(env, policy, seed)
        assert ours == recorded_actions(eval_env, eval_policy, seed), seed
        masked += sum(a != 0 for a in ours)
    assert masked > 0, "no left change was ever masked: the shield did not act"
    for e in (env, eval_env):
        e.close()


def test_scenarios_are_stock_highway_env_traffic():
    """``load_env(scenario=...)`` and evaluate.py's named scenarios are the same traffic."""
    from omegaconf import OmegaConf

    from safelane.env import TRAFFIC_KEYS as SCENARIO_KEYS
    from safelane.policy import SCENARIO_ENVS

    scenarios = OmegaConf.load(REPO_ROOT / "conf" / "eval" / "default.yaml").scenarios
    assert set(scenarios) == set(SCENARIO_ENVS)
    for name, env_class in SCENARIO_ENVS.items():
        stock = env_class.default_config()
        assert {k: scenarios[name][k] for k in SCENARIO_KEYS} == {
            k: stock[k] for k in SCENARIO_KEYS
        }


def test_load_env_refuses_bad_arguments_in_one_line(shielded):
    from safelane.validation import ConfigError

    for kwargs, message in [
        ({"scenario": ["highway-v0"]}, "scenario="),
        ({"seed": -1}, "seed=-1"),
        ({"seed": "x"}, "seed='x'"),
        ({"actions": "meta"}, "env.actions is the agent's own"),
        ({"observation_vehicles": 20}, "env.observation_vehicles is the agent's own"),
        ({"features": None}, "env.features"),
        ({"vehicles_count": 10**6}, "env.vehicles_count"),
    ]:
        with pytest.raises(ConfigError, match=re.escape(message)) as error:
            load_env(shielded, **kwargs)
        assert "\n" not in str(error.value)


def test_a_run_that_must_not_resume_unpickles_nothing(shielded, tmp_path):
    """A run folder someone gave you: with another config, its pickled resume state is never
    read (the agent file's config, loaded safely, is compared first)."""
    from safelane.resume import ResumeError, checkpoint_to_resume

    run = tmp_path / "given"
    shutil.copytree(shielded.parent.parent, run)
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self):
            return (Path.touch, (marker,))

    resume_file = next((run / "checkpoints").glob("resume_*.pt"))
    state = torch.load(resume_file, weights_only=False)
    state["payload"] = Payload()
    torch.save(state, resume_file)
    config = dict(load_agent(shielded).config, seed=7)
    with pytest.raises(ResumeError, match="the config differs"):
        checkpoint_to_resume(run, config, True)
    assert not marker.exists()


def test_a_format_2_agent_file_converts_without_unpickling(shielded, tmp_path):
    """Format 2 named the network and the shield by ``_target_`` and the target updater by
    ``agent.target_update``: such a file is refused with the command that converts it, which
    reads it with ``weights_only=True`` and gives back today's config and the same weights."""
    from safelane.convert_checkpoint import main as convert

    today = torch.load(shielded, weights_only=True)

    def to_format_2(state):
        config, agent = state["config"], state["config"]["agent"]
        network = {k: v for k, v in agent["network"].items() if k != "kind"}
        agent["network"] = {"_target_": "safelane.networks.MLPQNetwork", **network}
        shield = {k: v for k, v in config["shield"].items() if k != "kind"}
        config["shield"] = {"_target_": "safelane.transforms.SafetyShield", **shield}
        del config["reward"]["kind"]
        updater = agent.pop("target_updater")
        agent.update(target_update="soft", tau=updater["tau"], hard_update_interval=500)
        state["format_version"] = 2

    old = crafted(shielded, tmp_path / "old.pt", to_format_2)
    assert_refused(old, "has the old format version 2: convert it with 'python -m safelane")
    assert convert([str(old), str(tmp_path / "new.pt")]) == 0
    agent = load_agent(tmp_path / "new.pt")
    assert agent.config == today["config"]
    for entry in ("actor", "loss_module"):
        assert all(torch.equal(v, today[entry][k]) for k, v in getattr(agent, entry).items())
    assert convert([str(tmp_path / "new.pt"), str(tmp_path / "again.pt")]) == 2  # already today's


def test_a_value_torchs_safe_loader_refuses_is_named_in_the_refusal(shielded, tmp_path):
    """A 5,000-digit seed pickles with an opcode torch's weights-only loader does not take: the
    one-line refusal says so, rather than only that the file would run code."""
    path = crafted(shielded, tmp_path / "huge.pt", setting("seed", 10**5000))
    assert_refused(path, "torch's weights-only loader refuses it (Unsupported operand 139)")
