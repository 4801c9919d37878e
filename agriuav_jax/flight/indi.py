"""Controller ``"indi"``: incremental nonlinear dynamic inversion, the inner loop as Smeur,
Chu and de Croon (2016, *Adaptive incremental nonlinear dynamic inversion for attitude
control of micro air vehicles*, JGCD 39(3)) and the outer loop as their cascaded INDI
(Smeur, de Croon and Chu 2018, *Cascaded incremental nonlinear dynamic inversion for MAV
disturbance rejection*, CEP 73), docs/controllers.md.

INDI commands *increments* on what the actuators are doing now, computed from the measured
(filtered) acceleration: a model error or a disturbance — a payload that changes the mass —
shows up in the measured acceleration and is cancelled by the next increment, with no mass
estimate and no integrator.

**Inner loop** (attitude rate, on the IMU's attitude Θ and rates ω):

    ν = k_att ⊙ (Θ_cmd − Θ) − k_rate ⊙ ω                       (angular-acceleration reference)
    τ_cmd = τ_f + (ν − ω̇_f) ⊘ G                                    [N m]

``ω̇_f`` the measured rates' difference through a second-order Butterworth at ``cutoff``,
``τ_f`` the actuator model's torque (a first-order lag ``act_tau`` on what the mixer makes
of the command within the rotor limits: the rotors' dynamics and saturation) through the
*same* filter (so both are equally delayed), ``G`` (3,) the
control effectiveness [1/(kg m²)] (``Δω̇ = G ⊙ Δτ``; seed 1/J of the airframe).

**Outer loop** (position rate, on the estimated position and velocity and the accelerometer):

    ν_a = k_pos ⊙ (p_ref − p) + k_vel ⊙ (v_ref − v) + a_ref        (acceleration reference)
    (Δφ, Δθ, Δf) = M⁻¹ (ν_a − a_f),   M = ∂a/∂(φ, θ, f) at (φ_f, θ_f, f_f),
    a(φ, θ, f) = f R(φ, θ, ψ) e3 − g e3

with ``a_f`` the measured acceleration (gravity removed) and ``φ_f, θ_f`` the attitude,
through the outer filter ``cutoff_outer``, ``f_f = ‖a_f + g e3‖`` the measured specific
thrust; the commands are ``φ_cmd = φ_f + Δφ``, ``θ_cmd = θ_f + Δθ`` (within ``tilt_max``)
and ``U1 = U1_f + m̂ Δf`` with ``U1_f`` the filtered actuator-model thrust. m̂ only scales
the loop gain of the thrust increment: a heavier vehicle's weight is already in ``U1_f``.

**Allocation** (its authors' implementation, Smeur, Höppener and de Wagter 2017): the
weighted least squares ``wls`` of :mod:`~agriuav_jax.flight.allocation`, yaw weighted
lowest so that a saturating request gives up yaw first; the actuator model follows the
same allocation. A gains file's ``"allocation"`` may name another.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..model.dynamics import mixer_inverse, rotor_wrench, thrust_direction
from ..model.params import UAVParams
from . import filters
from ._fields import allocation_field, array_field, check_keys, check_shape
from ._vectors import against
from .allocation import Allocation, make_allocator
from .base import Controller
from .laws import _wrap_angle

__all__ = ["IndiGains", "IndiState", "IndiSetpoint", "INDI"]

#: Parameters: name -> shape.
_FIELDS = {
    "k_pos": (3,),
    "k_vel": (3,),
    "k_att": (3,),
    "k_rate": (3,),
    "effectiveness": (3,),
}
_SCALARS = ("act_tau", "cutoff", "cutoff_outer", "tilt_max")
_NOTCH = ("notch_inner", "notch_outer", "notch_bandwidth")


def _vec(*v):
    return dataclasses.field(default_factory=lambda: jnp.asarray(v, dtype=float))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class IndiGains:
    """Parameters of ``indi``:

    - ``k_pos`` (3,) [1/s²], ``k_vel`` (3,) [1/s]: the outer loop's acceleration reference
      (seed: ω_n = 1.5 rad/s horizontal, 2 rad/s vertical, critically damped);
    - ``k_att`` (3,) [1/s²], ``k_rate`` (3,) [1/s]: the inner loop's angular-acceleration
      reference (seed: ω_n = 20 rad/s, ζ = 0.8 on every axis);
    - ``effectiveness`` (3,) [1/(kg m²)]: G, the angular acceleration per torque (seed: 1/J);
    - static settings: ``act_tau`` [s], the actuator model's time constant (seed 0.03, the
      field preset's rotor lag); ``cutoff`` [Hz] the inner filter (20), ``cutoff_outer``
      [Hz] the outer filter (5), ``tilt_max`` [rad] the attitude command's limit (35°);
      ``notch_inner``, ``notch_outer`` [Hz]: a second-order notch of ``notch_bandwidth``
      [Hz] (:func:`~agriuav_jax.flight.filters.notch2`) after the inner (outer) loop's
      low-pass, on the measurement and on the actuator model alike, so both stay equally
      delayed (0: none, the default). For a payload mode the loop should leave alone: a
      sloshing tank's (docs/vehicles.md).
    """

    k_pos: Array = _vec(2.25, 2.25, 4.0)
    k_vel: Array = _vec(3.0, 3.0, 4.0)
    k_att: Array = _vec(400.0, 400.0, 400.0)
    k_rate: Array = _vec(32.0, 32.0, 32.0)
    effectiveness: Array = _vec(1 / 0.03, 1 / 0.03, 1 / 0.06)
    act_tau: float = dataclasses.field(default=0.03, metadata=dict(static=True))
    cutoff: float = dataclasses.field(default=20.0, metadata=dict(static=True))
    cutoff_outer: float = dataclasses.field(default=5.0, metadata=dict(static=True))
    tilt_max: float = dataclasses.field(default=0.6108652381980153, metadata=dict(static=True))
    notch_inner: float = dataclasses.field(default=0.0, metadata=dict(static=True))
    notch_outer: float = dataclasses.field(default=0.0, metadata=dict(static=True))
    notch_bandwidth: float = dataclasses.field(default=0.5, metadata=dict(static=True))
    allocation: str | None = allocation_field()


class IndiState(NamedTuple):
    """The controller's state (batch last): actuator model, filters, last rates."""

    torque_act: Array  # shape=(3, *batch), the actuator model's torque [N m]
    torque_filt: Array  # shape=(4, 3, *batch), its filter's last inputs and outputs
    rate_prev: Array  # shape=(3, *batch), the rates of the last attitude update [rad/s]
    wdot_filt: Array  # shape=(4, 3, *batch), the angular acceleration's filter
    thrust_act: Array  # shape=(*batch), the actuator model's thrust [N]
    thrust_filt: Array  # shape=(4, *batch), its outer filter
    accel_filt: Array  # shape=(4, 3, *batch), the accelerometer's outer filter
    att_filt: Array  # shape=(4, 2, *batch), roll and pitch through the outer filter
    att_last: Array  # shape=(2, *batch), the last measured roll and pitch [rad]
    inner_notch: Array | None = None  # shape=(4, 6, *batch): (ω̇_f, τ_f)'s notch, if any
    outer_notch: Array | None = None  # shape=(4, 6, *batch): (a_f, φ_f, θ_f, U1_f)'s notch


