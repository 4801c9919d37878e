"""The paper's flight software, controller ``"paper"``: the PID position loop (eq. 32–34,
SPEC §6) with the nominal mass ``m̂``, over the robust T-S fuzzy PDC attitude loop (eq. 26–31).

The laws themselves are :func:`agriuav_jax.flight.laws.position_control` and
:func:`~agriuav_jax.flight.laws.attitude_control`; this module puts them behind the
:class:`~agriuav_jax.flight.base.Controller` interface. The rollout it gives is the one of
every release before the interface, bitwise under ``ideal`` (``tests/test_flight.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from ..params import UAVParams
from ._fields import array_field, check_keys, check_shape
from .base import Controller
from .laws import ControllerState, Gains, attitude_control, position_control

__all__ = [
    "Setpoint",
    "PAPER",
    "hover_setpoint",
    "integrate_position",
    "integrate_attitude",
    "weight_integral",
]


class Setpoint(NamedTuple):
    """What the position loop hands the attitude loop (held between its updates)."""

    thrust: Array  # shape=(*batch), U1 [N]
    attitude: Array  # shape=(3, *batch), Θ_ref = (φ_ref, θ_ref, ψ_ref = 0) [rad]


def integrate_position(cfg, integral, err, dt):
    """``∫e`` advanced by ``err`` (3, *batch) [m] over ``dt`` [s], clamped (anti-windup)."""
    lim = cfg.pos_integral_limit
    return jnp.clip(integral + err * dt, -lim, lim)


def integrate_attitude(cfg, integral, err, dt):
    """The attitude integrals ``q`` advanced by ``err`` (3, *batch) [rad] over ``dt``, clamped."""
    lim = cfg.att_integral_limit
    return jnp.clip(integral + err * dt, -lim, lim)


def weight_integral(K_pid, uav: UAVParams, mass, believed):
    """The position integral (3,) [m s] whose PID term asks for the vertical acceleration
    ``g (mass / believed − 1)``: a hover with ``mass`` [kg] when the loop believes
    ``believed`` [kg] (least squares, so a singular integral block still gives a guess)."""
    a_z = uav.g * (mass / believed - 1.0)
    K_i = jnp.asarray(K_pid)[:, 6:9]
    return jnp.linalg.lstsq(K_i, jnp.stack([0.0 * a_z, 0.0 * a_z, a_z]))[0]


def _init(gains: Gains, uav: UAVParams, batch_shape, dtype) -> ControllerState:
    z = jnp.zeros((3,) + tuple(batch_shape), dtype)
    return ControllerState(z, z)


def hover_setpoint(gains, uav: UAVParams, mass, batch_shape, dtype) -> Setpoint:
    """The hover setpoint with ``mass`` [kg]: thrust ``m g``, level."""
    return Setpoint(
        thrust=jnp.full(batch_shape, mass * uav.g, dtype),
        attitude=jnp.zeros((3,) + tuple(batch_shape), dtype),
    )


def _position(gains: Gains, uav, cfg, state: ControllerState, inp, ref, dt):
    u1, ang_ref = position_control(uav, cfg, gains.K_pid, inp.pos, inp.vel, ref, state.pos_integral)
    integral = integrate_position(cfg, state.pos_integral, inp.pos - ref[0], dt)
    return state._replace(pos_integral=integral), Setpoint(u1, ang_ref)


def _attitude(gains: Gains, uav, cfg, state: ControllerState, sp: Setpoint, inp, dt):
    torque, ang_err, _ = attitude_control(
        cfg, gains.K_ts, inp.ang, inp.rates, sp.attitude, state.att_integral, inp.ang_rate
    )
    state = state._replace(att_integral=integrate_attitude(cfg, state.att_integral, ang_err, dt))
    return state, jnp.concatenate([sp.thrust[None], torque])


def _mass_belief(gains, uav: UAVParams, state: ControllerState) -> Array:
    return jnp.full(state.pos_integral.shape[1:], uav.m_hat, state.pos_integral.dtype)


def _trim_guess(gains: Gains, uav: UAVParams, mass, state: ControllerState, timing):
    integral = weight_integral(gains.K_pid, uav, mass, uav.m_hat)
    return state._replace(pos_integral=integral.astype(state.pos_integral.dtype))


def _check(gains: Gains, lead: tuple[int, ...]) -> None:
    check_shape("K_pid", gains.K_pid, lead + (3, 9))
    check_shape("K_ts", gains.K_ts, lead + (8, 3, 9))


def _to_dict(gains: Gains) -> dict:
    return {
        "K_pid": np.asarray(gains.K_pid, dtype=float).tolist(),
        "K_ts": np.asarray(gains.K_ts, dtype=float).tolist(),
    }


def _from_dict(data: dict, where: str) -> Gains:
    check_keys(data, {"K_pid", "K_ts"}, where, "paper")
    return Gains(
        K_pid=array_field(data, "K_pid", (3, 9), where),
        K_ts=array_field(data, "K_ts", (8, 3, 9), where),
    )


PAPER = Controller(
    name="paper",
    params_type=Gains,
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
    seed=lambda lmi, uav=UAVParams(): Gains(K_pid=lmi.K_pid, K_ts=lmi.K_ts),  # lmi: uav's
    lead_shape=lambda gains: tuple(jnp.shape(gains.K_pid)[:-2]),
    doc="the paper's PID position loop with the nominal mass over the T-S fuzzy PDC (SPEC §6)",
)
