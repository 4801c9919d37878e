"""A slung load: a point mass on a taut massless cable (issue 21 §4; Sreenath, Lee and
Kumar 2013's model with the vehicle a rigid body).

The load ``m_L`` (a ``fraction`` of the payload, the mass above the airframe's) hangs from
the attachment point ``hinge`` [m] below the vehicle's centre of gravity on a cable of
``length`` l [m]: it moves on the sphere of radius l around that point (state
``(ξx, ξy, ξ̇x, ξ̇y)``, its horizontal offset from below the attachment in the body frame),
the cable's tension pointing at the attachment, coupled to the rigid vehicle by
:func:`~agriuav_jax.model.payload.coupling.coupled_accelerations`. A drop (the profile's payload
going to the airframe's mass) releases it: its mass goes with the payload. The cable stays
taut (a bilateral constraint: a load thrown upward faster than it falls is not modelled);
no air drag on the load. Small swings under a constant thrust with the attachment at the
centre of gravity: ``ω² = g (1 + m_L / m_Q) / l``, ``m_Q`` the rest of the vehicle.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from .coupling import sphere

__all__ = ["Slung"]

_EMPTY = 1e-6  # smallest load [kg] (released: m_L → 0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Slung:
    """``length`` [m] of the cable, ``fraction`` [-] of the payload that hangs from it,
    ``hinge`` [m]: the attachment's distance below the centre of gravity."""

    length: float = 1.0
    fraction: float = 1.0
    hinge: float = 0.0

    def load(self, params, mass):
        """What it takes of the payload [kg]: its ``fraction`` (at least 1 µg)."""
        return self.fraction * jnp.maximum(mass - params.m_hat, _EMPTY)

    def moving(self, params, mass, s):
        """The part interface (:func:`~agriuav_jax.model.payload.coupling.with_moving_mass`): the
        load, its sphere at ``s``, no damping."""
        surface = sphere(s[0:2], -self.hinge, self.length)
        return self.load(params, mass), surface, jnp.zeros((2,) + jnp.shape(mass))