class IndiSetpoint(NamedTuple):
    """What the outer loop hands the inner loop (held between its updates)."""

    thrust: Array  # shape=(*batch), U1 [N]
    attitude: Array  # shape=(3, *batch), Θ_cmd (ψ = 0) [rad]


def _init(gains: IndiGains, uav: UAVParams, batch_shape, dtype) -> IndiState:
    return _hover_state(gains, uav, uav.m_hat, tuple(batch_shape), dtype)


def _hover_state(gains: IndiGains, uav, mass, shape, dtype) -> IndiState:
    """The state of a hover with ``mass`` [kg]: the actuators at its weight, filters settled."""
    z3 = jnp.zeros((3,) + shape, dtype)
    weight = jnp.full(shape, mass * uav.g, dtype)
    z6 = jnp.zeros((6,) + shape, dtype)
    return IndiState(
        inner_notch=filters.biquad_init(z6) if gains.notch_inner > 0.0 else None,
        outer_notch=(
            filters.biquad_init(z6.at[5].set(weight)) if gains.notch_outer > 0.0 else None
        ),
        torque_act=z3,
        torque_filt=filters.biquad_init(z3),
        rate_prev=z3,
        wdot_filt=filters.biquad_init(z3),
        thrust_act=weight,
        thrust_filt=filters.biquad_init(weight),
        accel_filt=filters.biquad_init(z3),
        att_filt=filters.biquad_init(jnp.zeros((2,) + shape, dtype)),
        att_last=jnp.zeros((2,) + shape, dtype),
    )


