"""Nonlinear rigid-body dynamics of the '+' quadrotor (SPEC §1–§2, paper eq. 9–25).

State order (SPEC §2), shape ``(12, *batch)``::

    s = (x, y, z, vx, vy, vz, phi, theta, psi, p, q, r)
         position [m] in {E} (North-West-Up), velocity [m/s] in {E},
         Euler angles Z-Y-X [rad], body rates [rad/s].

Batch axes come *last* ("structure of arrays"): ``state[3]`` of a ``(12, B)`` batch is one
contiguous vector of B numbers, so the batched rollout vectorises across vehicles on the
CPU instead of striding through ``(B, 12)`` rows. Every function here takes components on
the leading axis and any trailing batch shape, including none; it is pure, jittable,
vmappable and differentiable. Integrators follow trajax: ``rk4(f, dt)`` returns a stepping
function.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from . import _math
from .params import UAVParams

__all__ = [
    "ROTOR_SPIN",
    "rotation_matrix",
    "thrust_direction",
    "euler_rate_matrix",
    "euler_rates",
    "drag_force",
    "drag_gains",
    "gyroscopic_torque",
    "mixer_matrix",
    "mixer_inverse",
    "rotor_wrench",
    "allocate",
    "state_derivative",
    "quat_from_euler",
    "euler_from_quat",
    "euler_from_matrix",
    "rotation_matrix_quat",
    "to_quat_state",
    "to_euler_state",
    "quat_attitude",
    "state_derivative_quat",
    "normalize_quat_state",
    "rk4",
    "euler",
    "StateLayout",
    "state_layout",
]

#: Spin direction s_k of rotors 1..4 (+1: counter-clockwise seen from above), SPEC §2.
ROTOR_SPIN = (1.0, -1.0, 1.0, -1.0)


def rotation_matrix(euler: ArrayLike) -> Array:
    """Body-to-inertial rotation ``R = Rz(psi) Ry(theta) Rx(phi)`` (paper eq. 9).

    **Arguments:** ``euler``: (3, *batch) roll, pitch, yaw [rad].
    **Returns:** (3, 3, *batch) orthogonal matrix with det 1.
    """
    phi, theta, psi = euler[0], euler[1], euler[2]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, st = jnp.cos(theta), jnp.sin(theta)
    cp, sp = jnp.cos(psi), jnp.sin(psi)
    return jnp.stack(
        [
            jnp.stack([ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp]),
            jnp.stack([ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp]),
            jnp.stack([-st, sf * ct, cf * ct]),
        ]
    )


def thrust_direction(euler: ArrayLike) -> Array:
    """Third column ``R e3`` of :func:`rotation_matrix` (SPEC §1), (3, *batch)."""
    phi, theta, psi = euler[0], euler[1], euler[2]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    st = jnp.sin(theta)
    cp, sp = jnp.cos(psi), jnp.sin(psi)
    return jnp.stack([cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * jnp.cos(theta)])


def euler_rates(euler: ArrayLike, body_rates: ArrayLike) -> Array:
    """``Theta_dot = W(Theta) omega`` (eq. 21) without forming W, (3, *batch) [rad/s]."""
    phi, theta = euler[0], euler[1]
    p, q, r = body_rates[0], body_rates[1], body_rates[2]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct = jnp.cos(theta)
    tt = jnp.sin(theta) / ct
    qr_rot = sf * q + cf * r
    return jnp.stack([p + tt * qr_rot, cf * q - sf * r, qr_rot / ct])


def euler_rate_matrix(euler: ArrayLike) -> Array:
    """``W(Theta)`` with ``Theta_dot = W omega`` (full paper eq. 21, not eq. 22).

    **Arguments:** ``euler``: (3, *batch) [rad]. Singular at theta = ±90°.
    **Returns:** (3, 3, *batch).
    """
    phi, theta = euler[0], euler[1]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    ct, tt = jnp.cos(theta), jnp.tan(theta)
    zero, one = jnp.zeros_like(phi), jnp.ones_like(phi)
    return jnp.stack(
        [
            jnp.stack([one, sf * tt, cf * tt]),
            jnp.stack([zero, cf, -sf]),
            jnp.stack([zero, sf / ct, cf / ct]),
        ]
    )


def drag_gains(params: UAVParams) -> tuple:
    """The drag's gain per inertial axis, ``k_i = ½ rho C S_i`` [N s²/m²] (SPEC §2): what
    :func:`drag_force` multiplies ``v_i |v_i|`` by, and what a wind estimate from the drag
    inverts (:mod:`agriuav_jax.flight.drift_guidance`). **Returns:** ``(k_x, k_y, k_z)``."""
    k = 0.5 * params.rho * params.drag_coeff
    return tuple(k * area for area in (params.Sx, params.Sy, params.Sz))


def drag_force(params: UAVParams, velocity: ArrayLike) -> Array:
    """Aerodynamic drag ``D_i = ½ rho C S_i v_i |v_i|`` per inertial axis (SPEC §2) [N].

    ``velocity`` (3, *batch) [m/s] -> (3, *batch). It enters as ``-D/m`` in the translational
    dynamics, so it always opposes the velocity.
    """
    v = jnp.asarray(velocity)
    return jnp.stack([k * v[i] * jnp.abs(v[i]) for i, k in enumerate(drag_gains(params))])


def gyroscopic_torque(params: UAVParams, body_rates: ArrayLike, rotor_speeds: ArrayLike) -> Array:
    """Rotor gyroscopic torque ``G_a = J_RP Omega_r (-q, p, 0)`` [N m], (3, *batch).

    ``body_rates`` (3, *batch) [rad/s], ``rotor_speeds`` (4, *batch) [rad/s].
    ``Omega_r = sum_k s_k omega_k``; this is ``-omega x h`` with ``h = J_RP Omega_r e3``,
    the consistent form of paper eq. 19 (SPEC §9.3).
    """
    w = jnp.asarray(rotor_speeds)
    omega_r = sum(s * w[k] for k, s in enumerate(ROTOR_SPIN))
    p, q = body_rates[0], body_rates[1]
    h = params.J_rp * omega_r
    return jnp.stack([-h * q, h * p, jnp.zeros_like(p)])


def mixer_matrix(params: UAVParams) -> Array:
    """'+' layout map from squared rotor speeds to the wrench (SPEC §2), (4, 4).

    ``(T, tau_x, tau_y, tau_z) = M @ (w1², w2², w3², w4²)``; rotor 1 front (+x_B),
    2 left (+y_B), 3 back, 4 right.
    """
    b, lb, d = params.b, params.arm * params.b, params.d
    z = 0.0 * b
    return jnp.stack(
        [
            jnp.stack([b, b, b, b]),
            jnp.stack([z, lb, z, -lb]),
            jnp.stack([-lb, z, lb, z]),
            jnp.stack([-d, d, -d, d]),
        ]
    )


def mixer_inverse(params: UAVParams) -> Array:
    """Closed-form inverse of :func:`mixer_matrix`, (4, 4): wrench -> squared speeds [rad²/s²]."""
    t = 0.25 / params.b
    a = 0.5 / (params.arm * params.b)
    y = 0.25 / params.d
    z = 0.0 * t
    return jnp.stack(
        [
            jnp.stack([t, z, -a, -y]),
            jnp.stack([t, a, z, y]),
            jnp.stack([t, z, a, -y]),
            jnp.stack([t, -a, z, y]),
        ]
    )


def _apply4(m: Array, x: Array) -> Array:
    """``m @ x`` for a (4, 4) matrix and x (4, *batch), written out so batches stay SoA."""
    return jnp.stack([sum(m[i, k] * x[k] for k in range(4)) for i in range(4)])


def rotor_wrench(params: UAVParams, rotor_speeds: ArrayLike) -> Array:
    """Thrust [N] and body torques [N m] at ``rotor_speeds`` (4, *batch) [rad/s], (4, *batch)."""
    w = jnp.asarray(rotor_speeds)
    return _apply4(mixer_matrix(params), w * w)


def allocate(
    params: UAVParams, wrench: ArrayLike, mixer_inv: Array | None = None
) -> tuple[Array, Array]:
    """Rotor speeds that produce the wanted wrench, with speed saturation (SPEC §2).

    The wanted ``(U1, U2, U3, U4)`` (4, *batch) [N, N m] is mapped through the inverse mixer,
    each ``omega_k²`` is clipped to ``[0, omega_max²]``. ``mixer_inv`` (4, 4) may be passed
    precomputed (:func:`mixer_inverse`) to keep it out of a loop.

    **Returns:** ``(rotor_speeds (4, *batch) [rad/s], saturated (*batch))``, ``saturated``
    True when any rotor was clipped.
    """
    if mixer_inv is None:
        mixer_inv = mixer_inverse(params)
    w2 = _apply4(mixer_inv, jnp.asarray(wrench))
    w2_max = params.omega_max**2
    saturated = jnp.any((w2 < 0.0) | (w2 > w2_max), axis=0)
    w2 = jnp.clip(w2, 0.0, w2_max)
    # sqrt has an infinite slope at 0; the clip already zeroes the gradient there.
    speeds = jnp.sqrt(jnp.maximum(w2, 1e-12 * w2_max))
    return speeds, saturated


def _forces_and_torques(params, v, r_e3, omega, rotor_speeds, mass, wind=None):
    """Translational and rotational accelerations (3, *batch) each, given R e3 (3, *batch).
    ``wind`` (3, *batch) [m/s]: the air's inertial velocity; drag acts on ``v - wind``."""
    wrench = rotor_wrench(params, rotor_speeds)
    thrust, torque = wrench[0], wrench[1:]

    # eq. 12/23 corrected (SPEC §9.1–9.2): thrust along R e3, gravity -g e3, drag -D/m.
    inv_m = 1.0 / mass
    drag = drag_force(params, v if wind is None else v - wind)
    gravity = jnp.stack([0.0, 0.0, params.g]).reshape((3,) + (1,) * (v.ndim - 1))
    v_dot = jnp.stack([(thrust * r_e3[i] - drag[i]) * inv_m for i in range(3)]) - gravity

    ixx, iyy, izz = params.Ixx, params.Iyy, params.Izz
    if params.inertia_scales_with_mass:
        scale = mass / params.m_hat
        ixx, iyy, izz = ixx * scale, iyy * scale, izz * scale
    p, q, r = omega[0], omega[1], omega[2]
    gyro = gyroscopic_torque(params, omega, rotor_speeds)
    # J w_dot = -w x (J w) + G_a + tau  (eq. 25, G_a per SPEC §9.3), J diagonal (eq. 17)
    omega_dot = jnp.stack(
        [
            ((iyy - izz) * q * r + gyro[0] + torque[0]) / ixx,
            ((izz - ixx) * p * r + gyro[1] + torque[1]) / iyy,
            ((ixx - iyy) * p * q + gyro[2] + torque[2]) / izz,
        ]
    )
    return v_dot, omega_dot


