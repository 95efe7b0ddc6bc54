"""Convert an older SafeLane agent file into today's format.

    python -m safelane.convert_checkpoint OLD.pt [NEW.pt]

Format 2 files (components named by ``_target_``) load without unpickling anything
(``weights_only=True``); only their config is rewritten, to name every component by ``kind``.
SafeLane 0.1 checkpoints (one pickled file) are converted as below.

Loading the old file runs pickle, which can execute code: convert only files you trust (your own
runs). The new file (default: ``OLD.agent.pt`` beside it) holds the agent only (weights, target
network, config) and loads with ``torch.load(weights_only=True)``; ``evaluate.py`` and
``safelane.load_policy`` read it. A 0.1 run cannot be resumed from it: start a new run.

0.1's observation had a bug, fixed since: every vehicle's longitudinal offset reached the network
as 0. A converted agent sees the offsets now, so it drives differently from how it was trained:
conversion keeps old agents loadable and inspectable; retrain them for figures.
"""

from __future__ import annotations

import argparse
import copy
import pickle
import sys
from pathlib import Path

import torch
from torchrl.data import OneHot

from safelane.agent import make_actor, make_loss
from safelane.checkpoint import FORMAT, FORMAT_VERSION, CheckpointError, write_atomically

#: Format 2's ``_target_`` names of SafeLane's own classes, and their ``kind`` today.
_KINDS = {
    "safelane.networks.MLPQNetwork": "mlp",
    "safelane.networks.EgoAttentionQNetwork": "ego_attention",
    "safelane.transforms.SafetyShield": "ttc",
}


def _kind(entry: dict) -> dict:
    """``{"_target_": name, **settings}`` -> ``{"kind": kind, **settings}`` (a user's class keeps
    its registered name, which was its ``_target_``); ``{}`` -> ``{"kind": "none"}``."""
    entry = dict(entry)
    if "_target_" in entry:
        name = entry.pop("_target_")
        return {"kind": _KINDS.get(name, name), **entry}
    return entry if entry else {"kind": "none"}


def upgrade_config(config: dict) -> dict:
    """A format 2 config in today's layout: every component named by ``kind``."""
    config = copy.deepcopy(config)
    agent = config["agent"]
    agent["network"] = _kind(agent["network"])
    config["shield"] = _kind(config.get("shield") or {})
    config["reward"] = {"kind": "safety", **config["reward"]}
    agent.setdefault("compile", False)  # trained eagerly: agent.compile came with format 3
    if "target_update" in agent:
        kind = agent.pop("target_update")
        tau, interval = agent.pop("tau", None), agent.pop("hard_update_interval", None)
        agent["target_updater"] = (
            {"kind": "soft", "tau": tau} if kind == "soft" else {"kind": kind, "interval": interval}
        )
    return config


def convert_config(old: dict) -> dict:
    """A 0.1 config in today's layout: ``eval`` -> ``greedy_eval``, ``agent.hidden_sizes`` ->
    ``agent.network``, no shield, the constant target speed and the observation scales it was
    trained with."""
    config = copy.deepcopy(old)
    if "eval" in config and "greedy_eval" not in config:
        config["greedy_eval"] = config.pop("eval")
    agent = config["agent"]
    if "network" not in agent:
        agent["network"] = {"kind": "mlp", "hidden_sizes": list(agent.pop("hidden_sizes"))}
    config.setdefault("shield", {})
    env = config["env"]
    env.setdefault("longitudinal", "fixed")  # 0.1 agents held a constant target speed
    # 0.1 scaled y by the road's width (4 m x lanes_count) and x, speeds by 100 m, 40 m/s
    env.setdefault(
        "observation_scales",
        {"x_scale": 100.0, "y_scale": 4.0 * int(env["lanes_count"]), "speed_scale": 40.0},
    )
    return upgrade_config(config)


def _by_order(new: dict, old: dict, what: str) -> dict:
    """``new``'s keys with ``old``'s tensors, matched in order (the same layers, other names)."""
    if len(new) != len(old):
        raise CheckpointError(f"{what}: {len(old)} tensors, expected {len(new)}")
    out = {}
    for (key, reference), value in zip(new.items(), old.values(), strict=True):
        if reference.shape != value.shape:
            raise CheckpointError(
                f"{what}: {key} has shape {list(value.shape)}, expected {list(reference.shape)}"
            )
        out[key] = value
    return out


def upgrade(state: dict, new_path: Path) -> Path:
    """A format 2 agent file (already loaded without unpickling) with today's config."""
    agent = dict(state, config=upgrade_config(state["config"]), format_version=FORMAT_VERSION)
    write_atomically(new_path, lambda f: torch.save(agent, f))
    return new_path


def convert(old_path: Path, new_path: Path) -> Path:
    try:
        state = torch.load(old_path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:  # a 0.1 checkpoint: pickled objects
        state = None
    if isinstance(state, dict) and state.get("format") == FORMAT:
        if state.get("format_version") == FORMAT_VERSION:
            raise CheckpointError(f"checkpoint {old_path} is already in today's format")
        if state.get("format_version") != 2:
            raise CheckpointError(
                f"checkpoint {old_path} has format version {state.get('format_version')!r}: "
                f"only 2 converts to {FORMAT_VERSION}"
            )
        return upgrade(state, new_path)
    old = torch.load(old_path, map_location="cpu", weights_only=False)  # trusted by the user
    if not isinstance(old, dict) or not {"config", "actor", "loss_module"} <= old.keys():
        raise CheckpointError(f"checkpoint {old_path} is not a SafeLane 0.1 checkpoint")
    config = convert_config(old["config"])
    shape = (
        int(config["env"]["observation_vehicles"]),
        int(old["observation_size"]) // int(config["env"]["observation_vehicles"]),
    )
    spec = OneHot(int(old["num_actions"]))
    actor = make_actor(config["agent"], shape, spec)
    loss_module = make_loss(config["agent"], actor, spec)
    agent = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": config,
        "observation_shape": list(shape),
        "num_actions": int(old["num_actions"]),
        "actor": _by_order(actor.state_dict(), old["actor"], "actor"),
        "loss_module": _by_order(loss_module.state_dict(), old["loss_module"], "loss_module"),
        "frames": int(old.get("counters", {}).get("frames", 0)),
    }
    write_atomically(new_path, lambda f: torch.save(agent, f))
    return new_path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("old", type=Path, help="a SafeLane 0.1 checkpoint_<frames>.pt you trust")
    parser.add_argument("new", type=Path, nargs="?", help="output (default: OLD.agent.pt)")
    args = parser.parse_args(argv)
    new = args.new or args.old.with_suffix(".agent.pt")
    try:
        if not args.old.is_file():
            raise CheckpointError(f"checkpoint not found: {args.old}")
        convert(args.old, new)
    except CheckpointError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except Exception as error:  # an unreadable file
        print(
            f"error: checkpoint {args.old} cannot be converted ({type(error).__name__}: {error})".splitlines()[
                0
            ],
            file=sys.stderr,
        )
        return 2
    print(
        f"wrote {new} (0.1 agents were trained without the other vehicles' x offsets: retrain for figures)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
