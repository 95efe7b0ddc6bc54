"""Which runs are the same agent: groups of training runs, and their names.

Runs are grouped by their resolved training config (from the checkpoint) minus the keys that do not
change the trained agent (:data:`NOT_AGENT_KEYS`); runs of one group differ only in their seed. A
group is named by its ``experiment_name`` plus, when other groups share that name, the keys in
which it differs from them (``full [reward.name=static]``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any

#: Keys (dotted; a key stands for everything below it) of the training config that do not change
#: the trained agent, left out when runs are grouped:
#:
#: - ``seed``: what distinguishes the replicates of one agent;
#: - ``resume``, ``progress_bar``, ``logger``: how the run is driven, shown and logged;
#: - ``checkpoint``: when checkpoints are written and how many are kept (a resumed run ends with
#:   the weights of an uninterrupted one);
#: - ``greedy_eval``: the in-training greedy episodes, on their own env with seeds of their own;
#: - ``metrics``: the thresholds of the logged safety counts (not read by the reward or the agent);
#: - ``env.fast_sim``: the fast simulation is bit-identical to the stock one;
#: - ``hydra``: Hydra's own settings (not in a checkpoint's config; dropped if ever there).
#:
#: The same config and seed give the same weights whatever these keys are (checked on a smoke run:
#: ``greedy_eval.interval_frames``, ``checkpoint.interval_frames``, ``metrics.ttc_thresholds``,
#: ``logger``, ``progress_bar`` and ``env.fast_sim`` changed, identical actor and target weights).
NOT_AGENT_KEYS = (
    "seed",
    "resume",
    "progress_bar",
    "logger",
    "checkpoint",
    "greedy_eval",
    "metrics",
    "env.fast_sim",
    "hydra",
)

#: Keys added to the training config after agent files were saved without them, with the value
#: that drives such a file as before: a file without the key is the same agent as one with it.
ADDED_KEYS = {
    "env.idm_time_gap": None,
    "env.idm_acceleration_exponent": None,
    "shield.merge_alongside": 0.0,
    "shield.merge_closing": 0.0,
}

#: A key that names the choice of its config group: when it differs between two groups, the
#: group's other differing keys follow from it and are left out of the name (if the names stay
#: distinct without them).
CHOICE_KEYS = ("name", "kind", "id")


def flatten(config: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` -> ``{"a.b": 1}`` (lists are values)."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            out.update(flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


def _dropped(key: str, dropped: Sequence[str]) -> bool:
    return any(key == d or key.startswith(d + ".") for d in dropped)


def agent_settings(config: Mapping[str, Any], dropped: Sequence[str] = NOT_AGENT_KEYS) -> dict:
    """The flattened training config that defines the agent (without :data:`NOT_AGENT_KEYS`;
    :data:`ADDED_KEYS` filled in where a config has their group but not them)."""
    flat = flatten(config)
    for key, value in ADDED_KEYS.items():
        if isinstance(config.get(key.split(".")[0]), Mapping):
            flat.setdefault(key, value)
    return {k: v for k, v in flat.items() if not _dropped(k, dropped)}


def settings_key(settings: Mapping[str, Any]) -> str:
    """A hashable, order-independent identity of flattened settings."""
    return json.dumps(settings, sort_keys=True, default=str)


def _value(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_value(v) for v in value) + "]"
    return "null" if value is None else str(value)


def _describe(keys: Sequence[str], settings: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={_value(settings.get(k))}" for k in keys)


def differing_keys(settings: Sequence[Mapping[str, Any]]) -> list[str]:
    """The keys whose values are not the same in all of ``settings`` (a missing key counts as a
    value), sorted."""
    keys = sorted(set().union(*(s.keys() for s in settings)))
    missing = object()
    return [k for k in keys if len({settings_key({"v": s.get(k, missing)}) for s in settings}) > 1]


def _compact(keys: list[str]) -> list[str]:
    """Drop the differing keys of a config group whose choice key (:data:`CHOICE_KEYS`) differs."""
    chosen = {k.rpartition(".")[0] for k in keys if k.rpartition(".")[2] in CHOICE_KEYS}
    return [
        k
        for k in keys
        if k.rpartition(".")[2] in CHOICE_KEYS
        or not any(k.startswith(group + ".") for group in chosen if group)
    ]


def distinct_names(bases: Sequence[str], settings: Sequence[Mapping[str, Any]]) -> list[str]:
    """One name per entry: ``bases[i]``, plus ``[key=value, ...]`` for the keys in which entry
    ``i`` differs from the others with the same base. Entries must have distinct settings or
    distinct bases."""
    names = list(bases)
    for base in dict.fromkeys(bases):
        members = [i for i, b in enumerate(bases) if b == base]
        if len(members) < 2:
            continue
        full = differing_keys([settings[i] for i in members])
        for keys in (_compact(full), full):
            labels = [f"{base} [{_describe(keys, settings[i])}]" for i in members]
            if len(set(labels)) == len(labels):
                break
        for i, label in zip(members, labels, strict=True):
            names[i] = label
    return names
