"""Stage ``environment``: the air's inertial velocity over a step (the wind of the
conditions, :mod:`agriuav_jax.field.wind`: mean wind, 1 − cos gusts, Dryden turbulence).

Without wind the stage is the identity: no wind (``None``), no state.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ...field.conditions import Conditions, turbulence_steps
from ...field.wind import init_wind_state, wind_filter, wind_step

__all__ = ["Environment", "make_environment"]


class Environment(NamedTuple):
    """``init(keys) -> state`` the turbulence filters' state (5, *batch) or ``None``;
    ``step(state, keys, k, t) -> (wind (3, *batch) [m/s] or None, state)`` at step ``k``
    (int32) and time ``t`` [s], the wind held over the step."""

    init: Callable
    step: Callable


def make_environment(cond: Conditions, dt: float, dtype) -> Environment:
    """The environment of ``cond`` at integration step ``dt`` [s] in ``dtype``."""
    if not cond.wind.on:
        return Environment(init=lambda keys: None, step=lambda state, keys, k, t: (None, state))
    every = turbulence_steps(cond.wind, dt)  # the turbulence's own rate
    filt = None
    if cond.wind.turbulence != "none":
        filt = jax.tree.map(lambda x: jnp.asarray(x, dtype), wind_filter(cond.wind, dt * every))

    def init(keys):
        return None if filt is None else init_wind_state(filt, keys, dtype)

    def step(state, keys, k, t):
        return wind_step(cond, filt, state, keys, k, t, every)

    return Environment(init, step)
