"""Stage ``actuate``: the rotors between their command and the thrust they give
(:mod:`agriuav_jax.field.actuators`).

With a motor time constant τ_m > 0 each rotor speed is part of the integrated state and
follows its command, ``ω̇ = (ω_cmd − ω) / τ_m``, in the same integrator step as the plant;
without, the stage is the identity: the rotors turn at their command at once (the paper's
plant).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp

from ...field.actuators import with_motor_lag
from ...field.conditions import Conditions

__all__ = ["Actuators", "make_actuators"]


class Actuators(NamedTuple):
    """``init(hover (4, *batch)) -> rotor state`` or ``None``;
    ``applied(rotor, command) -> (4, *batch)`` the speeds acting at a step's start [rad/s];
    ``ode(plant, command, x, rotor) -> (f, z0, unpack)``: the derivative ``f(z)`` and the
    initial value ``z0`` of what the integrator advances over the step (the plant's state
    ``x``, and the rotors' with a lag) under the held ``command``, and ``unpack(z) -> (x,
    rotor)``. ``plant(x, speeds)`` is the plant's derivative at rotor speeds ``speeds``."""

    init: Callable
    applied: Callable
    ode: Callable


def make_actuators(cond: Conditions) -> Actuators:
    """The rotors of ``cond`` (``[motor] time_constant``)."""
    if not cond.motor.lag:
        return Actuators(
            init=lambda hover: None,
            applied=lambda rotor, command: command,
            ode=lambda plant, command, x, rotor: (
                lambda z: plant(z, command),
                x,
                lambda z: (z, None),
            ),
        )

    def ode(plant, command, x, rotor):
        n = x.shape[0]
        f = with_motor_lag(cond, plant, command, n)
        return f, jnp.concatenate([x, rotor]), lambda z: (z[:n], z[n:])

    return Actuators(init=lambda hover: hover, applied=lambda rotor, command: rotor, ode=ode)
