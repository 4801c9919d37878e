"""Nonlinear rigid-body dynamics of the '+' quadrotor (SPEC §1–§2, paper eq. 9–25).

State order (SPEC §2), shape ``(12,)``::

    s = (x, y, z, vx, vy, vz, phi, theta, psi, p, q, r)
         position [m] in {E} (North-West-Up), velocity [m/s] in {E},
         Euler angles Z-Y-X [rad], body rates [rad/s].

Everything here is a pure function of arrays, jittable, vmappable and differentiable.
Integrators follow trajax: ``rk4(f, dt)`` returns a stepping function.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from .params import UAVParams

__all__ = [
    "ROTOR_SPIN",
    "rotation_matrix",
    "euler_rate_matrix",
    "drag_force",
    "gyroscopic_torque",
    "mixer_matrix",
    "mixer_inverse",
    "rotor_wrench",
    "allocate",
    "state_derivative",
    "rk4",
    "euler",
]

#: Spin direction s_k of rotors 1..4 (+1: counter-clockwise seen from above), SPEC §2.
ROTOR_SPIN = (1.0, -1.0, 1.0, -1.0)


def rotation_matrix(euler: ArrayLike) -> Array:
    """Body-to-inertial rotation ``R = Rz(psi) Ry(theta) Rx(phi)`` (paper eq. 9).

    **Arguments:** ``euler``: (3,) roll, pitch, yaw [rad].
    **Returns:** (3, 3) orthogonal matrix with det 1.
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


def euler_rate_matrix(euler: ArrayLike) -> Array:
    """``W(Theta)`` with ``Theta_dot = W omega`` (full paper eq. 21, not eq. 22).

    **Arguments:** ``euler``: (3,) [rad]. Singular at theta = ±90°.
    **Returns:** (3, 3).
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


def drag_force(params: UAVParams, velocity: ArrayLike) -> Array:
    """Aerodynamic drag ``D_i = ½ rho C S_i v_i |v_i|`` per inertial axis (SPEC §2) [N], (3,).

    It enters as ``-D/m`` in the translational dynamics, so it always opposes the velocity.
    """
    area = jnp.stack([jnp.asarray(params.Sx), jnp.asarray(params.Sy), jnp.asarray(params.Sz)])
    return 0.5 * params.rho * params.drag_coeff * area * velocity * jnp.abs(velocity)


def gyroscopic_torque(params: UAVParams, body_rates: ArrayLike, rotor_speeds: ArrayLike) -> Array:
    """Rotor gyroscopic torque ``G_a = J_RP Omega_r (-q, p, 0)`` [N m], (3,).

    ``Omega_r = sum_k s_k omega_k``; this is ``-omega x h`` with ``h = J_RP Omega_r e3``,
    the consistent form of paper eq. 19 (SPEC §9.3).
    """
    rotor_speeds = jnp.asarray(rotor_speeds)
    spin = jnp.asarray(ROTOR_SPIN, dtype=rotor_speeds.dtype)
    omega_r = jnp.sum(spin * rotor_speeds)
    p, q = body_rates[0], body_rates[1]
    return params.J_rp * omega_r * jnp.stack([-q, p, jnp.zeros_like(p)])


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


def rotor_wrench(params: UAVParams, rotor_speeds: ArrayLike) -> Array:
    """Thrust [N] and body torques [N m] of the rotors at ``rotor_speeds`` (4,) [rad/s], (4,)."""
    return mixer_matrix(params) @ (rotor_speeds * rotor_speeds)


def allocate(
    params: UAVParams, wrench: ArrayLike, mixer_inv: Array | None = None
) -> tuple[Array, Array]:
    """Rotor speeds that produce the wanted wrench, with speed saturation (SPEC §2).

    The wanted ``(U1, U2, U3, U4)`` (4,) [N, N m] is mapped through the inverse mixer,
    each ``omega_k²`` is clipped to ``[0, omega_max²]``. ``mixer_inv`` (4, 4) may be passed
    precomputed (:func:`mixer_inverse`) to keep it out of a loop.

    **Returns:** ``(rotor_speeds (4,) [rad/s], saturated ())``, ``saturated`` True when any
    rotor was clipped.
    """
    if mixer_inv is None:
        mixer_inv = mixer_inverse(params)
    w2 = mixer_inv @ wrench
    w2_max = params.omega_max**2
    saturated = jnp.any((w2 < 0.0) | (w2 > w2_max))
    w2 = jnp.clip(w2, 0.0, w2_max)
    # sqrt has an infinite slope at 0; the clip already zeroes the gradient there.
    speeds = jnp.sqrt(jnp.maximum(w2, 1e-12 * w2_max))
    return speeds, saturated


def state_derivative(
    params: UAVParams, state: ArrayLike, rotor_speeds: ArrayLike, mass: ArrayLike
) -> Array:
    """Time derivative of the 12-state (SPEC §2, paper eq. 25 with the §9 corrections).

    **Arguments:**

    - ``params``: :class:`UAVParams`.
    - ``state``: (12,) ``(p, v, Theta, omega)`` as in the module docstring.
    - ``rotor_speeds``: (4,) rotor speeds [rad/s] (already saturated).
    - ``mass``: () true mass m(t) [kg].

    **Returns:** (12,) ``(p_dot, v_dot, Theta_dot, omega_dot)``.
    """
    state = jnp.asarray(state)
    v, euler, omega = state[3:6], state[6:9], state[9:12]
    wrench = rotor_wrench(params, rotor_speeds)
    thrust, torque = wrench[0], wrench[1:]

    # eq. 12/23 corrected (SPEC §9.1–9.2): thrust along R e3, gravity -g e3, drag -D/m.
    r_e3 = rotation_matrix(euler)[:, 2]
    gravity = jnp.stack([0.0 * mass, 0.0 * mass, params.g + 0.0 * mass])
    v_dot = thrust / mass * r_e3 - gravity - drag_force(params, v) / mass

    euler_dot = euler_rate_matrix(euler) @ omega  # eq. 21

    inertia = jnp.stack([jnp.asarray(params.Ixx), jnp.asarray(params.Iyy), jnp.asarray(params.Izz)])
    if params.inertia_scales_with_mass:
        inertia = inertia * (mass / params.m_hat)
    # J w_dot = -w x (J w) + G_a + tau  (eq. 25, G_a per SPEC §9.3)
    omega_dot = (
        -jnp.cross(omega, inertia * omega) + gyroscopic_torque(params, omega, rotor_speeds) + torque
    ) / inertia
    return jnp.concatenate([v, v_dot, euler_dot, omega_dot])


Dynamics = Callable[[Array, Array], Array]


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