def state_derivative(
    params: UAVParams,
    state: ArrayLike,
    rotor_speeds: ArrayLike,
    mass: ArrayLike,
    wind: ArrayLike | None = None,
) -> Array:
    """Time derivative of the 12-state (SPEC §2, paper eq. 25 with the §9 corrections).

    **Arguments:**

    - ``params``: :class:`UAVParams`.
    - ``state``: (12, *batch) ``(p, v, Theta, omega)`` as in the module docstring.
    - ``rotor_speeds``: (4, *batch) rotor speeds [rad/s] (already saturated).
    - ``mass``: (*batch) true mass m(t) [kg].
    - ``wind``: (3, *batch) inertial air velocity [m/s] (``None``: still air); the drag acts
      on the air-relative velocity (field conditions, ``docs/field-conditions.md``).

    **Returns:** (12, *batch) ``(p_dot, v_dot, Theta_dot, omega_dot)``.
    """
    state = jnp.asarray(state)
    v, euler, omega = state[3:6], state[6:9], state[9:12]
    v_dot, omega_dot = _forces_and_torques(
        params, v, thrust_direction(euler), omega, rotor_speeds, mass, wind
    )
    euler_dot = euler_rates(euler, omega)  # eq. 21
    return jnp.concatenate([v, v_dot, euler_dot, omega_dot])


