"""The structure: the transforms are a standalone library, each name has one owner, and a new
Q-network or shield is one module, one registration call and one config entry."""

import ast
import sys

import pytest
import torch
from conftest import REPO_ROOT
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from torchrl.data import Categorical, Composite
from torchrl.envs import Transform

import safelane
from safelane import metrics
from safelane.cli import expand_sweep, preflight
from safelane.resume import check_train_jobs
from safelane.transforms import AdaptiveSafetyReward, EpisodeStatistics, SafetyFeatures
from safelane.validation import OPEN_GROUPS, validate_train_config

PACKAGE = REPO_ROOT / "safelane"
LIBRARY_IMPORTS = {"torch", "tensordict", "torchrl", "numpy"}


def imported_modules(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            yield node.module


def test_transforms_import_only_torch_tensordict_torchrl_numpy():
    modules = sorted((PACKAGE / "transforms").rglob("*.py"))
    assert len(modules) >= 6
    for path in modules:
        for name in imported_modules(path):
            top = name.split(".")[0]
            if name.startswith("safelane.transforms") or top in sys.stdlib_module_names:
                continue
            assert top in LIBRARY_IMPORTS, f"{path.relative_to(REPO_ROOT)} imports {name}"


def test_the_import_check_catches_an_app_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from safelane.validation import ConfigError\nimport hydra\n")
    assert list(imported_modules(bad)) == ["safelane.validation", "hydra"]


#: The modules allowed to reach into private TorchRL and Hydra names, one per library.
PRIVATE_ACCESS = {PACKAGE / "torchrl_access.py", PACKAGE / "hydra_access.py"}


def private_names(path) -> list[str]:
    """``line: name`` of each private name a module reaches outside SafeLane: an attribute
    ``._x`` of anything but ``self``/``cls``, or an import from a library module or of a name
    starting with ``_``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_"):
            own = isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")
            if not own and not node.attr.startswith("__"):
                found.append(f"{node.lineno}: .{node.attr}")
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            module = getattr(node, "module", None) or ""
            names = [module] if module else [a.name for a in node.names]
            names += [f"{module}.{a.name}" for a in node.names if module]
            for name in names:
                parts = name.split(".")
                if parts[0] not in ("safelane", "__future__") and any(
                    p.startswith("_") and not p.startswith("__") for p in parts
                ):
                    found.append(f"{node.lineno}: {name}")
    return found


def test_private_torchrl_and_hydra_names_are_reached_in_one_module_each():
    for path in sorted(PACKAGE.rglob("*.py")):
        if path in PRIVATE_ACCESS or "sim" in path.relative_to(PACKAGE).parts:
            continue  # safelane/sim subclasses highway-env's own classes
        assert not private_names(path), f"{path.relative_to(REPO_ROOT)}: {private_names(path)}"
    for path in PRIVATE_ACCESS:
        assert private_names(path), f"{path.name} reaches no private name: fold it back"


def test_the_private_name_check_catches_each_kind(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text(
        "from hydra._internal.utils import x\nimport torchrl._utils\n"
        "from torchrl.envs import _private\nenv._env = 1\nself._ok = 2\n"
    )
    assert [line.split(": ")[1] for line in private_names(bad)] == [
        "hydra._internal.utils",
        "hydra._internal.utils.x",
        "torchrl._utils",
        "torchrl.envs._private",
        "._env",
    ]


def import_graph() -> dict[str, set[str]]:
    """SafeLane's modules and the SafeLane modules each imports, anywhere in it (top level or in
    a function: a cycle through a deferred import is still a cycle)."""
    modules = {}
    for path in PACKAGE.rglob("*.py"):
        parts = list(path.relative_to(REPO_ROOT).with_suffix("").parts)
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                # ``from pkg import sub`` imports the submodule; ``from pkg import name``, pkg
                targets = [
                    f"{node.module}.{a.name}"
                    if f"{node.module}.{a.name}" in modules
                    else node.module
                    for a in node.names
                ]
            for target in targets:
                while target and target not in modules:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    deps.add(target)
        graph[name] = deps
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def test_no_import_cycles_outside_the_simulation():
    cycles = [c for c in import_cycles(import_graph()) if not all(".sim" in m for m in c)]
    assert not cycles, f"import cycles: {cycles}"


def test_the_cycle_check_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert import_cycles(graph) == [["a", "b", "c"]]


def test_transforms_check_their_own_arguments():
    with pytest.raises(ValueError, match="ttc_weight=-1 is out of range"):
        AdaptiveSafetyReward(ttc_weight=-1)
    with pytest.raises(ValueError, match="speed_range"):
        AdaptiveSafetyReward(speed_range=(30.0, 20.0))
    with pytest.raises(ValueError, match="ttc_horizon=0"):
        SafetyFeatures(lanes_count=3, ttc_horizon=0)
    with pytest.raises(ValueError, match="ttc_thresholds"):
        EpisodeStatistics(ttc_thresholds=[-1.0], headway_thresholds=[], step_duration=1.0)


def test_config_checks_report_the_transforms_messages(compose_config):
    from safelane.validation import ConfigError

    with pytest.raises(ConfigError, match=r"^reward.ttc_weight=-1 is out of range: must be >= 0$"):
        validate_train_config(compose_config("reward.ttc_weight=-1"))
    with pytest.raises(ConfigError, match=r"^env.features.ttc_horizon=0"):
        validate_train_config(compose_config("env.features.ttc_horizon=0"))
    with pytest.raises(ConfigError, match=r"^agent.network.hidden_sizes"):
        validate_train_config(compose_config("agent.network.hidden_sizes=[0]"))


def test_idm_longitudinal_needs_lateral_actions(compose_config):
    from safelane.validation import ConfigError

    with pytest.raises(ConfigError, match="env.longitudinal=idm needs env.actions=lateral"):
        validate_train_config(compose_config("env.actions=meta", "env.longitudinal=idm"))
    validate_train_config(compose_config("env.actions=meta"))  # auto: the meta actions' own speed


def run_preflight(capsys, *argv):
    with pytest.raises(SystemExit) as exit_:
        preflight(list(argv), "config", validate_train_config, check_train_jobs, OPEN_GROUPS)
        raise SystemExit(0)
    return exit_.value.code, capsys.readouterr().err.strip()


@pytest.mark.parametrize(
    "added, message",
    [
        ("+agent.foo=1", "agent.foo is not a known key: agent takes"),
        ("+budget.frames=10", "budget.frames is not a known key"),
        ("+sead=3", "sead is not a known key: the top level takes"),
        ("+reward.ttc_wieght=1", "reward.ttc_wieght is not a known key: reward takes"),
        # the road's lanes come from env.lanes_count, not from the reward config
        ("+reward.lanes_count=3", "reward.lanes_count is not a known key: reward takes"),
    ],
)
def test_a_key_added_with_plus_must_be_known(capsys, added, message):
    code, err = run_preflight(capsys, added)
    assert code == 2 and err.startswith("error: ") and "\n" not in err
    assert message in err


def test_plus_may_add_a_constructor_argument(capsys):
    # env.features and reward hold constructor arguments: any of them may be added
    assert run_preflight(capsys, "+env.features.lane_width=3.5") == (0, "")
    assert run_preflight(capsys, "+reward.reward_key=reward") == (0, "")


def test_sweeps_expand_as_hydra_does_without_a_cap():
    assert len(expand_sweep(["seed=range(0,600)"])) == 600
    jobs = expand_sweep(["reward=glob(*)", "seed=0,1"])
    rewards = sorted({job[0] for job in jobs})
    assert rewards == [
        "reward=adaptive",
        "reward=fixed_thresholds",
        "reward=single_objective",
        "reward=static",
    ]
    assert len(jobs) == 8


def test_one_metric_table_names_logs_and_reports(compose_config):
    table = metrics.episode_metrics(compose_config().metrics)
    names = [m.name for m in table]
    assert len(names) == len(set(names))
    assert {"collision", "env_return", "shaped_return", "ttc_violations_1.5s"} <= set(names)
    reported = [m.name for m in table if m.label is not None]
    assert "return_safety" not in reported and "shaped_return" in reported


# -- a Q-network and a shield: one module and one config entry each ---------------------------------
class LinearQNetwork(torch.nn.Sequential):
    """A new Q-network needs only a class taking (observation_shape, num_actions, **its keys)."""

    def __init__(self, observation_shape, num_actions, bias: bool = True):
        rows, features = observation_shape
        super().__init__(torch.nn.Flatten(-2), torch.nn.Linear(rows * features, num_actions, bias))


class NeverLeft(Transform):
    """A shield: writes an action mask (here: never change to the left lane)."""

    action_mask_key = "action_mask"

    def __init__(self, lanes_count: int, num_actions: int):
        super().__init__(in_keys=[], out_keys=[self.action_mask_key])

    def _mask(self, td: TensorDictBase) -> TensorDictBase:
        return td.set(self.action_mask_key, torch.tensor([False, True, True]).expand(*td.shape, 3))

    def _call(self, next_tensordict):
        return self._mask(next_tensordict)

    def _reset(self, tensordict, tensordict_reset):
        return self._mask(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.action_mask_key] = Categorical(
            2, shape=(*observation_spec.shape, 3), dtype=torch.bool
        )
        return observation_spec


@pytest.fixture
def registered():
    """LinearQNetwork and NeverLeft registered, as a user's own classes are (and no longer after)."""
    from safelane.registry import NETWORKS, SHIELDS

    names = safelane.register_network(LinearQNetwork), safelane.register_shield(NeverLeft)
    yield names
    NETWORKS.unregister(names[0])
    SHIELDS.unregister(names[1])