def hover_setpoint(gains, uav: UAVParams, mass, batch_shape, dtype) -> IndiSetpoint:
    """Hover with ``mass`` [kg]: the thrust ``m g``, level."""
    shape = tuple(batch_shape)
    return IndiSetpoint(jnp.full(shape, mass * uav.g, dtype), jnp.zeros((3,) + shape, dtype))


def _inv3(m: Array) -> Array:
    """The inverse of (3, 3, *batch) matrices by the adjugate."""
    c = lambda i, j: (  # noqa: E731
        m[(i + 1) % 3, (j + 1) % 3] * m[(i + 2) % 3, (j + 2) % 3]
        - m[(i + 1) % 3, (j + 2) % 3] * m[(i + 2) % 3, (j + 1) % 3]
    )
    cof = jnp.stack([jnp.stack([c(i, j) for j in range(3)]) for i in range(3)])
    det = jnp.sum(m[0] * cof[0], axis=0)
    return jnp.swapaxes(cof, 0, 1) / det[None, None]


def _position(gains: IndiGains, uav: UAVParams, cfg, state: IndiState, inp, ref, dt):
    p_ref, v_ref, a_ref = ref
    outer = filters.butterworth2(gains.cutoff_outer, dt)
    a_f, accel_filt = filters.biquad(outer, state.accel_filt, inp.accel)
    att_f, att_filt = filters.biquad(outer, state.att_filt, state.att_last)
    u1_f, thrust_filt = filters.biquad(outer, state.thrust_filt, state.thrust_act)
    notch = filters.notch2(gains.notch_outer, gains.notch_bandwidth, dt)
    y, outer_notch = filters.biquad(
        notch, state.outer_notch, jnp.concatenate([a_f, att_f, u1_f[None]])
    )
    a_f, att_f, u1_f = y[0:3], y[3:5], y[5]
    nu = (
        against(gains.k_pos, inp.pos) * (p_ref - inp.pos)
        + against(gains.k_vel, inp.vel) * (v_ref - inp.vel)
        + a_ref
    )
    f_f = jnp.sqrt(jnp.sum(a_f.at[2].add(uav.g) ** 2, axis=0))  # measured specific thrust

    def accel(x):  # a(φ, θ, f) at ψ = 0, for one vehicle
        zero = 0.0 * x[0]
        ang = jnp.stack([x[0], x[1], zero])
        return x[2] * thrust_direction(ang) - jnp.stack([zero, zero, zero + uav.g])

    x_f = jnp.stack([att_f[0], att_f[1], f_f])  # (3, *batch)
    jac = jax.jacfwd(accel)
    for _ in range(x_f.ndim - 1):  # (3, 3, *batch): one batch axis in practice
        jac = jax.vmap(jac, in_axes=-1, out_axes=-1)
    M = jac(x_f)
    d = jnp.einsum("ij...,j...->i...", _inv3(M), nu - a_f)
    roll = jnp.clip(att_f[0] + d[0], -gains.tilt_max, gains.tilt_max)
    pitch = jnp.clip(att_f[1] + d[1], -gains.tilt_max, gains.tilt_max)
    u1 = jnp.maximum(u1_f + uav.m_hat * d[2], 0.0)
    sp = IndiSetpoint(u1, jnp.stack([roll, pitch, jnp.zeros_like(roll)]))
    state = state._replace(
        accel_filt=accel_filt,
        att_filt=att_filt,
        thrust_filt=thrust_filt,
        outer_notch=outer_notch,
    )
    return state, sp


def _attitude(gains: IndiGains, uav: UAVParams, cfg, state: IndiState, sp: IndiSetpoint, inp, dt):
    inner = filters.butterworth2(gains.cutoff, dt)
    w = inp.rates
    w_dot, wdot_filt = filters.biquad(inner, state.wdot_filt, (w - state.rate_prev) / dt)
    tau_f, torque_filt = filters.biquad(inner, state.torque_filt, state.torque_act)
    notch = filters.notch2(gains.notch_inner, gains.notch_bandwidth, dt)
    y, inner_notch = filters.biquad(notch, state.inner_notch, jnp.concatenate([w_dot, tau_f]))
    w_dot, tau_f = y[0:3], y[3:6]
    err = (sp.attitude - inp.ang).at[2].set(_wrap_angle(sp.attitude[2] - inp.ang[2]))
    nu = against(gains.k_att, w) * err - against(gains.k_rate, w) * w
    tau = tau_f + (nu - w_dot) / against(gains.effectiveness, w)
    wrench = jnp.concatenate([sp.thrust[None], tau])
    # the actuator model: the rotors follow what the allocation gives (the command within the
    # rotor limits: an increment on an unreachable torque would wind up) with a first-order lag
    speeds, _ = make_allocator(INDI.allocation_of(gains), uav)(wrench, mixer_inverse(uav))
    reached = rotor_wrench(uav, speeds)
    a = dt / (gains.act_tau + dt)
    state = state._replace(
        torque_act=state.torque_act + a * (reached[1:] - state.torque_act),
        torque_filt=torque_filt,
        rate_prev=w,
        wdot_filt=wdot_filt,
        thrust_act=state.thrust_act + a * (reached[0] - state.thrust_act),
        att_last=inp.ang[0:2],
        inner_notch=inner_notch,
    )
    return state, wrench