# --- The same ODE with the attitude as a unit quaternion (SPEC §2, "Integration") ----------
# Scalar-first q = (w, x, y, z), body-to-inertial. The 13-state (p, v, q, omega) has no
# trigonometric function in its right-hand side and no singularity at theta = ±90°; on a
# CPU this removes most of the cost of a step. Outputs are converted back to Euler angles.


def quat_from_euler(euler: ArrayLike) -> Array:
    """Unit quaternion (4, *batch) of the Z-Y-X Euler angles (3, *batch) [rad]."""
    h = 0.5 * jnp.asarray(euler)
    cf, sf = jnp.cos(h[0]), jnp.sin(h[0])
    ct, st = jnp.cos(h[1]), jnp.sin(h[1])
    cp, sp = jnp.cos(h[2]), jnp.sin(h[2])
    return jnp.stack(
        [
            cf * ct * cp + sf * st * sp,
            sf * ct * cp - cf * st * sp,
            cf * st * cp + sf * ct * sp,
            cf * ct * sp - sf * st * cp,
        ]
    )


def _quat_rows(q: Array):
    w, x, y, z = q[0], q[1], q[2], q[3]
    r11 = 1.0 - 2.0 * (y * y + z * z)
    r21 = 2.0 * (x * y + w * z)
    r31 = 2.0 * (x * z - w * y)
    r32 = 2.0 * (y * z + w * x)
    r33 = 1.0 - 2.0 * (x * x + y * y)
    return r11, r21, r31, r32, r33


