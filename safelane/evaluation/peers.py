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

A ``model.zip`` is untrusted input: SB3's ``DQN.load`` unpickles (cloudpickle) the objects its
``data`` JSON holds (the policy class, the spaces, schedules...), so a crafted file runs code.
:func:`load_model` unpickles nothing unless ``peers_trusted=true``: it reads the zip itself,
rebuilds every pickled entry it knows from ``peer.json`` and the recipe (:data:`REBUILT`),
refuses a file with any other pickled entry, loads the ``.pth`` weights with
``torch.load(weights_only=True)`` and hands SB3 a copy of the model holding neither.
"""

from __future__ import annotations

import importlib.util
import io
import json
import warnings
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import torch
from highway_env.envs.common.observation import observation_factory

from safelane.env import ENV_IDS
from safelane.evaluation.errors import EvaluationError
from safelane.evaluation.policies import one_hot_action
from safelane.torchrl_access import gym_env
from safelane.transforms._common import check_number
from safelane.validation import (
    MAX_LAYERS,
    MAX_PARAMETERS,
    MAX_WIDTH,
    ConfigError,
    check_loaded_bounds,
    validate_env,
    validate_reward,
)

MAX_MODEL_BYTES = 256 * 2**20  # the recipe's model.zip is well under 1 MB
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
    if not isinstance(meta, dict):
        raise EvaluationError(f"peer {path}: {meta_path} is not a JSON object")
    missing = [k for k in ("peer", "seed", "env", "reward", "observation") if k not in meta]
    if missing:
        raise EvaluationError(f"peer {path}: {meta_path} lacks {missing}")
    if not isinstance(meta["seed"], int) or not isinstance(meta["observation"], dict):
        raise EvaluationError(
            f"peer {path}: {meta_path} must give an integer seed and an observation config"
        )
    try:  # the env and reward it is driven on: bounded and valid, as an agent file's
        check_loaded_bounds({k: meta[k] for k in ("env", "reward", "observation")})
        checked = {"env": meta["env"], "reward": meta["reward"]}
        validate_env(checked)
        validate_reward(checked)
        vehicles = meta["observation"].get("vehicles_count", 5)
        check_number(
            "observation.vehicles_count", vehicles, lambda v: 1 <= v <= 100, "in [1, 100]", True
        )
    except (ConfigError, ValueError) as error:
        raise EvaluationError(f"peer {path}: {meta_path}: {error}") from None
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


#: The entries of an SB3 DQN's ``data`` JSON that stable-baselines3 pickles (``":serialized:"``)
#: and that the safe load rebuilds instead of unpickling them (:func:`rebuilt_objects`).
REBUILT = (
    "policy_class",
    "observation_space",
    "action_space",
    "lr_schedule",
    "exploration_schedule",
    "train_freq",
    "replay_buffer_class",
    "_last_obs",
    "_last_original_obs",
    "_last_episode_starts",
    "ep_info_buffer",
    "ep_success_buffer",
)
SERIALIZED = ":serialized:"  # SB3's marker of a cloudpickled entry in ``data``
TRUST_HINT = "pass peers_trusted=true only for files you trust"


def _pickled(value: Any) -> bool:
    return isinstance(value, dict) and SERIALIZED in value


def _nested_pickled(value: Any) -> bool:
    if isinstance(value, dict):
        return _pickled(value) or any(_nested_pickled(v) for v in value.values())
    if isinstance(value, list):
        return any(_nested_pickled(v) for v in value)
    return False


def read_model_zip(model: Path) -> tuple[dict, dict[str, Any]]:
    """The model's ``data`` JSON (parsed, nothing unpickled) and its ``.pth`` entries, each loaded
    with ``torch.load(weights_only=True)``; :class:`EvaluationError` for a file that is not such a
    zip, or whose ``data`` holds a pickled object :data:`REBUILT` does not cover."""
    size = model.stat().st_size
    if size > MAX_MODEL_BYTES:
        raise EvaluationError(
            f"peer {model}: {size:,} bytes, a model is at most {MAX_MODEL_BYTES:,}"
        )
    try:
        archive = zipfile.ZipFile(io.BytesIO(model.read_bytes()))
        unpacked = sum(info.file_size for info in archive.infolist())
        if unpacked > MAX_MODEL_BYTES:  # a zip bomb: checked before anything is decompressed
            raise EvaluationError(
                f"peer {model}: its entries unpack to {unpacked:,} bytes, at most {MAX_MODEL_BYTES:,}"
            )
        names = archive.namelist()
        if len(names) != len(set(names)):
            raise EvaluationError(f"peer {model}: the zip holds an entry twice")
        if "data" not in names:
            raise EvaluationError(f"peer {model}: not an SB3 model (no 'data' entry in the zip)")
        data = json.loads(archive.read("data").decode())
        if not isinstance(data, dict):
            raise EvaluationError(f"peer {model}: its 'data' entry is not a JSON object")
        pickled = sorted(k for k, v in data.items() if _pickled(v) and k not in REBUILT)
        pickled += sorted(k for k, v in data.items() if not _pickled(v) and _nested_pickled(v))
        if pickled:
            raise EvaluationError(
                f"peer {model}: {model.name} holds pickled Python objects ({', '.join(pickled)}) "
                f"that would run code when loaded and cannot be rebuilt safely; {TRUST_HINT}"
            )
        check_net_arch(model, data)
        weights = {}
        for name in (n for n in names if n.endswith(".pth")):
            try:
                weights[name] = torch.load(
                    io.BytesIO(archive.read(name)), map_location="cpu", weights_only=True
                )
            except Exception as error:  # torch's weights-only unpickler refused it, or corrupt
                reason = (str(error).strip().splitlines() or [type(error).__name__])[0]
                raise EvaluationError(
                    f"peer {model}: {name} is not plain tensors (torch.load(weights_only=True): "
                    f"{reason}); {TRUST_HINT}"
                ) from None
    except EvaluationError:
        raise
    except Exception as error:  # not a zip, a broken entry, not JSON: zipfile raises many kinds
        reason = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise EvaluationError(f"peer {model}: cannot read the SB3 model: {reason}") from None
    return data, weights


def check_net_arch(model: Path, data: Mapping[str, Any]) -> None:
    """The Q-network SB3 would build from ``data["policy_kwargs"]["net_arch"]``: at most
    ``MAX_LAYERS`` hidden layers of at most ``MAX_WIDTH`` units and ``MAX_PARAMETERS`` weights
    between them, as an agent file's network (checked before SB3 allocates it)."""
    kwargs = data.get("policy_kwargs") or {}
    arch = kwargs.get("net_arch", []) if isinstance(kwargs, dict) else None
    if arch is None:
        arch = []
    units = isinstance(arch, list) and all(
        isinstance(n, int) and not isinstance(n, bool) and 1 <= n <= MAX_WIDTH for n in arch
    )
    if not units or len(arch) > MAX_LAYERS:
        raise EvaluationError(
            f"peer {model}: policy_kwargs.net_arch={str(arch)[:100]} must be at most {MAX_LAYERS} "
            f"hidden layers of 1 to {MAX_WIDTH} units"
        )
    weights = sum(a * b for a, b in zip(arch[:-1], arch[1:], strict=True))
    if weights > MAX_PARAMETERS:
        raise EvaluationError(
            f"peer {model}: policy_kwargs.net_arch={arch} has {weights:,} weights between its "
            f"hidden layers: at most {MAX_PARAMETERS:,}"
        )


