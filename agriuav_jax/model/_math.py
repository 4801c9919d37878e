"""Vectorisable float32 arctangent for the hot loop.

XLA's CPU backend evaluates ``atan2`` and ``asin`` element by element through a scalar
routine (≈ 15 ns each on this project's 2-core machine, measured with
``benchmarks/rollout_throughput.py``), which made the five inverse-trigonometric calls of a
quaternion rollout step cost half of the step. The polynomial below is Cephes' ``atanf``
(range reduction to |x| <= tan(pi/8), degree-9 odd polynomial; relative error ≈ 1e-7, i.e.
float32 rounding) written with ``jnp`` arithmetic only, so XLA vectorises it across the batch.

In float64 the exact ``jnp`` functions are used: the approximation is only for float32, where
it is as accurate as the format (``tests/test_dynamics.py`` checks both).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jax import Array

__all__ = ["atan2", "asin"]

_TAN_3PI_8 = 2.414213562373095
_TAN_PI_8 = 0.4142135623730950


def _atan_nonneg(a: Array) -> Array:
    """atan(a) for a >= 0 (Cephes atanf)."""
    big = a > _TAN_3PI_8
    mid = (a > _TAN_PI_8) & ~big
    safe = jnp.where(big, a, 1.0)
    x = jnp.where(big, -1.0 / safe, jnp.where(mid, (a - 1.0) / (a + 1.0), a))
    y0 = jnp.where(big, 0.5 * math.pi, jnp.where(mid, 0.25 * math.pi, 0.0))
    z = x * x
    p = ((8.05374449538e-2 * z - 1.38776856032e-1) * z + 1.99777106478e-1) * z - 3.33329491539e-1
    return y0 + (p * z * x + x)


def atan2(y: Array, x: Array) -> Array:
    """``arctan2(y, x)`` [rad] in (-pi, pi]; vectorised polynomial in float32, exact in float64."""
    y, x = jnp.asarray(y), jnp.asarray(x)
    if jnp.result_type(y, x) != jnp.float32:
        return jnp.arctan2(y, x)
    ax, ay = jnp.abs(x), jnp.abs(y)
    swap = ay > ax
    num, den = jnp.where(swap, ax, ay), jnp.where(swap, ay, ax)
    r = _atan_nonneg(num / jnp.where(den > 0.0, den, 1.0))
    r = jnp.where(swap, 0.5 * math.pi - r, r)
    r = jnp.where(x < 0.0, math.pi - r, r)
    return jnp.where(y < 0.0, -r, r)


def asin(s: Array) -> Array:
    """``arcsin(s)`` [rad] for s in [-1, 1], through :func:`atan2` (exact in float64)."""
    s = jnp.asarray(s)
    if s.dtype != jnp.float32:
        return jnp.arcsin(s)
    return atan2(s, jnp.sqrt(jnp.maximum(1.0 - s * s, 0.0)))
