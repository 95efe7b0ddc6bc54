"""The SB3 peer (benchmarks/peer_sb3.py, safelane/evaluation/peers.py): its observation on the
evaluation env is the stock env's, a tiny trained model runs through evaluate(), and without
stable-baselines3 a peer is a one-line error."""

import importlib.util
import json
import math
import subprocess
import sys
import warnings

import gymnasium as gym
import highway_env  # noqa: F401
import numpy as np
import pandas as pd
import pytest
from conftest import REPO_ROOT
from omegaconf import OmegaConf

from safelane.env import make_env
from safelane.evaluation.config import EvaluationError, validate_config
from safelane.evaluation.peers import PeerPolicy
from safelane.rollout import greedy_episode

METRICS = {"ttc_thresholds": [1.5, 3.0], "headway_thresholds": [1.0]}
SEED = 1000000  # the evaluation's first seed


def peer_script():
    spec = importlib.util.spec_from_file_location("peer_sb3", REPO_ROOT / "benchmarks/peer_sb3.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class StubModel:
    """What PeerPolicy reads of an SB3 model, without SB3."""

    def __init__(self, observation_space, actions):
        self.observation_space = observation_space
        self.action_space = gym.spaces.Discrete(actions)


def scripted_policy(policy, actions, seen):
    """Plays ``actions`` in turn, recording the peer's observation before each."""

    def scripted(tensordict):
        seen.append(policy.observe())
        tensordict.set("action", policy.actions[actions[len(seen) - 1]].clone())
        return tensordict

    return scripted


@pytest.mark.parametrize("fast_sim", [False, True])
def test_peer_observation_is_what_the_stock_env_gives(fast_sim):
    """On SafeLane's env built from the peer's config (meta actions, fixed longitudinal), the
    policy's observation equals stock highway-fast-v0's own at every step, on the stock and on
    the fast simulation: the peer sees what it saw in training."""
    stock = gym.make("highway-fast-v0")
    peer_env = peer_script().safelane_env_config("highway-fast-v0", dict(stock.unwrapped.config))
    env_cfg = dict(peer_env["env"], fast_sim=fast_sim)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = make_env(env_cfg, peer_env["reward"], METRICS)
    policy = PeerPolicy(env, StubModel(stock.observation_space, 5), {"type": "Kinematics"})
    actions = [1, 3, 1, 0, 1, 4, 1, 2, 1, 3]
    for seed in (SEED, SEED + 1):  # one policy, several episodes: as in an evaluation cell
        seen = []
        greedy_episode(env, scripted_policy(policy, actions, seen), seed, len(actions))
        # TorchRL's set_seed resets the env with the seed, the rollout resets it once more
        stock.reset(seed=seed)
        obs, _ = stock.reset()
        expected = [obs]
        for action in actions[: len(seen) - 1]:
            obs, *_ = stock.step(action)
            expected.append(obs)
        assert len(seen) >= 3
        for got, want in zip(seen, expected, strict=True):
            assert got.dtype == want.dtype and np.array_equal(got, want)


def test_peer_needs_matching_action_set():
    stock = gym.make("highway-fast-v0")
    peer_env = peer_script().safelane_env_config("highway-fast-v0", dict(stock.unwrapped.config))
    env_cfg = dict(peer_env["env"], actions="lateral")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = make_env(env_cfg, peer_env["reward"], METRICS)
    with pytest.raises(EvaluationError, match="5 actions do not match"):
        PeerPolicy(env, StubModel(stock.observation_space, 5), {"type": "Kinematics"})


def test_tiny_peer_trains_and_runs_through_the_evaluation(compose_config, tmp_path):
    """50 steps of the recipe (below learning_starts: untrained weights, still a deterministic
    policy), then evaluate() on a tiny grid; its highway-fast-v0 episode is the one the model
    drives on stock highway-fast-v0 with the same seed."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import DQN

    from safelane.evaluation import evaluate

    meta = peer_script().train_peer(seed=3, steps=50, out=tmp_path / "peer", verbose=0)
    assert meta["env"]["actions"] == "meta" and meta["env"]["longitudinal"] == "fixed"
    assert json.loads((tmp_path / "peer" / "peer.json").read_text())["seed"] == 3
    cfg = compose_config(
        "eval=smoke",
        f"peers=[{tmp_path / 'peer' / 'model.zip'}]",
        "include_rule_based=false",
        "eval.episodes_per_scenario=1",
        "eval.episodes_per_cell=1",
        f"output_dir={tmp_path / 'report'}",
        config_name="evaluate",
    )
    printed = evaluate(OmegaConf.to_container(cfg, resolve=True), tmp_path / "report")
    assert "peer_sb3_dqn [steps=50]" in printed
    rows = pd.read_csv(tmp_path / "report" / "episodes.csv")
    assert set(rows["group"]) == {"peer_sb3_dqn [steps=50]"}
    assert set(rows["scenario"]) == {"highway-v0", "highway-fast-v0", "grid"}
    assert (rows["training_seed"] == 3).all() and rows["shaped_return"].isna().all()

    model = DQN.load(str(tmp_path / "peer" / "model.zip"), device="cpu")
    fast = rows[rows["scenario"] == "highway-fast-v0"].iloc[0]
    stock = gym.make("highway-fast-v0", config={"duration": 4})  # conf/eval/smoke.yaml
    stock.reset(seed=SEED)
    obs, _ = stock.reset()
    total, length, crashed, done = 0.0, 0, False, False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = stock.step(int(action))
        total, length, crashed = total + reward, length + 1, info["crashed"]
        done = terminated or truncated
    assert fast["length"] == length and bool(fast["collision"]) == crashed
    assert math.isclose(fast["env_return"], total, rel_tol=1e-5)


@pytest.mark.parametrize(
    "script, args",
    [
        ("evaluate.py", ["peers=[nowhere/model.zip]", "eval=smoke", "hydra.run.dir={out}"]),
        ("benchmarks/peer_sb3.py", ["--steps", "10", "--out", "nowhere"]),
    ],
)
def test_without_sb3_a_peer_is_a_one_line_error(script, args, tmp_path):
    """stable-baselines3 hidden (sys.modules entry None: find_spec gives None, import fails)."""
    args = [arg.format(out=tmp_path / "out") for arg in args]
    code = (
        "import sys, runpy; sys.modules['stable_baselines3'] = None; "
        f"sys.argv = [{script!r}, *{args!r}]; runpy.run_path({script!r}, run_name='__main__')"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=REPO_ROOT,
        timeout=120,
    )
    assert out.returncode == 2, (out.stdout, out.stderr)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), out.stderr
    assert "stable-baselines3" in lines[0] and ".[peers]" in lines[0]
    assert not (tmp_path / "out").exists() and not (REPO_ROOT / "nowhere").exists()


def test_peers_validation(compose_config, monkeypatch):
    cfg = compose_config("eval=smoke", config_name="evaluate")
    cfg = OmegaConf.to_container(cfg, resolve=False)
    cfg.pop("output_dir")
    with pytest.raises(EvaluationError, match="peers="):
        validate_config(dict(cfg, peers="a.zip"))
    monkeypatch.setattr("safelane.evaluation.peers.sb3_available", lambda: False)
    with pytest.raises(EvaluationError, match=r"need stable-baselines3.*\.\[peers\]"):
        validate_config(dict(cfg, peers=["a.zip"]))
    validate_config(dict(cfg, checkpoint="x.pt"))  # no peer: no SB3 needed
