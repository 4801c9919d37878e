"""Component-first vector helpers the controllers share (arrays ``(3, *batch)``, batch last,
as the rest of the simulator)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

__all__ = ["against", "cross", "normalize"]


def against(param, like: Array) -> Array:
    """A parameter ``(*p_shape, *gain_batch)`` reshaped to broadcast against ``like``
    ``(*p_shape, *batch)`` with the same rank (shared gains: trailing ones added; batch-last
    gains: unchanged), in ``like``'s dtype."""
    p = jnp.asarray(param, like.dtype)
    return p.reshape(p.shape + (1,) * (like.ndim - p.ndim))


def cross(a: Array, b: Array) -> Array:
    """``a × b`` of two (3, *batch) vectors."""
    return jnp.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def normalize(v: Array) -> Array:
    """``v / ‖v‖`` along the leading (component) axis."""
    return v / jnp.sqrt(jnp.sum(v * v, axis=0, keepdims=True))
