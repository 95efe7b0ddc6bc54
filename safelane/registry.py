"""The components a config may name: SafeLane's own, and those a user registers by an explicit call.

Every component slot of the config names its choice the same way, with ``kind``, looked up in
that slot's :class:`Registry` (never imported), and its other keys are the component's plain
keyword arguments:

=========================  =====================================  ==========================
slot                       registry                               kinds
=========================  =====================================  ==========================
``agent.network``          :data:`NETWORKS`                       ``mlp``, ``ego_attention``
``shield``                 :data:`SHIELDS`                        ``ttc``, ``none``
``reward``                 :data:`safelane.env.REWARDS`           ``safety``
``replay``                 :data:`safelane.replay.REPLAY_BUFFERS` ``prioritized``, ``uniform``
``agent.target_updater``   :data:`safelane.agent.TARGET_UPDATERS` ``soft``, ``hard``
``logger``                 :data:`safelane.logs.LOGGERS`          ``csv``, ``tensorboard``,
                                                                  ``wandb``, ``none``
=========================  =====================================  ==========================

A config loaded from a file someone gave you (an agent file, a resume state) can therefore only
build what these registries hold, with plain keyword arguments, in one non-recursive call.
Hydra's ``instantiate`` would import any module and call any callable a ``_target_`` names, nested
ones included, so SafeLane never hands it a config and refuses Hydra's keys in a loaded one.

Register your own Q-network or shield before composing or loading a config that names it::

    import safelane
    safelane.register_network(MyQNetwork, "my_net")   # agent.network.kind: my_net
    safelane.register_shield(MyShield)                # shield.kind: mypackage.MyShield
"""

from __future__ import annotations

import reprlib
from collections.abc import Mapping
from typing import Any

import torch
from omegaconf import DictConfig, ListConfig, OmegaConf
from torchrl.envs import Transform

from safelane.networks import EgoAttentionQNetwork, MLPQNetwork
from safelane.transforms import SafetyShield

NONE = "none"  # the kind of an optional slot left empty (no shield, no logger)
#: Keys that make Hydra do more than one call with plain arguments: refused anywhere in a config.
HYDRA_KEYS = ("_target_", "_args_", "_partial_", "_recursive_", "_convert_")
PLAIN = (str, int, float, bool, type(None))


class Registry:
    """The named choices of one config slot (``slot``: e.g. ``agent.network``), chosen by ``kind``.

    ``base``: a class every entry must subclass (the slots users register into); None: SafeLane's
    own builder functions. ``optional``: ``kind: none`` is a valid choice that builds nothing.
    """

    def __init__(
        self,
        slot: str,
        entries: Mapping[str, Any],
        base: type | None = None,
        optional: bool = False,
    ):
        self.slot, self.base, self.optional = slot, base, optional
        self._entries: dict[str, Any] = {}
        self._built_in = frozenset(entries)
        for name, entry in entries.items():
            self.register(entry, name)

    def names(self) -> list[str]:
        return sorted(self._entries) + ([NONE] if self.optional else [])

    def __contains__(self, kind: object) -> bool:
        return isinstance(kind, str) and (kind in self._entries or (self.optional and kind == NONE))

    def register(self, entry: Any, name: str | None = None) -> str:
        """Allow ``kind: <name>`` (default: ``module.QualName``) to build ``entry``."""
        if self.base is not None and not (isinstance(entry, type) and issubclass(entry, self.base)):
            raise TypeError(f"{self.slot}: {entry!r} is not a {self.base.__name__} subclass")
        name = name or f"{entry.__module__}.{entry.__qualname__}"
        if name == NONE or not isinstance(name, str):
            raise ValueError(f"{self.slot}: {name!r} cannot name a component")
        if self._entries.get(name, entry) is not entry:
            raise ValueError(f"{self.slot}: {name!r} is already registered to another class")
        self._entries[name] = entry
        return name

    def unregister(self, name: str) -> None:
        """Forget a user's entry (SafeLane's own stay)."""
        if name in self._built_in:
            raise ValueError(f"{self.slot}: {name!r} is SafeLane's own and stays registered")
        self._entries.pop(name, None)

    def enabled(self, cfg: Mapping[str, Any] | None) -> bool:
        """Whether ``cfg`` chooses a component (an optional slot may choose ``kind: none``)."""
        return bool(cfg) and cfg.get("kind") != NONE

    def get(self, kind: Any) -> Any:
        """The entry registered as ``kind``; ``ValueError`` listing the choices otherwise."""
        if not isinstance(kind, str) or kind not in self._entries:
            hint = (
                f" (register your own with safelane.register_{self.slot.rpartition('.')[2]})"
                if self.base is not None
                else ""
            )
            raise ValueError(
                f"kind={reprlib.repr(kind)} is not a registered {self.slot}: must be one of "
                f"{self.names()}{hint}"
            )
        return self._entries[kind]

    def resolve(self, cfg: Mapping[str, Any]) -> tuple[Any, dict[str, Any]]:
        """``(entry, keyword arguments)`` of a config entry (``(None, {})`` for ``kind: none``);
        ``ValueError`` naming the key (relative to the slot) for an unregistered ``kind`` or
        anything but plain values."""
        if isinstance(cfg, DictConfig):
            cfg = OmegaConf.to_container(cfg, resolve=True)
        if not isinstance(cfg, Mapping) or "kind" not in cfg:
            raise ValueError(f"={reprlib.repr(cfg)} is not a mapping with a kind")
        if self.optional and cfg["kind"] == NONE:
            extra = [k for k in cfg if k != "kind"]
            if extra:
                raise ValueError(f"{extra[0]}: kind=none takes no settings")
            return None, {}
        entry = self.get(cfg["kind"])
        kwargs = {}
        for key, value in cfg.items():
            if key == "kind":
                continue
            if not isinstance(key, str) or key.startswith("_"):
                raise ValueError(f"{key}: keys starting with '_' are not allowed here")
            kwargs[key] = plain(value, key)
        return entry, kwargs

    def build(self, cfg: Mapping[str, Any], **fixed: Any) -> Any:
        """``entry(**kwargs, **fixed)``: one call, nothing nested is built (None for
        ``kind: none``)."""
        entry, kwargs = self.resolve(cfg)
        return None if entry is None else entry(**kwargs, **fixed)


def plain(value: Any, key: str) -> Any:
    """``value`` as plain data (numbers, strings, lists, string-keyed dicts without Hydra keys);
    ``ValueError`` otherwise (OmegaConf containers are converted)."""
    if isinstance(value, PLAIN):
        return value
    if isinstance(value, (DictConfig, ListConfig)):
        value = OmegaConf.to_container(value, resolve=True)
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


NETWORKS = Registry(
    "agent.network",
    {"mlp": MLPQNetwork, "ego_attention": EgoAttentionQNetwork},
    base=torch.nn.Module,
)
SHIELDS = Registry("shield", {"ttc": SafetyShield}, base=Transform, optional=True)


def register_network(cls: type, name: str | None = None) -> str:
    """Let configs name your Q-network class (a ``torch.nn.Module`` taking ``observation_shape``,
    ``num_actions`` and its own keyword arguments); returns its ``kind``."""
    return NETWORKS.register(cls, name)


def register_shield(cls: type, name: str | None = None) -> str:
    """Let configs name your shield (a TorchRL ``Transform`` taking ``lanes_count`` and
    ``num_actions``, writing its ``action_mask_key``); returns its ``kind``."""
    return SHIELDS.register(cls, name)
