"""Controller ``"paper-adaptive"``: the paper's PID + T-S fuzzy PDC with an online mass
estimate in the position loop (docs/controllers.md).

The position loop of SPEC §6 turns its acceleration command into thrust with the nominal
mass, ``U1 = m̂ ‖a + g e3‖``, so a heavier vehicle is held up by the integrator alone. Here
``U1 = m̃ ‖a + g e3‖`` with ``m̃`` the estimate of :mod:`~agriuav_jax.flight.mass_estimator`,
updated at every position-loop update from the accelerometer and the vertical thrust the
vehicle commanded since the last one (the mean of ``U1 cos φ cos θ`` over the attitude
updates, measured attitude; the mixer's saturation is not seen).

When the estimate moves from ``m̃₀`` to ``m̃₁`` the position integral is re-balanced,
``∫e ← (m̃₀ / m̃₁) ∫e``: the integrator's share of the thrust, ``m̃ K_i ∫e``, stays
continuous, and only the estimate's own change ``Δm̃ ‖a + g e3‖`` moves the thrust (a weight
the integrator had already taken up is then unwound by the integrator, as the vehicle
rises). The attitude loop is the paper's, unchanged.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ..model.params import UAVParams
from . import belief
from . import mass_estimator as me
from ._fields import allocation_field, check_keys
from .base import Controller
from .estimators import estimator_from_dict, estimator_of
from .laws import (
    Setpoint,
    hover_setpoint,  # noqa: F401  (the controller's hook, registered below)
    integrate_position,
    position_control,
)
from .pdc_pid import PAPER  # paper-adaptive is the paper's controller with a mass estimate

__all__ = ["AdaptiveGains", "AdaptiveState", "PAPER_ADAPTIVE"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class AdaptiveGains:
    """Parameters of ``paper-adaptive``: ``K_pid`` (3, 9) and ``K_ts`` (8, 3, 9) as in
    :class:`~agriuav_jax.flight.laws.Gains`, and the mass estimator's parameters
    ``estimator``, whose class picks the estimator (default ours,
    :class:`~agriuav_jax.flight.mass_estimator.MassEstimatorParams`; the flight stacks'
    and the oracle in :mod:`~agriuav_jax.flight.estimators`)."""

    K_pid: Array
    K_ts: Array
    estimator: object = me.MassEstimatorParams()
    allocation: str | None = allocation_field()


class AdaptiveState(NamedTuple):
    """The controller's state (batch last)."""

    pos_integral: Array  # shape=(3, *batch), ∫(p − p_ref) dt [m s], clamped
    att_integral: Array  # shape=(3, *batch), q [rad s], clamped
    mass: object  # the mass estimator's state (me.MassEstimate for the default)
    thrust_sum: Array  # shape=(*batch), Σ U1 cos φ cos θ over the attitude updates [N]
    thrust_count: Array  # shape=(*batch), how many (float: a state of the linearisation)
    thrust_total: Array  # shape=(*batch), Σ U1 over them [N]


def _belief(state: AdaptiveState) -> belief.Belief:
    return belief.Belief(state.mass, state.thrust_sum, state.thrust_count, state.thrust_total)


def _with(state: AdaptiveState, b: belief.Belief) -> AdaptiveState:
    return state._replace(
        mass=b.est,
        thrust_sum=b.thrust_sum,
        thrust_count=b.thrust_count,
        thrust_total=b.thrust_total,
    )


def _init(gains: AdaptiveGains, uav: UAVParams, batch_shape, dtype) -> AdaptiveState:
    z3 = jnp.zeros((3,) + tuple(batch_shape), dtype)
    b = belief.init(gains.estimator, uav, batch_shape, dtype)
    return AdaptiveState(z3, z3, *b)


def _position(gains: AdaptiveGains, uav: UAVParams, cfg, state: AdaptiveState, inp, ref, dt):
    b, before, mass = belief.update(gains.estimator, uav, _belief(state), inp.accel, inp.vel, dt)
    # the integrator's thrust m̃ K_i ∫e kept continuous when m̃ moves
    integral = state.pos_integral * (before / mass)[None]
    u1, ang_ref = position_control(uav, cfg, gains.K_pid, inp.pos, inp.vel, ref, integral, mass)
    integral = integrate_position(cfg, integral, inp.pos - ref[0], dt)
    state = _with(state._replace(pos_integral=integral), b)
    return state, Setpoint(u1, ang_ref)


def _attitude(gains: AdaptiveGains, uav, cfg, state: AdaptiveState, sp: Setpoint, inp, dt):
    """The paper's attitude loop, and the commanded thrust summed for the estimator."""
    state, wrench = PAPER.attitude(gains, uav, cfg, state, sp, inp, dt)
    return _with(state, belief.record(_belief(state), sp.thrust, inp.ang)), wrench


def _mass_belief(gains, uav, state: AdaptiveState) -> Array:
    return belief.mass(gains.estimator, uav, _belief(state))


def _trim_guess(gains: AdaptiveGains, uav: UAVParams, mass, state: AdaptiveState, timing):
    """Just before a position update: the estimate at ``mass`` with its steady variance, the
    thrust sums of one position period of hover, no integral."""
    b = belief.trim(gains.estimator, uav, mass, _belief(state), timing)
    return _with(state._replace(pos_integral=jnp.zeros_like(state.pos_integral)), b)


def _check(gains: AdaptiveGains, lead: tuple[int, ...]) -> None:
    PAPER.check(gains, lead)  # K_pid, K_ts
    estimator_of(gains.estimator).check(gains.estimator, lead, "estimator")


def _to_dict(gains: AdaptiveGains) -> dict:
    est = estimator_of(gains.estimator).to_dict(gains.estimator)
    return {**PAPER.to_dict(gains), "estimator": est}


def _from_dict(data: dict, where: str) -> AdaptiveGains:
    check_keys(data, {"K_pid", "K_ts", "estimator"}, where, "paper-adaptive")
    if "estimator" not in data:
        raise ValueError(f"{where}: missing field 'estimator' (the mass estimator's parameters)")
    paper = PAPER.from_dict({k: v for k, v in data.items() if k != "estimator"}, where)
    return AdaptiveGains(paper.K_pid, paper.K_ts, estimator_from_dict(data["estimator"], where))


PAPER_ADAPTIVE = Controller.from_hooks(
    globals(),
    name="paper-adaptive",
    params_type=AdaptiveGains,
    seed=lambda lmi, uav=UAVParams(): AdaptiveGains(K_pid=lmi.K_pid, K_ts=lmi.K_ts),
    lead_shape=PAPER.lead_shape,
    needs_accel=True,
    doc="the paper's loops with an online mass estimate in the position loop's thrust",
)
