"""Stage ``integrate``: the plant's integrated state and one fixed step of the integrator
(SPEC §2: RK4 by default, zero-order hold on the rotor speeds, the mass and the wind).

The state is the rigid body's in the rollout's internal attitude coordinates
(:func:`agriuav_jax.model.dynamics.state_layout`: a quaternion, or the Euler angles as they
are), followed by the moving payload parts' when the vehicle has any (a tank's slosh, a
slung load, coupled by Newton–Euler: :mod:`agriuav_jax.model.payload`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import jax.numpy as jnp

from ...model.dynamics import StateLayout
from ...model.params import UAVParams
from ...model.payload import n_states, with_moving_mass

__all__ = ["Plant", "make_plant"]


class Plant(NamedTuple):
    """The plant's pure functions (batch last):

    - ``derivative(x, speeds, mass, wind) -> dx``: the integrated state's derivative at
      rotor speeds (4, *batch) [rad/s], ``mass`` [kg] and ``wind`` (3, *batch) [m/s] or None;
    - ``join(state, payload) -> x`` and ``split(x) -> (state, payload)``: the rigid state
      (n, *batch) and the parts' (4K, *batch) or ``None``, the rigid part projected back
      onto its manifold (a unit quaternion) by ``split``;
    - ``advance(f, z) -> z``: one integrator step of ``dt`` of ``ż = f(z)``;
    - ``init_payload(batch_shape, dtype)``: the parts at rest, or ``None``."""

    derivative: Callable
    join: Callable
    split: Callable
    advance: Callable
    init_payload: Callable


def make_plant(params: UAVParams, layout: StateLayout, integrator: Callable, dt: float) -> Plant:
    """The plant of the airframe ``params`` (its ``payload`` parts) in the coordinates
    ``layout``, advanced by ``integrator(f, dt)`` (:data:`agriuav_jax.sim.rollout.INTEGRATORS`)."""
    part, n = params.payload, layout.n

    def advance(f, z):
        return integrator(f, dt)(z)

    if part is None:
        rigid = functools.partial(layout.deriv, params)  # (x, w, mass, wind) -> dx
        return Plant(
            derivative=rigid,
            join=lambda state, payload: state,
            split=lambda x: (layout.project(x[:n]), None),
            advance=advance,
            init_payload=lambda batch_shape, dtype: None,
        )
    return Plant(
        derivative=with_moving_mass(params, part, layout.deriv, layout.frame, n, layout.rates),
        join=lambda state, payload: jnp.concatenate([state, payload]),
        split=lambda x: (layout.project(x[:n]), x[n:]),
        advance=advance,
        init_payload=lambda batch_shape, dtype: jnp.zeros((n_states(part),) + batch_shape, dtype),
    )
