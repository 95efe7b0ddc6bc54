"""evaluate.py on untrusted input: a peer's model.zip is loaded without unpickling anything
(crafted files never run their payload; without peers_trusted=true one that needs unpickling is
a one-line error), an output directory holding a training run or another report is refused before
Hydra writes into it, report cells escape ``|`` and line breaks, and bad counts are one line."""

import base64
import importlib.util
import io
import json
import pickle
import re
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from conftest import REPO_ROOT, run_script, train_smoke_run
from omegaconf import OmegaConf

from safelane.evaluation.config import EvaluationError
from safelane.evaluation.peers import REBUILT, load_model, read_peer

TINY = ["eval=smoke", "eval.episodes_per_scenario=1", "eval.episodes_per_cell=1"]


def load_script(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class Payload:
    """Unpickling it calls ``open(marker, "w")``: the marker file appears iff it ran."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def serialized(marker: Path) -> dict:
    """An entry of SB3's ``data`` JSON as SB3 writes a pickled object: base64 of the pickle."""
    return {
        ":type:": "<class 'type'>",
        ":serialized:": base64.b64encode(pickle.dumps(Payload(marker))).decode(),
    }


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file below ``folder`` (hidden ones included) and its bytes; folders as None."""
    return {
        str(p.relative_to(folder)): p.read_bytes() if p.is_file() else None
        for p in sorted(folder.rglob("*"))
    }


def assert_one_line_error(out, *parts: str) -> str:
    assert out.returncode == 2, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), out.stderr
    assert "Traceback" not in out.stderr + out.stdout
    for part in parts:
        assert part in lines[0], (part, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def peer(tmp_path_factory):
    """A real tiny peer (50 steps of the recipe, as tests/test_peers.py trains it)."""
    pytest.importorskip("stable_baselines3")
    out = tmp_path_factory.mktemp("peer")
    script = load_script("peer_sb3", REPO_ROOT / "benchmarks" / "peer_sb3.py")
    script.train_peer(seed=3, steps=50, out=out, verbose=0)
    return out / "model.zip"


@pytest.fixture(scope="module")
def training_run(tmp_path_factory):
    """A real train.py run directory (checkpoints/, episodes.csv, logs/, .hydra/)."""
    run_dir = tmp_path_factory.mktemp("train") / "run"
    train_smoke_run(run_dir)
    assert {"checkpoints", "episodes.csv", ".hydra"} <= {p.name for p in run_dir.iterdir()}
    return run_dir


@pytest.fixture(scope="module")
def peer_report(peer, tmp_path_factory):
    """evaluate.py on the legit peer, without peers_trusted: it evaluates."""
    out_dir = tmp_path_factory.mktemp("peer_eval") / "report"
    out = run_script(
        "evaluate.py",
        f"peers=[{peer}]",
        *TINY,
        "include_rule_based=false",
        f"hydra.run.dir={out_dir}",
    )
    assert out.returncode == 0, out.stderr
    return out_dir, out


def craft(peer: Path, folder: Path, edit_data=None, entries=None) -> Path:
    """A copy of the peer (model.zip and peer.json) with its ``data`` JSON edited and/or zip
    entries replaced."""
    folder.mkdir(parents=True)
    shutil.copy(peer.parent / "peer.json", folder / "peer.json")
    source = zipfile.ZipFile(peer)
    with zipfile.ZipFile(folder / "model.zip", "w") as archive:
        for name in source.namelist():
            content = source.read(name)
            if name == "data" and edit_data is not None:
                data = json.loads(content)
                edit_data(data)
                content = json.dumps(data).encode()
            archive.writestr(name, (entries or {}).get(name, content))
    return folder / "model.zip"


def torch_pickle(obj) -> bytes:
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return buffer.getvalue()


# -- peers: no unpickling without consent -----------------------------------------------------------
@pytest.mark.parametrize("case", ["unknown_entry", "pickled_weights"])
def test_crafted_peer_is_refused_and_its_payload_never_runs(peer, tmp_path, case):
    """A pickled object the safe load cannot rebuild (an extra ``data`` entry), or weights that
    are not plain tensors: one line naming peers_trusted, exit 2, the payload never ran, no run
    dir left behind, the peer's files untouched."""
    marker = tmp_path / "payload_ran"
    if case == "unknown_entry":
        model = craft(peer, tmp_path / "peer", lambda d: d.update(payload=serialized(marker)))
        expected = ["holds pickled Python objects (payload)", "peers_trusted=true"]
    else:
        model = craft(
            peer, tmp_path / "peer", entries={"policy.pth": torch_pickle(Payload(marker))}
        )
        expected = ["policy.pth is not plain tensors", "peers_trusted=true"]
    before = snapshot(model.parent)
    out_dir = tmp_path / "out"
    out = run_script(
        "evaluate.py",
        f"peers=[{model}]",
        *TINY,
        "include_rule_based=false",
        f"hydra.run.dir={out_dir}",
    )
    assert_one_line_error(out, f"peer {model}", *expected)
    assert not marker.exists()
    assert not out_dir.exists()
    assert snapshot(model.parent) == before


def test_nested_pickled_entry_is_refused(peer, tmp_path):
    """SB3 unpickles top-level entries only; one nested in a plain entry is refused anyway."""
    marker = tmp_path / "payload_ran"
    model = craft(
        peer, tmp_path / "peer", lambda d: d["policy_kwargs"].update(extra=serialized(marker))
    )
    with pytest.raises(EvaluationError, match=r"pickled Python objects \(policy_kwargs\)") as error:
        load_model(model, read_peer(model)[1])
    assert "\n" not in str(error.value) and not marker.exists()


@pytest.mark.parametrize(
    "net_arch, message",
    [
        ([256, 10**9], "must be at most 64 hidden layers of 1 to 65536 units"),
        ([64] * 65, "must be at most 64 hidden layers"),
        ("256", "must be at most 64 hidden layers"),
        ([65_536] * 6, "weights between its hidden layers: at most 20,000,000"),
    ],
    ids=["wide", "deep", "not_a_list", "too_many_weights"],
)
def test_a_peer_network_is_bounded_before_sb3_builds_it(peer, tmp_path, net_arch, message):
    """``policy_kwargs.net_arch`` sizes the network SB3 allocates: bounded as an agent file's."""
    model = craft(peer, tmp_path / "peer", lambda d: d["policy_kwargs"].update(net_arch=net_arch))
    with pytest.raises(EvaluationError, match="policy_kwargs.net_arch") as error:
        load_model(model, read_peer(model)[1])
    assert message in str(error.value) and "\n" not in str(error.value)


def test_payload_in_every_rebuilt_entry_never_runs_and_the_peer_still_loads(peer, tmp_path):
    """Every pickled entry the safe load rebuilds (policy class, spaces, schedules, training
    state) replaced by the payload: the model loads without running it and acts as SB3's own load
    of the legit file does. SB3's plain loader (peers_trusted=true) runs it: the payload is real."""
    from stable_baselines3 import DQN

    marker = tmp_path / "payload_ran"

    def poison(data):
        assert {k for k, v in data.items() if isinstance(v, dict) and ":serialized:" in v} <= set(
            REBUILT
        )  # the recipe's file pickles nothing the safe load does not rebuild
        for key in REBUILT:
            if key in data:
                data[key] = {**data[key], ":serialized:": serialized(marker)[":serialized:"]}

    model = craft(peer, tmp_path / "peer", poison)
    safe = load_model(model, read_peer(model)[1])
    assert not marker.exists()
    reference = DQN.load(str(peer), device="cpu")  # the legit file, SB3's own loader
    assert safe.observation_space == reference.observation_space
    assert safe.action_space == reference.action_space
    ours, theirs = safe.policy.state_dict(), reference.policy.state_dict()
    assert ours.keys() == theirs.keys() and all(torch.equal(ours[k], theirs[k]) for k in ours)
    obs = np.random.default_rng(0).normal(size=(256, *reference.observation_space.shape))
    obs = obs.astype(np.float32)
    assert np.array_equal(
        safe.predict(obs, deterministic=True)[0], reference.predict(obs, deterministic=True)[0]
    )
    assert not marker.exists()
    with pytest.raises(EvaluationError, match="cannot load"):  # its payload is no policy class
        load_model(model, trusted=True)
    assert marker.exists()


def test_legit_peer_evaluates_as_with_sb3s_own_loader(peer, peer_report, compose_config, tmp_path):
    """Without peers_trusted the legit peer runs through evaluate.py; its episodes are those of
    the same evaluation with peers_trusted=true (SB3's DQN.load)."""
    from safelane.evaluation import evaluate

    out_dir, out = peer_report
    safe = pd.read_csv(out_dir / "episodes.csv")
    assert set(safe["group"]) == {"peer_sb3_dqn [steps=50]"} and len(safe) == 3
    assert "peer_sb3_dqn [steps=50]" in out.stdout
    cfg = compose_config(
        f"peers=[{peer}]",
        *TINY,
        "include_rule_based=false",
        "peers_trusted=true",
        f"output_dir={tmp_path / 'trusted'}",
        config_name="evaluate",
    )
    evaluate(OmegaConf.to_container(cfg, resolve=True), tmp_path / "trusted")
    trusted = pd.read_csv(tmp_path / "trusted" / "episodes.csv")
    pd.testing.assert_frame_equal(safe, trusted)


# -- output directories -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "case", ["training_run_as_run_dir", "training_run_as_output_dir", "report_as_run_dir"]
)
def test_output_dir_holding_a_run_or_a_report_is_refused(
    training_run, peer_report, peer, tmp_path, case
):
    """Refused before Hydra writes .hydra/ into it: every file of the run (episodes.csv, .hydra/,
    checkpoints) or report stays byte-identical, one line, exit 2."""
    checkpoint = next((training_run / "checkpoints").glob("checkpoint_*.pt"))
    fresh = tmp_path / "fresh"
    if case == "training_run_as_run_dir":
        target, args = training_run, [f"checkpoint={checkpoint}", f"hydra.run.dir={training_run}"]
        expected = ["hydra.run.dir=", "holds a training run", "checkpoints", ".hydra"]
    elif case == "training_run_as_output_dir":
        target = training_run
        args = [f"checkpoint={checkpoint}", f"output_dir={training_run}", f"hydra.run.dir={fresh}"]
        expected = ["output_dir=", "holds a training run", "episodes.csv"]
    else:
        target = peer_report[0]
        args = [f"peers=[{peer}]", f"hydra.run.dir={target}"]
        expected = ["holds another evaluation's report", "report.md"]
    before = snapshot(target)
    assert "episodes.csv" in before and any(name.startswith(".hydra/") for name in before)
    out = run_script("evaluate.py", *args, *TINY, "include_rule_based=false")
    assert_one_line_error(out, str(target), *expected)
    assert snapshot(target) == before
    assert not fresh.exists()


