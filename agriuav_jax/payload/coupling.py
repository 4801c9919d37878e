"""A payload part that moves, coupled to the rigid vehicle (issue 21 §3–4): a tank's slosh
mass (:mod:`.tank`), a slung load (:mod:`.slung`).

State of the part, (4, *batch): ``s = (ξx, ξy, ξ̇x, ξ̇y)`` [m, m/s], its mass's displacement
along body x and y. The mass ``m1`` sits at ``r1 = (ξx, ξy, z(ξ))`` (body frame, from the
rigid part's centre of gravity) on a frictionless surface ``z(ξ)`` of the vehicle — the
tank's paraboloid ``z1 + ξx² / (2 Lx) + ξy² / (2 Ly)`` (:func:`paraboloid`), the cable's
sphere around its attachment (:func:`sphere`) — pushed by the surface's normal force
``N n``, ``n = (−∂z/∂ξx, −∂z/∂ξy, 1)``, and a tangential damping force (``2 ζ ω m1`` per
coordinate). The rigid part (mass ``M = m − m1``, inertia ``J``) takes the thrust, drag and
torques and the reaction ``−(N n + d)`` at ``r1``. Newton–Euler for both bodies is one 9×9
linear system per vehicle in the body-frame acceleration ``a``, ``ω̇``, ``ξ̈`` and
``ν = N / m1``:

    a − r1 × ω̇ + E ξ̈ − ν n       = g_b + d/m1 − ω × (ω × r1) − 2 ω × ṙ1 − e3 κ
    M a + m1 ν n                  = F_b + M g_b − d
    J ω̇ + m1 ν (r1 × n)           = J ω̇₀ − r1 × d

with ``E = ∂r1/∂ξ`` (3×2), ``ṙ1 = E ξ̇``, ``κ = ξ̇ᵀ (∂²z/∂ξ²) ξ̇``, ``F_b`` the thrust and drag
in the body frame, ``g_b`` gravity there and ``ω̇₀`` the rigid body's own angular
acceleration (:func:`agriuav_jax.dynamics.state_derivative`'s). Written in ``ν`` the system
stays regular as the part's mass vanishes (an emptying tank, a released load). Internal
forces cancel: the total momentum changes by the external forces only, and without damping
the energy is conserved (``tests/test_payload.py``).
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
from jax import Array

from ..params import UAVParams

__all__ = ["PART_STATES", "paraboloid", "sphere", "coupled_accelerations", "with_moving_mass"]

#: State rows of a moving part: displacement [m] and velocity [m/s] along body x, y.
PART_STATES = ("xi_x", "xi_y", "xi_dot_x", "xi_dot_y")


def _cross(a, b):
    return jnp.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def paraboloid(xi, z1, length):
    """The slosh mass's surface ``z = z1 + ξx²/(2 Lx) + ξy²/(2 Ly)`` at ``xi`` (2, *batch):
    ``(z, ∂z/∂ξx, ∂z/∂ξy, ∂²z/∂ξx², ∂²z/∂ξx∂ξy, ∂²z/∂ξy²)``, each (*batch) [m, -, 1/m]."""
    inv_l = 1.0 / length
    z = z1 + 0.5 * (xi[0] ** 2 * inv_l[0] + xi[1] ** 2 * inv_l[1])
    return z, xi[0] * inv_l[0], xi[1] * inv_l[1], inv_l[0], 0.0 * z, inv_l[1]


def sphere(xi, hinge, length):
    """A pendulum's bob on the sphere of radius ``length`` [m] below the hinge at height
    ``hinge`` [m]: ``z = hinge − √(l² − |ξ|²)`` and its derivatives as :func:`paraboloid`'s
    (exact: the cable's tension then points at the hinge)."""
    rho2 = length**2 - xi[0] ** 2 - xi[1] ** 2
    rho = jnp.sqrt(rho2)
    gx, gy = xi[0] / rho, xi[1] / rho
    return hinge - rho, gx, gy, (1.0 + gx * gx) / rho, gx * gy / rho, (1.0 + gy * gy) / rho


def coupled_accelerations(
    *,
    m1,
    M,
    J,
    surface,
    damping_per_mass,
    s,
    omega,
    force_b,
    gravity_b,
    omega_dot0,
):
    """Solve the coupled Newton–Euler system (module docstring), batch last.

    **Arguments:** ``m1``, ``M`` (*batch) [kg]; ``J`` (3, *batch) diagonal inertia [kg m²];
    ``surface``: the moving mass's surface at ``s[0:2]`` (:func:`paraboloid`,
    :func:`sphere`); ``damping_per_mass`` (2, *batch) ``2 ζ ω`` [1/s]; ``s`` (4, *batch)
    the state ``(ξx, ξy, ξ̇x, ξ̇y)``; ``omega`` (3, *batch) body rates [rad/s];
    ``force_b`` (3, *batch) thrust and drag in the body frame [N]; ``gravity_b`` (3, *batch)
    [m/s²]; ``omega_dot0`` (3, *batch) the rigid body's own ``ω̇`` [rad/s²].

    **Returns:** ``(a_b, omega_dot, xi_ddot)``: (3, *batch) the rigid CG's acceleration in
    the body frame [m/s²], (3, *batch) [rad/s²], (2, *batch) [m/s²].
    """
    xi, xid = s[0:2], s[2:4]
    z, gx, gy, hxx, hxy, hyy = surface
    zero, one = jnp.zeros_like(xi[0]), jnp.ones_like(xi[0])
    r1 = jnp.stack([xi[0], xi[1], z])
    ex = jnp.stack([one, zero, gx])  # ∂r1/∂ξx
    ey = jnp.stack([zero, one, gy])  # ∂r1/∂ξy
    rdot = ex * xid[0] + ey * xid[1]
    n = jnp.stack([-gx, -gy, one])
    kappa = hxx * xid[0] ** 2 + 2.0 * hxy * xid[0] * xid[1] + hyy * xid[1] ** 2
    # tangential damping force per unit mass: E (EᵀE)⁻¹ (−C ξ̇), no work along n
    q = -damping_per_mass * xid
    gxx, gxy, gyy = jnp.sum(ex * ex, 0), jnp.sum(ex * ey, 0), jnp.sum(ey * ey, 0)
    det = gxx * gyy - gxy * gxy
    cx, cy = (gyy * q[0] - gxy * q[1]) / det, (gxx * q[1] - gxy * q[0]) / det
    d1 = ex * cx + ey * cy  # d / m1
    rhs1 = gravity_b + d1 - _cross(omega, _cross(omega, r1)) - 2.0 * _cross(omega, rdot)
    rhs1 = rhs1 - jnp.stack([zero, zero, kappa])
    rhs2 = force_b + M * gravity_b - m1 * d1
    rhs3 = J * omega_dot0 - m1 * _cross(r1, d1)
    r1xn = _cross(r1, n)

    # the 9×9 matrix, rows (slosh mass, rigid translation, rigid rotation), columns
    # (a, ω̇, ξ̈, ν); [r1]× ω̇ = r1 × ω̇
    def skew(v):
        return [[zero, -v[2], v[1]], [v[2], zero, -v[0]], [-v[1], v[0], zero]]

    sk = skew(r1)
    rows = []
    for i in range(3):
        rows.append(
            [one if i == j else zero for j in range(3)]
            + [-sk[i][j] for j in range(3)]
            + [ex[i], ey[i], -n[i]]
        )
    for i in range(3):
        rows.append(
            [M if i == j else zero for j in range(3)] + [zero] * 3 + [zero, zero, m1 * n[i]]
        )
    for i in range(3):
        rows.append(
            [zero] * 3 + [J[i] if i == j else zero for j in range(3)] + [zero, zero, m1 * r1xn[i]]
        )
    A = jnp.stack([jnp.stack(r) for r in rows])  # (9, 9, *batch)
    b = jnp.concatenate([rhs1, rhs2, rhs3])  # (9, *batch)
    nb = b.ndim - 1
    A_f = jnp.moveaxis(A, (0, 1), (nb, nb + 1))
    b_f = jnp.moveaxis(b, 0, nb)[..., None]
    u = jnp.moveaxis(jnp.linalg.solve(A_f, b_f)[..., 0], nb, 0)
    return u[0:3], u[3:6], u[6:8]


def with_moving_mass(
    params: UAVParams,
    part,
    deriv: Callable,
    frame_of: Callable,
    n: int,
    rates: slice,
) -> Callable:
    """The plant with a payload part that moves (``part.moving(params, mass, s) -> (m1,
    surface, damping_per_mass)``: a :class:`~agriuav_jax.payload.Tank`'s slosh, a
    :class:`~agriuav_jax.payload.Slung` load): ``plant(x_ext, w, mass, wind) -> dx_ext``
    for ``x_ext = [x; s]``, ``x`` the rigid state (n, *batch) of ``deriv`` (the simulator's
    ``state_derivative`` or its quaternion form) and ``s`` the part's state (4, *batch).

    ``frame_of(x) -> (R, omega)``: the body-to-inertial rotation (3, 3, *batch) and the body
    rates (3, *batch) of a rigid state; ``rates``: where ``ω̇`` sits in ``dx``.
    """

    def plant(x_ext: Array, w: Array, mass: Array, wind: Array | None) -> Array:
        x, s = x_ext[:n], x_ext[n:]
        dx = deriv(params, x, w, mass, wind)  # the rigid vehicle with all of its mass
        m1, surface, damping = part.moving(params, mass, s)
        rot, omega = frame_of(x)
        ge = jnp.zeros_like(dx[3:6]).at[2].set(-params.g)
        force = (dx[3:6] - ge) * mass  # thrust + drag, inertial [N]
        to_body = lambda v: jnp.einsum("ji...,j...->i...", rot, v)  # noqa: E731
        ixx, iyy, izz = params.Ixx, params.Iyy, params.Izz
        if params.inertia_scales_with_mass:
            scale = mass / params.m_hat
            ixx, iyy, izz = ixx * scale, iyy * scale, izz * scale
        ones = jnp.ones_like(mass)
        a_b, omega_dot, xi_dd = coupled_accelerations(
            m1=m1,
            M=mass - m1,
            J=jnp.stack([ixx * ones, iyy * ones, izz * ones]),
            surface=surface,
            damping_per_mass=damping,
            s=s,
            omega=omega,
            force_b=to_body(force),
            gravity_b=to_body(ge),
            omega_dot0=dx[rates],
        )
        v_dot = jnp.einsum("ij...,j...->i...", rot, a_b)
        dx = dx.at[3:6].set(v_dot).at[rates].set(omega_dot)
        return jnp.concatenate([dx, s[2:4], xi_dd])

    return plant
