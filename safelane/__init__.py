"""SafeLane: safe lane-changing agents for highway driving, built from TorchRL components.

``safelane.load_policy(path)`` and ``safelane.load_env(path)`` load a trained agent and its env
safely (its shield included); ``safelane.register_network`` / ``register_shield`` let configs name
your own classes; the reusable transforms are in :mod:`safelane.transforms`.
"""

import importlib

__all__ = ["load_agent", "load_env", "load_policy", "register_network", "register_shield"]

# lazy: ``import safelane.transforms`` must not pull in the app (Hydra, highway-env)
_HOMES = {
    "load_agent": "safelane.checkpoint",
    "load_env": "safelane.policy",
    "load_policy": "safelane.policy",
    "register_network": "safelane.registry",
    "register_shield": "safelane.registry",
}


def __getattr__(name: str):
    if name in _HOMES:
        return getattr(importlib.import_module(_HOMES[name]), name)
    raise AttributeError(f"module 'safelane' has no attribute {name!r}")
