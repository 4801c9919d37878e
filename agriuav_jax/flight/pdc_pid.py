"""The paper's flight software, controller ``"paper"``: the PID position loop (eq. 32–34,
SPEC §6) with the nominal mass ``m̂``, over the robust T-S fuzzy PDC attitude loop (eq. 26–31).

The laws themselves are :func:`agriuav_jax.flight.laws.position_control` and
:func:`~agriuav_jax.flight.laws.attitude_control`; this module puts them behind the
:class:`~agriuav_jax.flight.base.Controller` interface. The rollout it gives is the one of
every release before the interface, bitwise under ``ideal`` (``tests/test_flight.py``).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array

from ..model.params import UAVParams
from ._fields import array_field, check_keys, check_shape
from .base import Controller
from .laws import (
    ControllerState,
    Gains,
    Setpoint,
    attitude_control,
    hover_setpoint,  # noqa: F401  (the controller's hook, registered below)
    integrate_attitude,
    integrate_position,
    position_control,
    weight_integral,
)

__all__ = ["PAPER"]


def _init(gains: Gains, uav: UAVParams, batch_shape, dtype) -> ControllerState:
    z = jnp.zeros((3,) + tuple(batch_shape), dtype)
    return ControllerState(z, z)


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


PAPER = Controller.from_hooks(
    globals(),
    name="paper",
    params_type=Gains,
    seed=lambda lmi, uav=UAVParams(): Gains(K_pid=lmi.K_pid, K_ts=lmi.K_ts),  # lmi: uav's
    lead_shape=lambda gains: tuple(jnp.shape(gains.K_pid)[:-2]),
    doc="the paper's PID position loop with the nominal mass over the T-S fuzzy PDC (SPEC §6)",
)
