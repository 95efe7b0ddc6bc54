"""Accelerated, bit-identical simulation backend for highway-env (``highway-v0``, ``highway-fast-v0``).

Public API:

* :func:`make_highway` -- create a stock or accelerated highway environment;
* :data:`FAST_SIM_VERIFIED_VERSIONS` -- highway-env versions the backend is verified on;
* :func:`fast_sim_exact` -- whether the installed highway-env version is one of them;
* :func:`simulate_together` -- step the simulations of several envs as one array program.

The backend never patches highway-env: it only changes the classes of objects owned by its own
environments (see :mod:`safelane.sim.fast`), so stock environments in the same process are unaffected.
"""

from safelane.sim.fast import (
    FAST_SIM_VERIFIED_VERSIONS,
    FastHighwayEnv,
    FastHighwayEnvFast,
    fast_sim_exact,
    make_highway,
    simulate_together,
)

__all__ = [
    "FAST_SIM_VERIFIED_VERSIONS",
    "FastHighwayEnv",
    "FastHighwayEnvFast",
    "fast_sim_exact",
    "make_highway",
    "simulate_together",
]
