"""Peers: agents trained outside SafeLane, driven through the same episodes as SafeLane's agents.

A peer is highway-env's published stable-baselines3 DQN recipe, trained by
``benchmarks/peer_sb3.py`` into a folder holding ``model.zip`` (the SB3 model) and ``peer.json``
(:data:`PEER_FILE`: the SafeLane env config of the env it was trained on, its observation config,
its training seed). ``evaluate.py peers=[<folder>/model.zip]`` evaluates it beside (or without)
SafeLane's checkpoints: the evaluation builds the peer's env as any agent's (the scenario or grid
cell over its env config), and :class:`PeerPolicy` computes, at every decision, the observation
the peer saw in training (highway-env's own observation type, e.g. the default normalised
Kinematics, on the evaluation env's simulator) and takes ``model.predict(obs, deterministic=True)``.

stable-baselines3 is an optional dependency (``pip install -e ".[peers]"``): it is imported only
when a peer is evaluated.
"""

from __future__ import annotations

import importlib.util
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from safelane.evaluation.config import EvaluationError

PEER_FILE = "peer.json"  # written by benchmarks/peer_sb3.py beside model.zip
MODEL_FILE = "model.zip"
RECIPE_STEPS = 20000  # the published recipe's model.learn(int(2e4))
INSTALL_HINT = "pip install -e '.[peers]'"


def sb3_available() -> bool:
    return importlib.util.find_spec("stable_baselines3") is not None


def validate_peers(peers: Any) -> list[str]:
    """``peers``: a list of model paths; stable-baselines3 must be importable if it is not empty."""
    if peers is None:
        return []
    if isinstance(peers, (str, bytes)) or not isinstance(peers, Sequence):
        raise EvaluationError(
            f"peers={peers!r} must be a list of model paths (peers=[a.zip,b.zip])"
        )
    peers = [str(p) for p in peers]
    if peers and not sb3_available():
        raise EvaluationError(
            f"peers={peers} need stable-baselines3, which is not installed: {INSTALL_HINT}"
        )
    return peers


def peer_paths(path: str | Path) -> tuple[Path, Path]:
    """``(model.zip, peer.json)`` of a peer given by its model file or its folder."""
    path = Path(path)
    model = path / MODEL_FILE if path.is_dir() else path
    return model, model.parent / PEER_FILE


def read_peer(path: str | Path) -> tuple[Path, dict]:
    """The peer's model path and its ``peer.json``; :class:`EvaluationError` if either is missing
    or unreadable."""
    model, meta_path = peer_paths(path)
    if not model.is_file():
        raise EvaluationError(f"peer {path}: no model file {model}")
    if not meta_path.is_file():
        raise EvaluationError(
            f"peer {path}: no {PEER_FILE} beside {model.name} (written by benchmarks/peer_sb3.py)"
        )
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise EvaluationError(f"peer {path}: unreadable {meta_path}: {error}") from None
    missing = [k for k in ("peer", "seed", "env", "reward", "observation") if k not in meta]
    if missing:
        raise EvaluationError(f"peer {path}: {meta_path} lacks {missing}")
    return model, meta


def peer_group(meta: Mapping[str, Any]) -> str:
    """``peer_<name>``, plus what differs from the published recipe (steps, env id)."""
    extra = []
    if int(meta.get("steps", RECIPE_STEPS)) != RECIPE_STEPS:
        extra.append(f"steps={int(meta['steps'])}")
    if meta.get("env_id", "highway-fast-v0") != "highway-fast-v0":
        extra.append(f"env_id={meta['env_id']}")
    name = f"peer_{meta['peer']}"
    return f"{name} [{', '.join(extra)}]" if extra else name


def load_model(model: Path):
    """The SB3 model on the CPU (``DQN.load``)."""
    try:
        from stable_baselines3 import DQN
    except ImportError:
        raise EvaluationError(f"peer {model} needs stable-baselines3: {INSTALL_HINT}") from None
    try:
        return DQN.load(str(model), device="cpu")
    except Exception as error:  # a corrupt or foreign zip: SB3 raises many kinds
        raise EvaluationError(f"peer {model}: cannot load the SB3 model: {error}") from None


class PeerPolicy:
    """An SB3 model as a TorchRL policy (TensorDict in, one-hot ``action`` out) on SafeLane's
    evaluation env: the model's observation is computed from the env's simulator by highway-env's
    own observation type (``observation``: the config the peer was trained with), the action is
    ``model.predict(obs, deterministic=True)``. Computing the observation reads the simulator
    and draws no random number: the episode is the one every agent meets."""

    def __init__(self, env, model, observation: Mapping[str, Any], name: str = "peer"):
        from highway_env.envs.common.observation import observation_factory

        from safelane.evaluation.policies import one_hot_action
        from safelane.torchrl_access import gym_env

        self.highway = gym_env(env).unwrapped
        self.config = dict(observation)
        self.factory = observation_factory
        self.observation = observation_factory(self.highway, self.config)
        self.ego = None  # the ego the observation was made for (a new one every episode)
        self.model = model
        shape = tuple(self.observation.space().shape)
        if shape != tuple(model.observation_space.shape):
            raise EvaluationError(
                f"{name}: the model's observation shape {list(model.observation_space.shape)} "
                f"does not match its observation config's {list(shape)} ({dict(observation)})"
            )
        num_actions = int(env.action_spec.shape[-1])
        if int(model.action_space.n) != num_actions:
            raise EvaluationError(
                f"{name}: {model.action_space.n} actions do not match the evaluation env's "
                f"{num_actions} (env.actions)"
            )
        self.actions = [one_hot_action(env, i) for i in range(num_actions)]

    def observe(self):
        """The peer's observation now. A fresh observation type every episode, as highway-env
        makes at every reset (``define_spaces``): Kinematics fixes its normalisation ranges at an
        episode's first observation."""
        if self.highway.vehicle is not self.ego:
            self.observation = self.factory(self.highway, self.config)
            self.ego = self.highway.vehicle
        return self.observation.observe()

    def __call__(self, tensordict):
        action, _ = self.model.predict(self.observe(), deterministic=True)
        tensordict.set("action", self.actions[int(action)].clone())
        return tensordict
