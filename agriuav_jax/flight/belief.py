"""The mass a controller believes, kept by a mass estimator (docs/controllers.md): the part
every controller that takes an ``estimator`` shares (``paper-adaptive``, and ``se3``,
``lqr``, ``px4`` when their parameters name one).

An estimator (:data:`agriuav_jax.flight.estimators.ESTIMATORS`) is updated at each position
update from the accelerometer and the thrust the vehicle commanded since the last one: the
attitude updates between two position updates sum ``U1 cos φ cos θ`` (measured attitude) and
``U1`` (:func:`record`), the position update turns the sums into a
:class:`~agriuav_jax.flight.base.MassMeasurement` and restarts them (:func:`update`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ..model.params import UAVParams
from .base import MassMeasurement
from .estimators import estimator_from_dict, estimator_of

__all__ = [
    "Belief",
    "init",
    "update",
    "record",
    "mass",
    "trim",
    "optional_init",
    "estimator_dict",
    "estimator_field",
    "check_estimator",
]


class Belief(NamedTuple):
    """The estimator's state and the thrust sums of the current interval (batch last)."""

    est: object  # the estimator's state (mass_estimator.MassEstimate for the default)
    thrust_sum: Array  # shape=(*batch), Σ U1 cos φ cos θ over the attitude updates [N]
    thrust_count: Array  # shape=(*batch), how many (float: a state of the linearisation)
    thrust_total: Array  # shape=(*batch), Σ U1 over them [N]


def init(p, uav: UAVParams, batch_shape, dtype) -> Belief:
    """At t = 0: the estimator's initial state, no thrust summed."""
    z = jnp.zeros(batch_shape, dtype)
    return Belief(estimator_of(p).init(p, uav, batch_shape, dtype), z, z, z)


def mass(p, uav: UAVParams, b: Belief) -> Array:
    """The mass the controller uses (*batch) [kg]."""
    return estimator_of(p).mass(p, uav, b.est)


def update(p, uav: UAVParams, b: Belief, accel: Array, vel: Array, period: float):
    """At a position update of ``period`` [s], with the measured acceleration ``accel``
    (3, *batch) [m/s², gravity removed] and the estimated velocity ``vel`` (3, *batch):
    **returns** ``(belief, mass before, mass after)`` [kg], the sums restarted."""
    estimator = estimator_of(p)
    count = jnp.maximum(b.thrust_count, 1.0)
    meas = MassMeasurement(
        f_z=accel[2] + uav.g,
        thrust_z=b.thrust_sum / count,
        thrust=b.thrust_total / count,
        vel=vel,
        valid=b.thrust_count > 0.0,
    )
    before = estimator.mass(p, uav, b.est)
    est = estimator.update(p, uav, b.est, meas, period)
    after = estimator.mass(p, uav, est)
    zero = 0.0 * count
    return Belief(est, zero, zero, zero), before, after


def record(b: Belief, thrust: Array, ang: Array) -> Belief:
    """At an attitude update: the commanded thrust ``thrust`` (*batch) [N] at the measured
    attitude ``ang`` (3, *batch) [rad] added to the sums."""
    vertical = thrust * jnp.cos(ang[0]) * jnp.cos(ang[1])
    return b._replace(
        thrust_sum=b.thrust_sum + vertical,
        thrust_count=b.thrust_count + 1.0,
        thrust_total=b.thrust_total + thrust,
    )


def trim(p, uav: UAVParams, mass, b: Belief, timing) -> Belief:
    """Just before a position update of a hover with ``mass`` [kg]: the estimate at it with
    its steady variance, the thrust sums of one position period of hover."""
    n = float(timing.attitude_per_position)
    weight = n * jnp.asarray(mass * uav.g, b.thrust_sum.dtype) * jnp.ones_like(b.thrust_sum)
    est = estimator_of(p).trim(p, uav, mass, b.est, timing.position_period)
    return Belief(est, weight, n * jnp.ones_like(b.thrust_count), weight)


# --- an optional estimator (None: the controller uses m̂) ---------------------------------------


def optional_init(p, uav: UAVParams, batch_shape, dtype) -> Belief | None:
    """:func:`init`, or ``None`` without an estimator."""
    return None if p is None else init(p, uav, batch_shape, dtype)


def estimator_dict(p) -> dict:
    """A gains file's ``estimator`` field (none without an estimator)."""
    return {} if p is None else {"estimator": estimator_of(p).to_dict(p)}


def estimator_field(data: dict, where: str):
    """The estimator's parameters of a gains file's optional ``estimator`` field, or None."""
    value = data.get("estimator")
    return None if value is None else estimator_from_dict(value, where)


def check_estimator(p, lead: tuple[int, ...]) -> None:
    """The estimator's own check (shapes), when there is one."""
    if p is not None:
        estimator_of(p).check(p, lead, "estimator")