def rebuilt_objects(model: Path, meta: Mapping[str, Any], data: Mapping[str, Any]) -> dict:
    """``custom_objects`` for ``DQN.load``: every entry of :data:`REBUILT` (the spaces from a stock
    env made with ``peer.json``'s observation and action config, the recipe's policy class, the
    training-time state as None: SB3 rebuilds the schedules and the replay buffer itself), and
    ``env``/``device``/``policy``, which ``load`` would otherwise take from the file."""
    from stable_baselines3.dqn.policies import DQNPolicy  # optional: the peers extra

    env_id = meta.get("env_id", "highway-fast-v0")
    if env_id not in ENV_IDS:
        raise EvaluationError(f"peer {model}: env_id={env_id!r} must be one of {list(ENV_IDS)}")
    config = {"observation": meta["observation"], "action": meta.get("action", {})}
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            env = gym.make(env_id, config=config)
    except Exception as error:  # highway-env's config checks: many kinds
        raise EvaluationError(
            f"peer {model}: peer.json's observation/action config does not build {env_id}: {error}"
        ) from None
    observation_space, action_space = env.observation_space, env.action_space
    env.close()
    stored = data.get("observation_space")  # SB3 writes the shape beside the pickle, readable
    shape = stored.get("_shape") if isinstance(stored, dict) else None
    if isinstance(shape, list) and shape != list(observation_space.shape):
        raise EvaluationError(
            f"peer {model}: the model's observation shape {shape!r} does not match peer.json's "
            f"observation config's {list(observation_space.shape)}"
        )
    stored = data.get("action_space")
    actions = stored.get("n") if isinstance(stored, dict) else None  # str(n), as SB3 writes it
    if actions is not None and str(actions) != str(int(action_space.n)):
        raise EvaluationError(
            f"peer {model}: the model's {actions!r} actions do not match peer.json's action "
            f"config's {action_space.n}"
        )
    recipe = meta.get("recipe")
    train_freq = recipe.get("train_freq", 1) if isinstance(recipe, dict) else 1
    rebuilt = dict.fromkeys(REBUILT)
    rebuilt.update(
        policy_class=DQNPolicy,  # the recipe's "MlpPolicy"
        observation_space=observation_space,
        action_space=action_space,
        train_freq=train_freq if isinstance(train_freq, int) and train_freq > 0 else 1,
        env=None,
        device=torch.device("cpu"),
        policy=None,
    )
    return rebuilt