def test_which_directories_are_refused(training_run, peer_report, tmp_path):
    """Parts of a real run and a real report, each alone, are refused; a missing or empty folder,
    one holding unrelated files, or an evaluation's .hydra/ without a report is fine."""
    from safelane.evaluation.config import check_output_dir

    report = peer_report[0]
    cases = {
        "hydra_of_train": (training_run, [".hydra"], "a training run (.hydra)"),
        "training_log": (training_run, ["episodes.csv"], "a training run (episodes.csv)"),
        "checkpoints": (training_run, ["checkpoints"], "a training run (checkpoints)"),
        "report_log": (report, ["episodes.csv"], "another evaluation's report (episodes.csv)"),
        "report_md": (report, ["report.md"], "another evaluation's report (report.md)"),
    }
    for name, (source, parts, message) in cases.items():
        folder = tmp_path / name
        folder.mkdir()
        for part in parts:
            copy = shutil.copytree if (source / part).is_dir() else shutil.copy
            copy(source / part, folder / part)
        with pytest.raises(EvaluationError, match=re.escape(message)):
            check_output_dir(folder)
    check_output_dir(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    check_output_dir(tmp_path / "empty")
    (tmp_path / "unrelated").mkdir()
    (tmp_path / "unrelated" / "notes.txt").write_text("mine")
    check_output_dir(tmp_path / "unrelated")
    # an evaluation that wrote no report (Hydra rewrites only its .hydra/)
    shutil.copytree(report / ".hydra", tmp_path / "no_report" / ".hydra")
    check_output_dir(tmp_path / "no_report")
    # evaluate() itself, in evaluate.py's run dir: its own .hydra/, even of a train.py-named job
    shutil.copytree(training_run / ".hydra", tmp_path / "own" / ".hydra")
    with pytest.raises(EvaluationError, match=re.escape("a training run (.hydra)")):
        check_output_dir(tmp_path / "own")
    check_output_dir(tmp_path / "own", hydra_ok=True)


# -- report cells -----------------------------------------------------------------------------------
UNESCAPED_PIPE = re.compile(r"(?<!\\)\|")


def test_report_cells_escape_pipes_and_newlines(compose_config, tmp_path):
    """A group (experiment name) and a checkpoint path holding ``|`` and a line break: every
    table of report.md and of what evaluate.py prints keeps its column count on every row, and
    the names appear escaped."""
    from safelane.evaluation.report import build_report, md_cell
    from safelane.evaluation.runner import Agent
    from safelane.metrics import episode_metrics

    cfg = compose_config("eval=smoke", config_name="evaluate")
    cfg = OmegaConf.to_container(cfg, resolve=False)
    cfg.pop("output_dir")
    group = "smoke|a\nsecond line [reward.name=x|y]"
    run = tmp_path / "runs|x\ny"
    (run / "checkpoints").mkdir(parents=True)
    checkpoint = run / "checkpoints" / "checkpoint_60.pt"
    pd.DataFrame(
        {
            "episode": range(4),
            "frame": [10, 20, 30, 40],
            "shaped_return": [1.0, 2.0, 3.0, 4.0],
            "env_return": [2.0, 3.0, 4.0, 5.0],
            "collision": [0.0, 1.0, 0.0, 0.0],
        }
    ).to_csv(run / "episodes.csv", index=False)
    agents = [
        Agent(group=group, training_seed=seed, config={}, checkpoint=checkpoint) for seed in (0, 1)
    ]
    metrics = [m.name for m in episode_metrics(cfg["metrics"])]
    rng = np.random.default_rng(0)
    cells = [
        ("highway-v0", "highway-v0", 1.0, 50, 4),
        ("highway-fast-v0", "highway-fast-v0", 1.0, 20, 3),
    ]
    cells.append(("grid", "highway-fast-v0", 1.0, 10, 3))
    rows = []
    for name, seed in [(group, 0), (group, 1), ("rule_idm_mobil", None)]:
        for scenario, env_id, density, vehicles, lanes in cells:
            for i in range(2):
                values = {
                    m: float(rng.integers(0, 2)) if m == "collision" else float(rng.random())
                    for m in metrics
                }
                rows.append(
                    {
                        "group": name,
                        "training_seed": seed,
                        "checkpoint": str(checkpoint) if seed is not None else "",
                        "scenario": scenario,
                        "env_id": env_id,
                        "density": density,
                        "vehicles": vehicles,
                        "lanes": lanes,
                        "eval_seed": 1_000_000 + i,
                        **values,
                        "video": "",
                    }
                )
    episodes = pd.DataFrame(rows)
    episodes["training_seed"] = episodes["training_seed"].astype("Int64")
    text, printed = build_report(episodes, agents, cfg, tmp_path)
    assert md_cell(group) == "smoke\\|a<br>second line [reward.name=x\\|y]"
    for document in (text, printed):
        lines = document.splitlines()
        assert not any(line.startswith("second line") for line in lines)
        tables, current = [], []
        for line in [*lines, ""]:
            if line.startswith("|"):
                current.append(line)
            elif current:
                tables.append(current)
                current = []
        assert len(tables) >= (6 if document is text else 2)
        for table in tables:
            widths = {len(UNESCAPED_PIPE.findall(line)) for line in table}
            assert len(widths) == 1, table
        assert f"| {md_cell(group)} |" in document
    assert f"{md_cell(group)} shaped†" in text  # the training-blocks table's header
    assert (tmp_path / "report.md").read_text() == text


# -- counts -----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "override, message",
    [
        (
            "eval.episodes_per_cell=-1",
            "eval.episodes_per_cell=-1 is out of range: must be an integer >= 1",
        ),
        ("eval.episodes_per_cell=1.5", "eval.episodes_per_cell=1.5"),
        ("eval.episodes_per_scenario=2.5", "eval.episodes_per_scenario=2.5"),
        ("workers=0", "workers=0 is out of range: must be auto or an integer >= 1"),
        ("workers=many", "workers='many' is not an integer: must be auto or an integer >= 1"),
        ("workers=1.5", "workers=1.5"),
        ("video=-1", "video=-1"),
        ("video=0.5", "video=0.5"),
        ("eval.seed_base=-1", "eval.seed_base=-1 is out of range: must be an integer >= 0"),
        ("eval.seed_base=1000000.5", "eval.seed_base=1000000.5"),
        ("eval.max_steps=0", "eval.max_steps=0 is out of range: must be an integer >= 1"),
        ("eval.max_steps=2.5", "eval.max_steps=2.5"),
        ("eval.lanes=[3.5]", "eval.lanes=[3.5] must hold positive integer lane counts"),
        ("eval.lanes=[-1]", "eval.lanes=[-1]"),
        (
            "eval.densities=[-1.0]",
            "eval.densities[0]=-1.0 is out of range: must be a positive number",
        ),
        ("eval.report.bootstrap_resamples=-5", "eval.report.bootstrap_resamples=-5"),
        ("eval.report.bootstrap_seed=-1", "eval.report.bootstrap_seed=-1"),
        ("eval.report.block_episodes=2.5", "eval.report.block_episodes=2.5"),
        ("eval.report.curve_bins=0", "eval.report.curve_bins=0"),
        ("peers_trusted=yes", "peers_trusted='yes' must be true or false"),
    ],
)
def test_bad_counts_are_one_line_errors(override, message, tmp_path, capsys):
    """evaluate.py's own command-line check (in process): exit 2, one line, nothing written."""
    evaluate_script = load_script("evaluate_script", REPO_ROOT / "evaluate.py")
    out_dir = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_info:
        evaluate_script.check_command_line(
            ["checkpoint=x.pt", "eval=smoke", override, f"hydra.run.dir={out_dir}"]
        )
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], err
    assert not out_dir.exists()


def test_a_bad_count_on_the_command_line(tmp_path):
    out_dir = tmp_path / "out"
    out = run_script(
        "evaluate.py",
        "checkpoint=x.pt",
        "eval=smoke",
        "eval.max_steps=-3",
        f"hydra.run.dir={out_dir}",
    )
    assert_one_line_error(out, "eval.max_steps=-3 is out of range: must be an integer >= 1")
    assert not out_dir.exists()
