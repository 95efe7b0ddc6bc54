"""Convert a SafeLane 0.1 checkpoint (one pickled file) into a safe agent file.

    python -m safelane.convert_checkpoint OLD.pt [NEW.pt]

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
import sys
from pathlib import Path

import torch
from torchrl.data import OneHot

from safelane.agent import make_actor, make_loss
from safelane.checkpoint import FORMAT, FORMAT_VERSION, CheckpointError, write_atomically

_MLP = "safelane.networks.MLPQNetwork"


def convert_config(old: dict) -> dict:
    """A 0.1 config in today's layout: ``eval`` -> ``greedy_eval``, ``agent.hidden_sizes`` ->
    ``agent.network``, no shield, the constant target speed and the observation scales it was
    trained with."""
    config = copy.deepcopy(old)
    if "eval" in config and "greedy_eval" not in config:
        config["greedy_eval"] = config.pop("eval")
    agent = config["agent"]
    if "network" not in agent:
        agent["network"] = {"_target_": _MLP, "hidden_sizes": list(agent.pop("hidden_sizes"))}
    config.setdefault("shield", {})
    env = config["env"]
    env.setdefault("longitudinal", "fixed")  # 0.1 agents held a constant target speed
    # 0.1 scaled y by the road's width (4 m x lanes_count) and x, speeds by 100 m, 40 m/s
    env.setdefault(
        "observation_scales",
        {"x_scale": 100.0, "y_scale": 4.0 * int(env["lanes_count"]), "speed_scale": 40.0},
    )
    return config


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


def convert(old_path: Path, new_path: Path) -> Path:
    old = torch.load(old_path, map_location="cpu", weights_only=False)  # trusted by the user
    if not isinstance(old, dict) or not {"config", "actor", "loss_module"} <= old.keys():
        raise CheckpointError(f"checkpoint {old_path} is not a SafeLane 0.1 checkpoint")
    if old.get("format") == FORMAT:
        raise CheckpointError(f"checkpoint {old_path} is already a safe agent file")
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