def load_model(model: Path, meta: Mapping[str, Any] | None = None, trusted: bool = False):
    """The SB3 model on the CPU. ``trusted``: SB3's own ``DQN.load`` (it unpickles what the file
    holds). Otherwise nothing is unpickled: :func:`read_model_zip` checks the file, SB3 loads a
    copy whose pickled entries are emptied and replaced by :func:`rebuilt_objects` and whose
    weights are the ones ``torch.load(weights_only=True)`` read, saved again."""
    try:  # optional: the peers extra
        from stable_baselines3 import DQN
    except ImportError:
        raise EvaluationError(f"peer {model} needs stable-baselines3: {INSTALL_HINT}") from None
    model = Path(model)
    if trusted:
        try:
            return DQN.load(str(model), device="cpu")
        except Exception as error:  # a corrupt or foreign zip: SB3 raises many kinds
            reason = (str(error).strip().splitlines() or [type(error).__name__])[0]
            raise EvaluationError(f"peer {model}: cannot load the SB3 model: {reason}") from None
    if meta is None:
        raise EvaluationError(f"peer {model}: a safe load needs its {PEER_FILE}")
    data, weights = read_model_zip(model)
    custom_objects = rebuilt_objects(model, meta, data)
    clean = io.BytesIO()
    with zipfile.ZipFile(clean, "w") as archive:
        archive.writestr(
            "data", json.dumps({k: None if _pickled(v) else v for k, v in data.items()})
        )
        for name, value in weights.items():
            buffer = io.BytesIO()
            torch.save(value, buffer)
            archive.writestr(name, buffer.getvalue())
    clean.seek(0)
    try:
        return DQN.load(clean, device="cpu", custom_objects=custom_objects)
    except Exception as error:  # weights that do not fit the recipe's network, missing entries...
        reason = (str(error).strip().splitlines() or [type(error).__name__])[0]
        raise EvaluationError(f"peer {model}: cannot load the SB3 model: {reason}") from None


class PeerPolicy:
    """An SB3 model as a TorchRL policy (TensorDict in, one-hot ``action`` out) on SafeLane's
    evaluation env: the model's observation is computed from the env's simulator by highway-env's
    own observation type (``observation``: the config the peer was trained with), the action is
    ``model.predict(obs, deterministic=True)``. Computing the observation reads the simulator
    and draws no random number: the episode is the one every agent meets."""

    def __init__(self, env, model, observation: Mapping[str, Any], name: str = "peer"):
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
