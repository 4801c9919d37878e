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
acceleration (:func:`agriuav_jax.model.dynamics.state_derivative`'s). Written in ``ν`` the system
stays regular as the part's mass vanishes (an emptying tank, a released load). Internal
forces cancel: the total momentum changes by the external forces only, and without damping
the energy is conserved (``tests/test_payload.py``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import Array

from ..params import UAVParams

__all__ = [
    "PART_STATES",
    "Parts",
    "split_parts",
    "n_states",
    "each_moving",
    "paraboloid",
    "sphere",
    "coupled_accelerations",
    "with_moving_mass",
]

#: State rows of a moving part: displacement [m] and velocity [m/s] along body x, y.
PART_STATES = ("xi_x", "xi_y", "xi_dot_x", "xi_dot_y")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Parts:
    """Several moving parts on one vehicle (a sloshing tank and a slung load), in order: each
    part's payload is what the parts before it left, so a ``Slung`` first takes its
    ``fraction`` of the payload and a ``Tank`` after it holds the rest as liquid. Each part
    answers ``load(params, mass) -> kg`` (what it takes of the payload) besides ``moving``."""

    parts: tuple


def split_parts(part) -> tuple:
    """The parts of ``UAVParams.payload`` as a tuple (``None``: none; one part: itself)."""
    if part is None:
        return ()
    return tuple(part.parts) if isinstance(part, Parts) else (part,)


def n_states(part) -> int:
    """Rows of the payload parts' state: 4 per part (:data:`PART_STATES`)."""
    return len(PART_STATES) * len(split_parts(part))


def each_moving(parts: tuple, params: UAVParams, mass, s: tuple) -> tuple:
    """``(m1, surface, damping_per_mass)`` of every part at total ``mass`` [kg] and its state
    ``s[k]``: part k sees the mass less the loads of the parts before it (:class:`Parts`)."""
    out, taken = [], 0.0
    for part, sk in zip(parts, s, strict=True):
        seen = mass - taken
        out.append(part.moving(params, seen, sk))
        taken = taken + part.load(params, seen)
    return tuple(out)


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
    """Solve the coupled Newton–Euler system (module docstring) of the rigid vehicle and
    K ≥ 1 moving parts, batch last: one (6 + 3K)×(6 + 3K) solve per vehicle.

    **Arguments:** ``m1`` (K-tuple of (*batch)) the parts' moving masses, ``M`` (*batch)
    the rigid part's mass [kg]; ``J`` (3, *batch) diagonal inertia [kg m²]; ``surface``
    (K-tuple): each moving mass's surface at its ``s[k][0:2]`` (:func:`paraboloid`,
    :func:`sphere`); ``damping_per_mass`` (K-tuple of (2, *batch)) ``2 ζ ω`` [1/s]; ``s``
    (K-tuple of (4, *batch)) each part's state ``(ξx, ξy, ξ̇x, ξ̇y)``; ``omega`` (3, *batch)
    body rates [rad/s]; ``force_b`` (3, *batch) thrust and drag in the body frame [N];
    ``gravity_b`` (3, *batch) [m/s²]; ``omega_dot0`` (3, *batch) the rigid body's own ``ω̇``
    [rad/s²].

    **Returns:** ``(a_b, omega_dot, xi_ddot)``: (3, *batch) the rigid CG's acceleration in
    the body frame [m/s²], (3, *batch) [rad/s²], and a K-tuple of (2, *batch) [m/s²].
    """
    zero = jnp.zeros_like(M)
    one = jnp.ones_like(M)
    n_parts = len(m1)
    size = 6 + 3 * n_parts
    rows = [[zero] * size for _ in range(size)]
    rhs_t = force_b + M * gravity_b  # rigid translation, less Σ m_k d_k below
    rhs_r = J * omega_dot0  # rigid rotation, less Σ m_k r_k × d_k below
    rhs_parts = []
    for i in range(3):
        rows[n_parts * 3 + i][i] = M
        rows[n_parts * 3 + 3 + i][3 + i] = J[i]
    for k in range(n_parts):
        xi, xid = s[k][0:2], s[k][2:4]
        z, gx, gy, hxx, hxy, hyy = surface[k]
        r1 = jnp.stack([xi[0], xi[1], z])
        ex = jnp.stack([one, zero, gx])  # ∂r1/∂ξx
        ey = jnp.stack([zero, one, gy])  # ∂r1/∂ξy
        rdot = ex * xid[0] + ey * xid[1]
        n = jnp.stack([-gx, -gy, one])
        kappa = hxx * xid[0] ** 2 + 2.0 * hxy * xid[0] * xid[1] + hyy * xid[1] ** 2
        # tangential damping force per unit mass: E (EᵀE)⁻¹ (−C ξ̇), no work along n
        q = -damping_per_mass[k] * xid
        gxx, gxy, gyy = jnp.sum(ex * ex, 0), jnp.sum(ex * ey, 0), jnp.sum(ey * ey, 0)
        det = gxx * gyy - gxy * gxy
        cx, cy = (gyy * q[0] - gxy * q[1]) / det, (gxx * q[1] - gxy * q[0]) / det
        d1 = ex * cx + ey * cy  # d / m1
        rhs1 = gravity_b + d1 - _cross(omega, _cross(omega, r1)) - 2.0 * _cross(omega, rdot)
        rhs_parts.append(rhs1 - jnp.stack([zero, zero, kappa]))
        rhs_t = rhs_t - m1[k] * d1
        rhs_r = rhs_r - m1[k] * _cross(r1, d1)
        r1xn = _cross(r1, n)
        # rows 3k..3k+2: the part's mass; columns (a, ω̇, ..., ξ̈_k, ν_k, ...); [r1]× ω̇ = r1 × ω̇
        sk = [[zero, -r1[2], r1[1]], [r1[2], zero, -r1[0]], [-r1[1], r1[0], zero]]
        c = 6 + 3 * k
        for i in range(3):
            row = rows[3 * k + i]
            row[i] = one
            for j in range(3):
                row[3 + j] = -sk[i][j]
            row[c], row[c + 1], row[c + 2] = ex[i], ey[i], -n[i]
            rows[n_parts * 3 + i][c + 2] = m1[k] * n[i]  # the rigid part takes −N n
            rows[n_parts * 3 + 3 + i][c + 2] = m1[k] * r1xn[i]
    A = jnp.stack([jnp.stack(r) for r in rows])  # (size, size, *batch)
    b = jnp.concatenate([*rhs_parts, rhs_t, rhs_r])  # (size, *batch)
    nb = b.ndim - 1
    A_f = jnp.moveaxis(A, (0, 1), (nb, nb + 1))
    b_f = jnp.moveaxis(b, 0, nb)[..., None]
    u = jnp.moveaxis(jnp.linalg.solve(A_f, b_f)[..., 0], nb, 0)
    xi_dd = tuple(u[6 + 3 * k : 8 + 3 * k] for k in range(n_parts))
    return u[0:3], u[3:6], xi_dd


def with_moving_mass(
    params: UAVParams,
    part,
    deriv: Callable,
    frame_of: Callable,
    n: int,
    rates: slice,
) -> Callable:
    """The plant with payload parts that move (``part``: one part with ``moving(params,
    mass, s) -> (m1, surface, damping_per_mass)``, a :class:`~agriuav_jax.model.payload.Tank`'s
    slosh or a :class:`~agriuav_jax.model.payload.Slung` load, or :class:`Parts` of several):
    ``plant(x_ext, w, mass, wind) -> dx_ext`` for ``x_ext = [x; s_1; …; s_K]``, ``x`` the
    rigid state (n, *batch) of ``deriv`` (the simulator's ``state_derivative`` or its
    quaternion form) and ``s_k`` part k's state (4, *batch).

    ``frame_of(x) -> (R, omega)``: the body-to-inertial rotation (3, 3, *batch) and the body
    rates (3, *batch) of a rigid state; ``rates``: where ``ω̇`` sits in ``dx``.
    """

    parts = split_parts(part)
    k_states = len(PART_STATES)

    def plant(x_ext: Array, w: Array, mass: Array, wind: Array | None) -> Array:
        x = x_ext[:n]
        s = tuple(x_ext[n + k_states * k : n + k_states * (k + 1)] for k in range(len(parts)))
        dx = deriv(params, x, w, mass, wind)  # the rigid vehicle with all of its mass
        moving = each_moving(parts, params, mass, s)
        m1 = tuple(mv[0] for mv in moving)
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
            M=mass - sum(m1),
            J=jnp.stack([ixx * ones, iyy * ones, izz * ones]),
            surface=tuple(mv[1] for mv in moving),
            damping_per_mass=tuple(mv[2] for mv in moving),
            s=s,
            omega=omega,
            force_b=to_body(force),
            gravity_b=to_body(ge),
            omega_dot0=dx[rates],
        )
        v_dot = jnp.einsum("ij...,j...->i...", rot, a_b)
        dx = dx.at[3:6].set(v_dot).at[rates].set(omega_dot)
        moved = (jnp.concatenate([sk[2:4], a]) for sk, a in zip(s, xi_dd, strict=True))
        return jnp.concatenate([dx, *moved])

    return plant