def test_a_new_network_and_a_shield_plug_in_by_config(compose_config, registered):
    from safelane.trainer import make_parts
    from safelane.validation import ConfigError

    cfg = compose_config("experiment=smoke", "agent.eps_start=1.0")
    OmegaConf.set_struct(cfg, False)
    cfg.agent.network = {"kind": "test_structure.LinearQNetwork", "bias": False}
    cfg.shield = {"kind": "test_structure.NeverLeft"}
    assert registered == ("test_structure.LinearQNetwork", "test_structure.NeverLeft")
    validate_train_config(cfg)
    cfg.agent.network.kind = "test_structure.torch.nn.Identity"  # importable, not registered
    with pytest.raises(ConfigError, match="is not a registered agent.network"):
        validate_train_config(cfg)
    cfg.agent.network.kind = "test_structure.LinearQNetwork"
    parts = make_parts(cfg)
    assert isinstance(parts.actor.module[0].module, LinearQNetwork)
    rollout = parts.env.rollout(30, parts.policy)  # epsilon 1: uniformly random among allowed
    taken = rollout["action"].argmax(-1)
    assert (taken != 0).all() and taken.unique().numel() == 2
    greedy = parts.actor(parts.env.reset())
    assert greedy["action"].argmax(-1).item() != 0
    parts.env.close()
    parts.eval_env.close()


MAX_FUNCTION_LINES = 90  # ~80: one screen, so a reader can follow a function top to bottom


def test_no_function_is_longer_than_a_screen_outside_the_simulation():
    paths = [p for p in PACKAGE.rglob("*.py") if "sim" not in p.relative_to(PACKAGE).parts]
    long = [
        f"{path.relative_to(REPO_ROOT)}:{node.name} ({node.end_lineno - node.lineno + 1} lines)"
        for path in [*paths, REPO_ROOT / "train.py", REPO_ROOT / "evaluate.py"]
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
        and node.end_lineno - node.lineno + 1 > MAX_FUNCTION_LINES
    ]
    assert not long, long
