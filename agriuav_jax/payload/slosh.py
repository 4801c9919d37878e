"""The tank's slosh mass coupled to the rigid vehicle (issue 21 §3; model: :mod:`.tank`).

State of the slosh, (4, *batch): ``s = (ξx, ξy, ξ̇x, ξ̇y)`` [m, m/s], the moving mass's
displacement along body x and y. The mass ``m1`` sits at

    r1 = (ξx, ξy, z1 + ξx² / (2 Lx) + ξy² / (2 Ly))       (body frame, from the rigid CG)

on a frictionless surface of the tank (``z1`` its rest height), pushed by the surface's
normal force ``N n``, ``n = (−ξx / Lx, −ξy / Ly, 1)``, and a tangential damping force with
``2 ζ ω m1`` per coordinate. The rigid part (airframe and the fixed liquid ``m0``, mass
``M = m − m1``, inertia ``J``) takes the thrust, drag and torques and the reaction
``−(N n + d)`` at ``r1``. Newton–Euler for both bodies is one 9×9 linear system per vehicle
in the body-frame acceleration ``a``, ``ω̇``, ``ξ̈`` and ``ν = N / m1``:

    a − r1 × ω̇ + E ξ̈ − ν n       = g_b + d/m1 − ω × (ω × r1) − 2 ω × ṙ1 − e3 κ
    M a + m1 ν n                  = F_b + M g_b − d
    J ω̇ + m1 ν (r1 × n)           = J ω̇₀ − r1 × d

with ``E = ∂r1/∂ξ`` (3×2), ``ṙ1 = E ξ̇``, ``κ = ξ̇x² / Lx + ξ̇y² / Ly``, ``F_b`` the thrust and
drag in the body frame, ``g_b`` gravity there and ``ω̇₀`` the rigid body's own angular
acceleration (:func:`agriuav_jax.dynamics.state_derivative`'s). Written in ``ν`` the system
stays regular as the tank empties (``m1 → 0``). Internal forces cancel: the total momentum
changes by the external forces only, and with ``ζ = 0`` the energy is conserved
(``tests/test_payload.py``).

The rest height ``z1`` is measured from the rigid part's centre of gravity, which the fixed
liquid moves by ``c = m0 h0' / M`` (``h0'`` its height above the liquid's centre): the static
centre of gravity of the whole vehicle stays that of the airframe (the tank is centred on
it, the liquid's centre of gravity at the airframe's at every fill).
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp
from jax import Array

from ..params import UAVParams
from .tank import Tank, slosh_model

__all__ = ["SLOSH_STATES", "slosh_rest_height", "coupled_accelerations", "with_slosh"]

#: Slosh state rows: displacement [m] and velocity [m/s] along body x, y.
SLOSH_STATES = ("xi_x", "xi_y", "xi_dot_x", "xi_dot_y")

#: Smallest liquid mass the model is evaluated at [kg] (an empty tank: m1 → 0).
_EMPTY = 1e-6


def _cross(a, b):
    return jnp.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def slosh_rest_height(model, liquid_mass, rigid_mass):
    """``z1`` [m]: the moving mass's rest height above the rigid part's centre of gravity
    (module docstring), from the :class:`~agriuav_jax.payload.tank.SloshModel`."""
    z1 = model.h1 - 0.5 * model.h  # above the liquid's (= the airframe's) centre
    z0 = model.h0 - 0.5 * model.h
    return z1 - model.m0 * z0 / rigid_mass


def coupled_accelerations(
    *,
    m1,
    M,
    J,
    length,
    damping_per_mass,
    z1,
    s,
    omega,
    force_b,
    gravity_b,
    omega_dot0,
):
    """Solve the coupled Newton–Euler system (module docstring), batch last.

    **Arguments:** ``m1``, ``M`` (*batch) [kg]; ``J`` (3, *batch) diagonal inertia [kg m²];
    ``length`` (2, *batch) ``Lx, Ly`` [m]; ``damping_per_mass`` (2, *batch) ``2 ζ ω`` [1/s];
    ``z1`` (*batch) [m]; ``s`` (4, *batch) the slosh state; ``omega`` (3, *batch) body rates
    [rad/s]; ``force_b`` (3, *batch) thrust and drag in the body frame [N]; ``gravity_b``
    (3, *batch) [m/s²]; ``omega_dot0`` (3, *batch) the rigid body's own ``ω̇`` [rad/s²].

    **Returns:** ``(a_b, omega_dot, xi_ddot)``: (3, *batch) the rigid CG's acceleration in
    the body frame [m/s²], (3, *batch) [rad/s²], (2, *batch) [m/s²].
    """
    xi, xid = s[0:2], s[2:4]
    inv_l = 1.0 / length
    zero, one = jnp.zeros_like(xi[0]), jnp.ones_like(xi[0])
    r1 = jnp.stack([xi[0], xi[1], z1 + 0.5 * (xi[0] ** 2 * inv_l[0] + xi[1] ** 2 * inv_l[1])])
    ex = jnp.stack([one, zero, xi[0] * inv_l[0]])  # ∂r1/∂ξx
    ey = jnp.stack([zero, one, xi[1] * inv_l[1]])  # ∂r1/∂ξy
    rdot = ex * xid[0] + ey * xid[1]
    n = jnp.stack([-xi[0] * inv_l[0], -xi[1] * inv_l[1], one])
    kappa = xid[0] ** 2 * inv_l[0] + xid[1] ** 2 * inv_l[1]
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


def with_slosh(
    params: UAVParams,
    tank: Tank,
    deriv: Callable,
    frame_of: Callable,
    n: int,
    rates: slice,
) -> Callable:
    """The plant with the tank's slosh: ``plant(x_ext, w, mass, wind) -> dx_ext`` for
    ``x_ext = [x; s]``, ``x`` the rigid state (n, *batch) of ``deriv`` (the simulator's
    ``state_derivative`` or its quaternion form) and ``s`` the slosh state (4, *batch).

    ``frame_of(x) -> (R, omega)``: the body-to-inertial rotation (3, 3, *batch) and the body
    rates (3, *batch) of a rigid state; ``rates``: where ``ω̇`` sits in ``dx``. The liquid is
    the mass above the airframe's (``mass − params.m_hat``, at least 1 µg).
    """

    def plant(x_ext: Array, w: Array, mass: Array, wind: Array | None) -> Array:
        x, s = x_ext[:n], x_ext[n:]
        dx = deriv(params, x, w, mass, wind)  # the rigid vehicle with all of its mass
        liquid = jnp.maximum(mass - params.m_hat, _EMPTY)
        model = slosh_model(tank, liquid, params.g)
        M = mass - model.m1
        rot, omega = frame_of(x)
        g = params.g
        ge = jnp.zeros_like(dx[3:6]).at[2].set(-g)
        force = (dx[3:6] - ge) * mass  # thrust + drag, inertial [N]
        to_body = lambda v: jnp.einsum("ji...,j...->i...", rot, v)  # noqa: E731
        ixx, iyy, izz = params.Ixx, params.Iyy, params.Izz
        if params.inertia_scales_with_mass:
            scale = mass / params.m_hat
            ixx, iyy, izz = ixx * scale, iyy * scale, izz * scale
        ones = jnp.ones_like(mass)
        a_b, omega_dot, xi_dd = coupled_accelerations(
            m1=model.m1,
            M=M,
            J=jnp.stack([ixx * ones, iyy * ones, izz * ones]),
            length=model.length,
            damping_per_mass=2.0 * model.damping * jnp.sqrt(model.omega2),
            z1=slosh_rest_height(model, liquid, M),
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