def rotation_matrix_quat(q: ArrayLike) -> Array:
    """Body-to-inertial rotation (3, 3, *batch) of a unit quaternion (4, *batch), scalar
    first (equal to :func:`rotation_matrix` of its Euler angles)."""
    w, x, y, z = (jnp.asarray(q)[i] for i in range(4))
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
        ]
    )


def euler_from_matrix(R: ArrayLike) -> Array:
    """Z-Y-X Euler angles (3, *batch) [rad] of a rotation matrix (3, 3, *batch) (the inverse
    of :func:`rotation_matrix`, paper eq. 9, for |pitch| < 90°)."""
    R = jnp.asarray(R)
    ct = jnp.sqrt(R[2, 1] ** 2 + R[2, 2] ** 2)
    return jnp.stack(
        [_math.atan2(R[2, 1], R[2, 2]), _math.atan2(-R[2, 0], ct), _math.atan2(R[1, 0], R[0, 0])]
    )


def euler_from_quat(q: ArrayLike) -> Array:
    """Z-Y-X Euler angles (3, *batch) [rad] of a unit quaternion (4, *batch)."""
    r11, r21, r31, r32, r33 = _quat_rows(jnp.asarray(q))
    ct = jnp.sqrt(r32 * r32 + r33 * r33)
    return jnp.stack([_math.atan2(r32, r33), _math.atan2(-r31, ct), _math.atan2(r21, r11)])


def quat_attitude(q: ArrayLike, body_rates: ArrayLike) -> tuple[Array, Array, Array]:
    """Euler angles, their rates ``W(Theta) omega`` and ``cos(tilt)`` from a quaternion.

    The rates use the sines and cosines read off the rotation matrix (no sin/cos calls).
    **Returns:** ``(euler (3, *batch) [rad], euler_rate (3, *batch) [rad/s],
    cos_tilt (*batch))`` with ``cos_tilt = cos(phi) cos(theta) = R33``.
    """
    r11, r21, r31, r32, r33 = _quat_rows(jnp.asarray(q))
    ct = jnp.sqrt(r32 * r32 + r33 * r33)
    st = -r31
    euler = jnp.stack([_math.atan2(r32, r33), _math.atan2(st, ct), _math.atan2(r21, r11)])
    inv_ct = 1.0 / ct
    sf, cf = r32 * inv_ct, r33 * inv_ct
    p, qb, r = body_rates[0], body_rates[1], body_rates[2]
    qr_rot = sf * qb + cf * r
    rates = jnp.stack([p + st * inv_ct * qr_rot, cf * qb - sf * r, qr_rot * inv_ct])
    return euler, rates, r33


def to_quat_state(state: ArrayLike) -> Array:
    """(12, *batch) Euler state -> (13, *batch) ``(p, v, q, omega)``."""
    state = jnp.asarray(state)
    return jnp.concatenate([state[0:6], quat_from_euler(state[6:9]), state[9:12]])


