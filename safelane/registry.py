"""The classes a config may name: SafeLane's own, and those a user registers by an explicit call.

A config's ``_target_`` (``agent.network``, ``shield``) is looked up here, never imported: a
config loaded from a file someone gave you (an agent file, a resume state) can only build a class
this registry holds, with plain keyword arguments, in one non-recursive call. Hydra's
``instantiate`` would import any module and call any callable the file names, nested
``_target_`` included, so SafeLane never hands it a config.

Register your own Q-network or shield before composing or loading a config that names it::

    import safelane
    safelane.register_network(MyQNetwork)          # agent.network._target_: mypackage.MyQNetwork
    safelane.register_shield(MyShield)             # shield._target_: mypackage.MyShield
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import Transform

from safelane.networks import EgoAttentionQNetwork, MLPQNetwork
from safelane.transforms import SafetyShield

#: Keys that make Hydra do more than one call with plain arguments: refused anywhere in a config.
HYDRA_KEYS = ("_target_", "_args_", "_partial_", "_recursive_", "_convert_")
PLAIN = (str, int, float, bool, type(None))


class Registry:
    """Named classes of one config slot (``slot``: e.g. ``agent.network``)."""

    def __init__(self, slot: str, base: type, classes: Mapping[str, type]):
        self.slot, self.base = slot, base
        self._classes: dict[str, type] = {}
        for name, cls in classes.items():
            self.register(cls, name)

    def names(self) -> list[str]:
        return sorted(self._classes)

    def register(self, cls: type, name: str | None = None) -> str:
        """Allow ``_target_: <name>`` (default: ``module.QualName``) to build ``cls``."""
        if not (isinstance(cls, type) and issubclass(cls, self.base)):
            raise TypeError(f"{self.slot}: {cls!r} is not a {self.base.__name__} subclass")
        name = name or f"{cls.__module__}.{cls.__qualname__}"
        if self._classes.get(name, cls) is not cls:
            raise ValueError(f"{self.slot}: {name!r} is already registered to another class")
        self._classes[name] = cls
        return name

    def unregister(self, name: str) -> None:
        """Forget a user's class (SafeLane's own stay)."""
        if name in BUILT_IN.get(self.slot, ()):
            raise ValueError(f"{self.slot}: {name!r} is SafeLane's own and stays registered")
        self._classes.pop(name, None)

    def resolve(self, cfg: Mapping[str, Any]) -> tuple[type, dict[str, Any]]:
        """``(class, keyword arguments)`` of a config entry; ``ValueError`` naming the key (relative
        to the slot) for an unregistered ``_target_`` or anything but plain values."""
        if isinstance(cfg, DictConfig):
            cfg = OmegaConf.to_container(cfg, resolve=True)
        if not isinstance(cfg, Mapping):
            raise ValueError(f"={cfg!r} is not a mapping with a _target_")
        target = cfg.get("_target_")
        if not isinstance(target, str) or target not in self._classes:
            raise ValueError(
                f"_target_={target!r} is not a registered {self.slot} class: must be one of "
                f"{self.names()} (register your own with safelane.register_"
                f"{self.slot.rpartition('.')[2]})"
            )
        kwargs = {}
        for key, value in cfg.items():
            if key == "_target_":
                continue
            if not isinstance(key, str) or key.startswith("_"):
                raise ValueError(f"{key}: keys starting with '_' are not allowed here")
            kwargs[key] = plain(value, key)
        return self._classes[target], kwargs

    def build(self, cfg: Mapping[str, Any], **fixed: Any) -> Any:
        """``cls(**kwargs, **fixed)``: one call, nothing nested is built."""
        cls, kwargs = self.resolve(cfg)
        return cls(**kwargs, **fixed)


def plain(value: Any, key: str) -> Any:
    """``value`` as plain data (numbers, strings, lists, string-keyed dicts without Hydra keys);
    ``ValueError`` otherwise. OmegaConf containers arrive here already converted."""
    if isinstance(value, PLAIN):
        return value
    if isinstance(value, (list, tuple)):
        return [plain(v, f"{key}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, Mapping):
        for k in value:
            if not isinstance(k, str) or k in HYDRA_KEYS:
                raise ValueError(
                    f"{key}.{k}: a nested {k!r} is not allowed (nothing nested is built)"
                )
        return {k: plain(v, f"{key}.{k}") for k, v in value.items()}
    raise ValueError(f"{key}={value!r} is not a plain value (number, string, list or mapping)")


BUILT_IN = {
    "agent.network": {
        "safelane.networks.MLPQNetwork": MLPQNetwork,
        "safelane.networks.EgoAttentionQNetwork": EgoAttentionQNetwork,
    },
    "shield": {"safelane.transforms.SafetyShield": SafetyShield},
}
NETWORKS = Registry("agent.network", torch.nn.Module, BUILT_IN["agent.network"])
SHIELDS = Registry("shield", Transform, BUILT_IN["shield"])


def register_network(cls: type, name: str | None = None) -> str:
    """Let configs name your Q-network class (a ``torch.nn.Module`` taking ``observation_shape``,
    ``num_actions`` and its own keyword arguments); returns its ``_target_`` name."""
    return NETWORKS.register(cls, name)


def register_shield(cls: type, name: str | None = None) -> str:
    """Let configs name your shield (a TorchRL ``Transform`` taking ``lanes_count`` and
    ``num_actions``, writing its ``action_mask_key``); returns its ``_target_`` name."""
    return SHIELDS.register(cls, name)
