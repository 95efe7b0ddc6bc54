"""SafeLane: safe lane-changing agents for highway driving, built from TorchRL components.

``safelane.load_policy(path)`` and ``safelane.load_agent(path)`` load a trained agent safely; the
reusable transforms are in :mod:`safelane.transforms`.
"""

__all__ = ["load_agent", "load_policy"]


def __getattr__(name: str):
    # lazy: ``import safelane.transforms`` must not pull in the app (Hydra, highway-env)
    if name == "load_policy":
        from safelane.policy import load_policy

        return load_policy
    if name == "load_agent":
        from safelane.checkpoint import load_agent

        return load_agent
    raise AttributeError(f"module 'safelane' has no attribute {name!r}")
