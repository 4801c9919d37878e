"""Controller ``"se3"``: the geometric tracking controller on SE(3) of Lee, Leok and
McClamroch (2010), as RotorPy's ``SE3Control.update`` implements it (docs/controllers.md).

Position loop (at its rate, on the estimated position and velocity), with ``e = p − p_ref``,
``ė = v − v_ref`` and the optional integral ``∫e`` (``ki_pos``, clamped as the paper's):

    F_des = m̂ (−k_p ⊙ e − k_d ⊙ ė − k_i ⊙ ∫e + a_ref + g e3)                        [N]
    b3_d = F_des / ‖F_des‖,  b2_d = b3_d × c1_d / ‖·‖ with c1_d = (cos ψ_d, sin ψ_d, 0),
    b1_d = b2_d × b3_d,  R_d = [b1_d b2_d b3_d]                                    (ψ_d = 0)

Attitude loop (at its rate, on the IMU's attitude R and body rates Ω):

    U1 = F_des · R e3,   e_R = ½ vee(R_dᵀ R − Rᵀ R_d),   e_Ω = Ω − (0, 0, ψ̇_d)
    τ = J (−k_R ⊙ e_R − k_Ω ⊙ e_Ω) + Ω × J Ω                                        [N m]

with ``J = diag(Ixx, Iyy, Izz)`` of :class:`~agriuav_jax.model.params.UAVParams`. The attitude
gains are multiplied by the inertia (RotorPy's meaning, [1/s²] and [1/s]); every gain is a
3-vector per axis. Seed: RotorPy's defaults (``rotorpy/controllers/quadrotor_control.py``,
v3.0.0: ``kp_pos = (6.5, 6.5, 15)``, ``kd_pos = (4, 4, 9)``, ``kp_att = 310``,
``kd_att = 57``) and no integral. The integral exists only where the parameters have
``ki_pos`` (a 3-vector, ``None`` = none): without it a heavier vehicle hovers below the
reference (``e_z = −g (m/m̂ − 1) / k_p,z``) and the closed loop has no integrator state,
whose neutral mode would otherwise leave the linearisation without a trim. With a mass
estimator in ``estimator`` (:mod:`~agriuav_jax.flight.belief`) its estimate replaces m̂.
``tests/test_controller_family.py`` checks the thrust and moment against RotorPy's
``SE3Control.update`` to 1e-9.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..model.dynamics import euler_from_matrix, rotation_matrix
from ..model.params import UAVParams
from . import belief
from ._fields import allocation_field, array_field, check_keys, check_shape
from ._vectors import against, cross, normalize
from .base import Controller
from .laws import integrate_position

__all__ = ["SE3Gains", "SE3State", "SE3Setpoint", "SE3", "attitude_error", "desired_attitude"]

_FIELDS = ("kp_pos", "kd_pos", "ki_pos", "kp_att", "kd_att")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SE3Gains:
    """Parameters of ``se3``, each a 3-vector (x, y, z or roll, pitch, yaw axis):

    - ``kp_pos`` [1/s²], ``kd_pos`` [1/s]: position and velocity gains of the desired
      acceleration (multiplied by m̂ for the force); ``ki_pos`` [1/s³] the integral gain, or
      ``None`` (default, RotorPy's controller): no integral;
    - ``kp_att`` [1/s²], ``kd_att`` [1/s]: attitude and rate gains (multiplied by J);
    - ``estimator``: a mass estimator's parameters (:mod:`~agriuav_jax.flight.estimators`),
      whose estimate replaces m̂ in ``F_des`` (``None``, default: m̂).
    """

    kp_pos: Array = dataclasses.field(default_factory=lambda: jnp.array([6.5, 6.5, 15.0]))
    kd_pos: Array = dataclasses.field(default_factory=lambda: jnp.array([4.0, 4.0, 9.0]))
    ki_pos: Array | None = None
    kp_att: Array = dataclasses.field(default_factory=lambda: jnp.full(3, 310.0))
    kd_att: Array = dataclasses.field(default_factory=lambda: jnp.full(3, 57.0))
    estimator: object = None
    allocation: str | None = allocation_field()


class SE3State(NamedTuple):
    """The controller's state (batch last)."""

    pos_integral: Array | None  # shape=(3, *batch), ∫(p − p_ref) dt [m s], clamped (or None)
    belief: belief.Belief | None = None  # the mass estimator's (or None)


class SE3Setpoint(NamedTuple):
    """What the position loop hands the attitude loop (held between its updates)."""

    force: Array  # shape=(3, *batch), F_des in {E} [N]
    R_des: Array  # shape=(3, 3, *batch), the attitude it asks for (body to {E})


def desired_attitude(force: Array, yaw: Array) -> Array:
    """``R_d`` (3, 3, *batch) whose third column is ``force`` (3, *batch) normalised and whose
    first column lies in the plane of ``c1 = (cos yaw, sin yaw, 0)`` (*batch) [rad]."""
    b3 = normalize(force)
    c1 = jnp.stack([jnp.cos(yaw), jnp.sin(yaw), jnp.zeros_like(yaw)])
    b2 = normalize(cross(b3, c1))
    b1 = cross(b2, b3)
    return jnp.stack([b1, b2, b3], axis=1)


def attitude_error(R_des: Array, R: Array) -> Array:
    """``e_R = ½ vee(R_dᵀ R − Rᵀ R_d)`` (3, *batch) of two (3, 3, *batch) rotations."""
    m = jnp.einsum("ki...,kj...->ij...", R_des, R)  # R_dᵀ R
    s = 0.5 * (m - jnp.swapaxes(m, 0, 1))
    return jnp.stack([-s[1, 2], s[0, 2], -s[0, 1]])


def _init(gains: SE3Gains, uav: UAVParams, batch_shape, dtype) -> SE3State:
    b = belief.optional_init(gains.estimator, uav, batch_shape, dtype)
    if gains.ki_pos is None:
        return SE3State(None, b)
    return SE3State(jnp.zeros((3,) + tuple(batch_shape), dtype), b)


def hover_setpoint(gains, uav: UAVParams, mass, batch_shape, dtype) -> SE3Setpoint:
    """Hover with ``mass`` [kg]: the force ``m g e3``, level."""
    shape = tuple(batch_shape)
    force = jnp.zeros((3,) + shape, dtype).at[2].set(jnp.asarray(mass * uav.g, dtype))
    eye = jnp.eye(3, dtype=dtype).reshape((3, 3) + (1,) * len(shape))
    return SE3Setpoint(force, jnp.broadcast_to(eye, (3, 3) + shape))


def _position(gains: SE3Gains, uav: UAVParams, cfg, state: SE3State, inp, ref, dt):
    p_ref, v_ref, a_ref = ref
    e, ev = inp.pos - p_ref, inp.vel - v_ref
    g_e3 = jnp.zeros_like(a_ref).at[2].set(uav.g)
    mass, integral = uav.m_hat, state.pos_integral
    if gains.estimator is not None:
        b, before, mass = belief.update(gains.estimator, uav, state.belief, inp.accel, inp.vel, dt)
        if integral is not None:  # the integral's force m̃ k_i ∫e kept continuous
            integral = integral * (before / mass)[None]
        state = state._replace(belief=b)
    acc = -against(gains.kp_pos, e) * e - against(gains.kd_pos, ev) * ev + a_ref + g_e3
    if gains.ki_pos is not None:
        acc = acc - against(gains.ki_pos, integral) * integral
        state = state._replace(pos_integral=integrate_position(cfg, integral, e, dt))
    force = mass * acc
    yaw = jnp.zeros(force.shape[1:], force.dtype)  # ψ_ref = 0 (SPEC §5)
    return state, SE3Setpoint(force, desired_attitude(force, yaw))


def _inertia(uav: UAVParams, like: Array) -> Array:
    return (
        jnp.stack([uav.Ixx, uav.Iyy, uav.Izz])
        .astype(like.dtype)
        .reshape((3,) + (1,) * (like.ndim - 1))
    )


def _attitude(gains: SE3Gains, uav: UAVParams, cfg, state: SE3State, sp: SE3Setpoint, inp, dt):
    R = rotation_matrix(inp.ang)
    u1 = jnp.sum(sp.force * R[:, 2], axis=0)  # F_des · R e3
    e_R = attitude_error(sp.R_des, R)
    w = inp.rates
    e_w = w  # ψ̇_d = 0
    J = _inertia(uav, w)
    tau = J * (-against(gains.kp_att, e_R) * e_R - against(gains.kd_att, e_w) * e_w) + cross(
        w, J * w
    )
    if state.belief is not None:
        state = state._replace(belief=belief.record(state.belief, u1, inp.ang))
    return state, jnp.concatenate([u1[None], tau])


def _mass_belief(gains, uav: UAVParams, state: SE3State) -> Array:
    if state.belief is None:
        return jnp.asarray(uav.m_hat)
    return belief.mass(gains.estimator, uav, state.belief)


def _trim_guess(gains: SE3Gains, uav: UAVParams, mass, state: SE3State, timing):
    """The integral that carries the weight of ``mass`` [kg] (``k_i,z ∫e_z = −g (m/m̂ − 1)``)."""
    believed = uav.m_hat
    if gains.estimator is not None:  # the estimate at the mass: nothing left to integrate
        state = state._replace(belief=belief.trim(gains.estimator, uav, mass, state.belief, timing))
        believed = mass
    if gains.ki_pos is None:
        return state
    ki = jnp.asarray(gains.ki_pos)[2]
    need = -uav.g * (mass / believed - 1.0)
    iz = jnp.where(ki > 0.0, need / jnp.where(ki > 0.0, ki, 1.0), 0.0)
    return state._replace(
        pos_integral=state.pos_integral.at[2].set(iz.astype(state.pos_integral.dtype))
    )


def _present(gains: SE3Gains) -> tuple[str, ...]:
    return tuple(n for n in _FIELDS if getattr(gains, n) is not None)


def _check(gains: SE3Gains, lead: tuple[int, ...]) -> None:
    for name in _present(gains):
        check_shape(name, getattr(gains, name), lead + (3,))
    belief.check_estimator(gains.estimator, lead)


def _to_dict(gains: SE3Gains) -> dict:
    out = {n: np.asarray(getattr(gains, n), dtype=float).tolist() for n in _present(gains)}
    return {**out, **belief.estimator_dict(gains.estimator)}


def _from_dict(data: dict, where: str) -> SE3Gains:
    check_keys(data, set(_FIELDS) | {"estimator"}, where, "se3")
    names = [n for n in _FIELDS if n != "ki_pos" or data.get("ki_pos") is not None]
    values = {n: array_field(data, n, (3,), where) for n in names}
    for n, v in values.items():
        if np.any(v < 0.0):
            raise ValueError(f"{where}: field {n!r} must be >= 0 (a gain per axis), got {v}")
    return SE3Gains(**values, estimator=belief.estimator_field(data, where))


SE3 = Controller.from_hooks(
    globals(),
    name="se3",
    params_type=SE3Gains,
    attitude_reference=lambda sp: euler_from_matrix(sp.R_des),
    seed=lambda lmi, uav=UAVParams(): SE3Gains(),  # any airframe's (their docstrings)
    lead_shape=lambda gains: tuple(jnp.shape(gains.kp_pos)[:-1]),
    needs_accel=lambda gains: gains.estimator is not None,
    doc="geometric tracking on SE(3) (Lee, Leok and McClamroch 2010; RotorPy's SE3Control)",
)
