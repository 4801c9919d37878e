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

from ..params import UAVParams
from . import mass_estimator as me
from ._fields import check_keys
from .base import Controller, MassMeasurement
from .estimators import estimator_of, get_estimator
from .laws import position_control
from .pdc_pid import PAPER, Setpoint, hover_setpoint, integrate_position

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


class AdaptiveState(NamedTuple):
    """The controller's state (batch last)."""

    pos_integral: Array  # shape=(3, *batch), ∫(p − p_ref) dt [m s], clamped
    att_integral: Array  # shape=(3, *batch), q [rad s], clamped
    mass: object  # the mass estimator's state (me.MassEstimate for the default)
    thrust_sum: Array  # shape=(*batch), Σ U1 cos φ cos θ over the attitude updates [N]
    thrust_count: Array  # shape=(*batch), how many (float: a state of the linearisation)
    thrust_total: Array  # shape=(*batch), Σ U1 over them [N]


def _init(gains: AdaptiveGains, uav: UAVParams, batch_shape, dtype) -> AdaptiveState:
    z3 = jnp.zeros((3,) + tuple(batch_shape), dtype)
    z = jnp.zeros(batch_shape, dtype)
    est = estimator_of(gains.estimator).init(gains.estimator, uav, batch_shape, dtype)
    return AdaptiveState(z3, z3, est, z, z, z)


def _position(gains: AdaptiveGains, uav: UAVParams, cfg, state: AdaptiveState, inp, ref, dt):
    estimator = estimator_of(gains.estimator)
    count = jnp.maximum(state.thrust_count, 1.0)
    meas = MassMeasurement(
        f_z=inp.accel[2] + uav.g,
        thrust_z=state.thrust_sum / count,
        thrust=state.thrust_total / count,
        vel=inp.vel,
        valid=state.thrust_count > 0.0,
    )
    before = estimator.mass(gains.estimator, uav, state.mass)
    est = estimator.update(gains.estimator, uav, state.mass, meas, dt)
    mass = estimator.mass(gains.estimator, uav, est)
    # the integrator's thrust m̃ K_i ∫e kept continuous when m̃ moves
    integral = state.pos_integral * (before / mass)[None]
    u1, ang_ref = position_control(uav, cfg, gains.K_pid, inp.pos, inp.vel, ref, integral, mass)
    integral = integrate_position(cfg, integral, inp.pos - ref[0], dt)
    zero = 0.0 * count
    state = AdaptiveState(integral, state.att_integral, est, zero, zero, zero)
    return state, Setpoint(u1, ang_ref)


def _attitude(gains: AdaptiveGains, uav, cfg, state: AdaptiveState, sp: Setpoint, inp, dt):
    """The paper's attitude loop, and the commanded thrust summed for the estimator."""
    state, wrench = PAPER.attitude(gains, uav, cfg, state, sp, inp, dt)
    vertical = sp.thrust * jnp.cos(inp.ang[0]) * jnp.cos(inp.ang[1])
    state = state._replace(
        thrust_sum=state.thrust_sum + vertical,
        thrust_count=state.thrust_count + 1.0,
        thrust_total=state.thrust_total + sp.thrust,
    )
    return state, wrench


def _mass_belief(gains, uav, state: AdaptiveState) -> Array:
    return estimator_of(gains.estimator).mass(gains.estimator, uav, state.mass)


def _trim_guess(gains: AdaptiveGains, uav: UAVParams, mass, state: AdaptiveState, timing):
    """Just before a position update: the estimate at ``mass`` with its steady variance, the
    thrust sums of one position period of hover, no integral."""
    dtype = state.pos_integral.dtype
    n = float(timing.attitude_per_position)
    weight = n * jnp.asarray(mass * uav.g, dtype) * jnp.ones_like(state.thrust_sum)
    est = estimator_of(gains.estimator)
    return state._replace(
        pos_integral=jnp.zeros_like(state.pos_integral),
        mass=est.trim(gains.estimator, uav, mass, state.mass, timing.position_period),
        thrust_sum=weight,
        thrust_count=n * jnp.ones_like(state.thrust_count),
        thrust_total=weight,
    )


def _check(gains: AdaptiveGains, lead: tuple[int, ...]) -> None:
    PAPER.check(gains, lead)  # K_pid, K_ts
    estimator_of(gains.estimator).check(gains.estimator, lead, "estimator")


def _to_dict(gains: AdaptiveGains) -> dict:
    est = estimator_of(gains.estimator).to_dict(gains.estimator)
    return {**PAPER.to_dict(gains), "estimator": est}


def _estimator_from_dict(data, where: str):
    kind = data.get("kind", "kalman") if isinstance(data, dict) else "kalman"
    return get_estimator(kind, where).from_dict(data, where)


def _from_dict(data: dict, where: str) -> AdaptiveGains:
    check_keys(data, {"K_pid", "K_ts", "estimator"}, where, "paper-adaptive")
    if "estimator" not in data:
        raise ValueError(f"{where}: missing field 'estimator' (the mass estimator's parameters)")
    paper = PAPER.from_dict({k: v for k, v in data.items() if k != "estimator"}, where)
    return AdaptiveGains(paper.K_pid, paper.K_ts, _estimator_from_dict(data["estimator"], where))


PAPER_ADAPTIVE = Controller(
    name="paper-adaptive",
    params_type=AdaptiveGains,
    init=_init,
    hover_setpoint=hover_setpoint,
    position=_position,
    attitude=_attitude,
    attitude_reference=lambda sp: sp.attitude,
    mass_belief=_mass_belief,
    trim_guess=_trim_guess,
    check=_check,
    to_dict=_to_dict,
    from_dict=_from_dict,
    seed=lambda lmi: AdaptiveGains(K_pid=lmi.K_pid, K_ts=lmi.K_ts),
    lead_shape=PAPER.lead_shape,
    needs_accel=True,
    doc="the paper's loops with an online mass estimate in the position loop's thrust",
)