def _allocation(gains: IndiGains) -> Allocation:
    """The allocation ``indi``'s stack runs: its authors' weighted least squares with yaw
    weighted lowest (``wls``: Smeur, Höppener and de Wagter 2017, Paparazzi's
    ``stabilization_indi``). A file's ``allocation`` replaces it through
    :meth:`~agriuav_jax.flight.Controller.allocation_of`, which the actuator model reads
    too."""
    return Allocation("wls")


def _trim_guess(gains: IndiGains, uav: UAVParams, mass, state: IndiState, timing):
    """A settled hover with ``mass`` [kg] (the actuators carrying its weight)."""
    return _hover_state(gains, uav, mass, state.thrust_act.shape, state.thrust_act.dtype)


def _seed(lmi, uav: UAVParams = UAVParams()) -> IndiGains:
    """The seed for airframe ``uav``: the loops' bandwidths of :class:`IndiGains` (angular
    and linear accelerations: any airframe's) with the effectiveness G = 1/J of ``uav``."""
    del lmi
    G = tuple(1.0 / float(i) for i in (uav.Ixx, uav.Iyy, uav.Izz))
    return IndiGains(effectiveness=jnp.asarray(G, dtype=float))


def _check(gains: IndiGains, lead: tuple[int, ...]) -> None:
    for name, shape in _FIELDS.items():
        check_shape(name, getattr(gains, name), lead + shape)


def _to_dict(gains: IndiGains) -> dict:
    out = {n: np.asarray(getattr(gains, n), dtype=float).tolist() for n in _FIELDS}
    out.update({n: float(getattr(gains, n)) for n in _SCALARS})
    if gains.notch_inner > 0.0 or gains.notch_outer > 0.0:  # written only when in use
        out.update({n: float(getattr(gains, n)) for n in _NOTCH})
    return out


def _from_dict(data: dict, where: str) -> IndiGains:
    check_keys(data, set(_FIELDS) | set(_SCALARS) | set(_NOTCH), where, "indi")
    values = {n: array_field(data, n, s, where) for n, s in _FIELDS.items()}
    for n, v in values.items():
        if np.any(v <= 0.0):
            raise ValueError(f"{where}: field {n!r} must be > 0, got {v}")
    for n in _SCALARS:
        if n in data:
            v = float(array_field(data, n, (), where))
            hi = 1.5 if n == "tilt_max" else (1.0 if n == "act_tau" else 1000.0)
            if not 0.0 < v <= hi:
                raise ValueError(f"{where}: field {n!r} must be in (0, {hi:g}], got {v!r}")
            values[n] = v
    for n in _NOTCH:  # [Hz]: 0 is no notch; the bandwidth > 0
        if n in data:
            v = float(array_field(data, n, (), where))
            lo_ok = v > 0.0 if n == "notch_bandwidth" else v >= 0.0
            if not (lo_ok and v <= 1000.0):
                bound = "(0, 1000]" if n == "notch_bandwidth" else "[0, 1000] (0: none)"
                raise ValueError(f"{where}: field {n!r} must be in {bound} Hz, got {v!r}")
            values[n] = v
    return IndiGains(**values)


INDI = Controller.from_hooks(
    globals(),
    name="indi",
    params_type=IndiGains,
    mass_belief=lambda gains, uav, state: jnp.asarray(uav.m_hat),
    lead_shape=lambda gains: tuple(jnp.shape(gains.k_pos)[:-1]),
    needs_accel=True,
    doc="incremental nonlinear dynamic inversion (Smeur, Chu and de Croon 2016, 2018)",
)
