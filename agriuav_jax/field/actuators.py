"""Actuation stage: the wanted wrench to rotor-speed commands (SPEC §2 mixer with
saturation, :func:`agriuav_jax.model.dynamics.allocate`), and the rotors' first-order lag.

With ``[motor] time_constant`` τ_m > 0 each rotor speed ω_k is part of the integrated
state and follows its saturated command: ``ω̇_k = (ω_cmd,k − ω_k) / τ_m``, integrated
with the plant by the same RK4 step; the forces use ω, not the command. With τ_m = 0 the
rotors reach the command at once (the paper's plant).
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
from jax import Array

from ..model.dynamics import allocate
from .conditions import Conditions

__all__ = ["allocate", "with_motor_lag"]


def with_motor_lag(
    cond: Conditions, plant: Callable[[Array, Array], Array], command: Array, n: int
) -> Callable[[Array], Array]:
    """The derivative of the plant state extended by the rotor speeds (n + 4 rows).

    **Arguments:** ``plant(x, speeds)`` the plant derivative of its ``n``-row state at rotor
    speeds (4, *batch) [rad/s]; ``command`` (4, *batch) the saturated speed command.
    """
    tau = jnp.asarray(cond.motor.time_constant, command.dtype)

    def f(z: Array) -> Array:
        x, w = z[:n], z[n:]
        return jnp.concatenate([plant(x, w), (command - w) / tau])

    return f
