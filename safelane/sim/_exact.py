"""Scalar helpers that reproduce numpy's results bit for bit, only cheaper.

Every function here returns exactly the value (including the sign of zero) that the numpy call it
replaces returns in highway-env. The type may differ (``float`` where numpy gives ``np.float64``),
which is harmless: IEEE-754 ``+ - * /`` give the same bits for both types, and the values are never
exposed to the user before they went through an ``np.float64``/``float`` operation in stock code too.

What is *not* used, on purpose:

* ``math.sin``/``math.cos``/... instead of ``np.sin``/``np.cos``/...: numpy dispatches float64
  transcendental functions to its own SIMD kernels, which differ from libm in the last bit.
  Transcendentals are always evaluated with numpy, except for the argument ``±0.0``, whose result is
  checked against numpy once, at import time (:data:`ZERO_SHORTCUTS_EXACT`).
* ``a * b + c * d`` instead of ``np.dot``: numpy evaluates 2-vector dot products with a fused
  multiply-add, which rounds differently. Callers only skip ``np.dot`` when one vector is
  ``(1, ±0)``, where every evaluation order gives the first product exactly (see
  :func:`safelane.sim.vehicles.projected_speed_difference`).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

__all__ = [
    "ZERO_SHORTCUTS_EXACT",
    "arcsin",
    "arctan",
    "clip",
    "cos",
    "sin",
    "tan",
]

_np_sin = np.sin
_np_cos = np.cos
_np_tan = np.tan
_np_arcsin = np.arcsin
_np_arctan = np.arctan


def clip(x, lo, hi):
    """Exact replica of ``np.clip(x, lo, hi)`` for a scalar ``x``.

    numpy's clip is ``minimum(maximum(x, lo), hi)`` with the ``maximum``/``minimum`` ufunc rules:
    keep ``x`` when ``x >= lo`` (resp. ``x <= hi``), otherwise take the bound, and propagate NaN from
    either operand. So ``clip(-0.0, 0.0, 1.0)`` is ``-0.0``, where a ``x if x > lo else lo`` rule
    would give ``0.0``. This is checked against ``np.clip`` over all combinations of signed zeros,
    infinities and NaN at import time (:func:`_check_clip`) and in the tests.
    """
    if x == x and not x >= lo:
        x = lo
    if x == x and not x <= hi:
        x = hi
    return x


def _zero_preserving(np_func):
    """``f(x)`` for an odd function with ``f(±0) = ±0``: skip the ufunc call at zero."""

    def f(x):
        if x == 0:
            return x
        return np_func(x)

    f.__name__ = np_func.__name__
    f.__doc__ = f"``np.{np_func.__name__}(x)``, returning ``x`` itself when ``x`` is ``±0``."
    return f


def _cos(x):
    """``np.cos(x)``, returning ``1.0`` without a ufunc call when ``x`` is ``±0``."""
    if x == 0:
        return 1.0
    return _np_cos(x)


def _same(a, b) -> bool:
    a = float(a)
    b = float(b)
    if a != a:
        return b != b
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


def _check_zero_shortcuts() -> bool:
    """Do numpy's odd transcendental functions map ``±0`` to ``±0`` and ``cos(±0)`` to 1?"""
    for z in (0.0, -0.0, np.float64(0.0), np.float64(-0.0)):
        for func in (_np_sin, _np_tan, _np_arcsin, _np_arctan):
            if not _same(func(z), z):
                return False
        if not _same(_np_cos(z), 1.0):
            return False
    return True


def _check_clip() -> bool:
    values = [-0.0, 0.0, 0.5, -0.5, 1.0, -1.0, math.inf, -math.inf, math.nan]
    for x, lo, hi in itertools.product(values, repeat=3):
        if not _same(clip(x, lo, hi), np.clip(x, lo, hi)):
            return False
    return True


ZERO_SHORTCUTS_EXACT: bool = _check_zero_shortcuts()
"""True when the ``±0`` shortcuts below give numpy's result on this numpy build (checked at import)."""

CLIP_EXACT: bool = _check_clip()
"""True when :func:`clip` reproduces ``np.clip`` on special values (checked at import)."""

if ZERO_SHORTCUTS_EXACT:
    sin = _zero_preserving(_np_sin)
    tan = _zero_preserving(_np_tan)
    arcsin = _zero_preserving(_np_arcsin)
    arctan = _zero_preserving(_np_arctan)
    cos = _cos
else:  # pragma: no cover - depends on the numpy build
    sin, tan, arcsin, arctan, cos = _np_sin, _np_tan, _np_arcsin, _np_arctan, _np_cos

if not CLIP_EXACT:  # pragma: no cover - depends on the numpy build
    clip = np.clip  # noqa: F811