def to_euler_state(state: ArrayLike) -> Array:
    """(13, *batch) quaternion state -> (12, *batch) Euler state (SPEC §2 order)."""
    state = jnp.asarray(state)
    return jnp.concatenate([state[0:6], euler_from_quat(state[6:10]), state[10:13]])


def normalize_quat_state(state: Array) -> Array:
    """Project the quaternion of a (13, *batch) state back onto the unit sphere."""
    q = state[6:10]
    q = q * jax.lax.rsqrt(jnp.sum(q * q, axis=0))[None]
    return jnp.concatenate([state[0:6], q, state[10:13]])


def state_derivative_quat(
    params: UAVParams,
    state: ArrayLike,
    rotor_speeds: ArrayLike,
    mass: ArrayLike,
    wind: ArrayLike | None = None,
) -> Array:
    """:func:`state_derivative` for the (13, *batch) quaternion state ``(p, v, q, omega)``.

    Same forces and torques; ``q_dot = ½ q ⊗ (0, omega)`` replaces eq. 21.
    """
    state = jnp.asarray(state)
    q, omega = state[6:10], state[10:13]
    w, x, y, z = q[0], q[1], q[2], q[3]
    r_e3 = jnp.stack([2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)])
    p, qb, r = omega[0], omega[1], omega[2]
    q_dot = 0.5 * jnp.stack(
        [
            -(x * p + y * qb + z * r),
            w * p + y * r - z * qb,
            w * qb + z * p - x * r,
            w * r + x * qb - y * p,
        ]
    )
    v_dot, omega_dot = _forces_and_torques(
        params, state[3:6], r_e3, omega, rotor_speeds, mass, wind
    )
    return jnp.concatenate([state[3:6], v_dot, q_dot, omega_dot])


class StateLayout(NamedTuple):
    """How a rollout holds the attitude internally (:func:`state_layout`): its size ``n``,
    the conversions from and to the public (12, *batch) Euler state, the ODE ``deriv``
    (:func:`state_derivative` or :func:`state_derivative_quat`), the ``project`` after a
    step, where the body rates sit (``rates``), and, of an internal state,
    ``attitude(x) -> (euler, euler_rates, cos_tilt, body_rates)`` and
    ``frame(x) -> (R (3, 3, *batch), body_rates)``."""

    n: int
    to_internal: Callable
    to_public: Callable
    deriv: Callable
    project: Callable
    rates: slice
    attitude: Callable
    frame: Callable


def state_layout(attitude: str) -> StateLayout:
    """The internal state of ``attitude`` ``"quaternion"`` (13: no trigonometric call in the
    ODE, normalised after each step) or ``"euler"`` (the 12-state of SPEC §2 as is)."""
    if attitude == "quaternion":
        return StateLayout(
            n=13,
            to_internal=to_quat_state,
            to_public=to_euler_state,
            deriv=state_derivative_quat,
            project=normalize_quat_state,
            rates=slice(10, 13),
            attitude=lambda x: quat_attitude(x[6:10], x[10:13]) + (x[10:13],),
            frame=lambda x: (rotation_matrix_quat(x[6:10]), x[10:13]),
        )

    def euler_attitude(x):
        ang, rates = x[6:9], x[9:12]
        return ang, euler_rates(ang, rates), jnp.cos(ang[0]) * jnp.cos(ang[1]), rates

    same = lambda x: x  # noqa: E731
    return StateLayout(
        n=12,
        to_internal=same,
        to_public=same,
        deriv=state_derivative,
        project=same,
        rates=slice(9, 12),
        attitude=euler_attitude,
        frame=lambda x: (rotation_matrix(x[6:9]), x[9:12]),
    )


Dynamics = Callable[[Array], Array]


def rk4(f: Dynamics, dt: float) -> Callable[[Array], Array]:
    """Classical fixed-step RK4 for the autonomous-in-step ``f(x)`` (ZOH inputs), dt [s]."""

    def step(x: Array) -> Array:
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    return step


def euler(f: Dynamics, dt: float) -> Callable[[Array], Array]:
    """Explicit Euler, for like-for-like comparisons with simpler simulators, dt [s]."""

    def step(x: Array) -> Array:
        return x + dt * f(x)

    return step
