"""Control allocation: the flight software's last stage, the wanted wrench ``(U1, τx, τy,
τz)`` [N, N m] to rotor commands, and what it gives up when the rotors cannot deliver it.

Three allocations (docs/controllers.md, "Control allocation"):

- ``clip`` (the paper's, SPEC §2): the inverse mixer, each ``ω²`` clipped to
  ``[0, ω_max²]`` (:func:`agriuav_jax.model.dynamics.allocate`). Whatever does not fit is lost
  on whichever rotor saturates, so a saturated yaw request costs roll, pitch and thrust.
- ``px4``: PX4's ``ControlAllocationSequentialDesaturation`` (v1.15, module
  ``control_allocator``), on the rotors' normalised thrusts ``u = ω² / ω_max² ∈ [0, 1]``.
  The request is mixed without yaw; the thrust is moved to bring the rotors back within
  their range (``MC_AIRMODE`` 0: only reduced; 1 and 2: raised too, "airmode"); then roll
  and pitch are given up as far as needed (airmode 0); yaw is added last and given up
  first, with PX4's 15 % headroom above full thrust (``MINIMUM_YAW_MARGIN``), and the thrust
  reduced once more. ``MC_AIRMODE`` 2 mixes yaw with roll and pitch and desaturates it in
  one pass after the thrust.
- ``wls``: the weighted least-squares allocation of the INDI of Smeur, Höppener and de
  Wagter (2017, *Prioritized control allocation for quadrotors subject to saturation*, IMAV
  2017; Paparazzi's ``wls_alloc``, the default allocation of its ``stabilization_indi``):

      min_u ‖W_u (u − u_p)‖² + γ² ‖W_v (B u − v)‖²   subject to 0 ≤ u ≤ 1,

  on the same normalised thrusts ``u``, with ``v`` the request as accelerations (the
  specific thrust ``U1 / m̂`` [m/s²] and the angular accelerations ``τ ⊘ J`` [rad/s²], the
  units of Paparazzi's control effectiveness) and ``B`` the mix in those units. Paparazzi's
  defaults: priorities ``W_v`` 100 on thrust, 1000 on roll and pitch, 1 on yaw (so yaw is
  given up first, then thrust, roll and pitch last), ``γ = 10⁵`` (its ``gamma_sq``),
  ``W_u = 1`` and the preferred ``u_p = 0``. Solved by its active-set method (Härkegård's):
  from mid-range with no bound active, at most ``imax = 10`` iterations (the INDI's call),
  each a least-squares solve on the free rotors. A request that fits is the inverse mix to
  ``(‖W_u‖ / γ ‖W_v B‖)²``, about 10⁻¹¹ relative here.

Each desaturation step moves ``u`` along one axis's column ``d`` of the mix by the gain
``k_min + k_max`` of the per-rotor gains that would bring each saturated rotor to its bound
(PX4's ``computeDesaturationGain``), then by half the gain that remains. The gains are
piecewise linear in the request, so the allocation is continuous in it and differentiable
away from the switching points.

Every allocation returns the same saturation flag: whether the request itself (the plain
inverse mix) asks a rotor for more than ``[0, ω_max²]``, i.e. whether the allocation had to
give something up. The metrics count it (``saturation_fraction``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..model.dynamics import allocate as clip_allocate
from ..model.dynamics import mixer_matrix
from ..model.params import UAVParams

__all__ = [
    "Allocation",
    "CLIP",
    "ALLOCATIONS",
    "sequential_desaturation",
    "wls_active_set",
    "wls_effectiveness",
    "make_allocator",
]

#: PX4's ``ControlAllocationSequentialDesaturation::MINIMUM_YAW_MARGIN``: yaw may use 15 %
#: of the rotors' range above full thrust before the thrust is reduced for it.
MINIMUM_YAW_MARGIN = 0.15

#: The allocations by name (``"allocation"`` in a gains file).
ALLOCATIONS = ("clip", "px4", "wls")

#: Paparazzi's INDI allocation (``stabilization_indi.c``, ``wls_alloc.c``): the priorities
#: ``W_v`` in this project's wrench order (thrust, roll, pitch, yaw; Paparazzi's is roll,
#: pitch, yaw, thrust), ``gamma_sq`` and the iteration limit of its call.
WLS_PRIORITIES = (100.0, 1000.0, 1000.0, 1.0)
WLS_GAMMA = 1.0e5
WLS_ITERATIONS = 10


@dataclasses.dataclass(frozen=True)
class Allocation:
    """Which allocation the flight software runs: ``kind`` one of :data:`ALLOCATIONS`;
    ``airmode`` PX4's ``MC_AIRMODE`` (0 off, 1 roll and pitch, 2 roll, pitch and yaw), read
    by ``px4`` only. Static (hashable): part of the compiled program."""

    kind: str = "clip"
    airmode: int = 0

    def __post_init__(self):
        if self.kind not in ALLOCATIONS:
            raise ValueError(f"allocation.kind must be one of {ALLOCATIONS}, got {self.kind!r}")
        if self.airmode not in (0, 1, 2):
            raise ValueError(
                f"allocation.airmode (MC_AIRMODE) must be 0, 1 or 2, got {self.airmode!r}"
            )


#: The paper's per-rotor clip (SPEC §2), every controller's default.
CLIP = Allocation()


def _gain(d: Array, u: Array, lo, hi) -> Array:
    """PX4's ``computeDesaturationGain``: ``k_min + k_max`` (*batch) of the gains
    ``(bound − u_i) / d_i`` that bring each rotor outside ``[lo, hi]`` to its bound (rotors
    the column does not move are skipped). ``d`` (4,) or (4, *batch), ``u`` (4, *batch)."""
    d = jnp.broadcast_to(d.reshape(d.shape + (1,) * (u.ndim - d.ndim)), u.shape)
    moves = jnp.abs(d) > np.finfo(np.float32).eps * jnp.max(jnp.abs(d), axis=0, keepdims=True)
    d_safe = jnp.where(moves, d, 1.0)
    k = jnp.where(u < lo, (lo - u) / d_safe, jnp.where(u > hi, (hi - u) / d_safe, 0.0))
    k = jnp.where(moves, k, 0.0)
    return jnp.minimum(jnp.min(k, axis=0), 0.0) + jnp.maximum(jnp.max(k, axis=0), 0.0)


def _desaturate(u: Array, d: Array, lo=0.0, hi=1.0, reduce_only: bool = False) -> Array:
    """PX4's ``desaturateActuators``: ``u`` moved along ``d`` by the desaturation gain, then
    by half the gain that remains. ``reduce_only`` (PX4's ``increase_only`` for its
    downward thrust axis): nothing happens when the first move would raise the sum of ``u``
    (the thrust along ``d``)."""
    col = d.reshape(d.shape + (1,) * (u.ndim - d.ndim))
    k = _gain(d, u, lo, hi)
    if reduce_only:
        k = jnp.where(k * jnp.sum(d) > 0.0, 0.0, k)
    u = u + k[None] * col
    k2 = 0.5 * _gain(d, u, lo, hi)
    if reduce_only:
        k2 = jnp.where(k == 0.0, 0.0, k2)
    return u + k2[None] * col


def sequential_desaturation(mix: Array, control: Array, airmode: int = 0) -> Array:
    """PX4's sequential desaturation (module docstring): rotor setpoints ``u`` (4, *batch)
    in ``[0, 1]`` for the request ``control`` (4, *batch), ``(thrust, roll, pitch, yaw)``,
    through ``mix`` (n_rotors, 4) (``u = mix @ control`` when nothing saturates; its columns
    are the desaturation directions). ``airmode`` is ``MC_AIRMODE``."""
    mix = jnp.asarray(mix, control.dtype)
    part = [
        mix[:, j].reshape((-1,) + (1,) * (control.ndim - 1)) * control[j][None] for j in range(4)
    ]
    d_t, d_r, d_p, d_y = (mix[:, j] for j in range(4))
    if airmode == 2:
        u = part[0] + part[1] + part[2] + part[3]
        u = _desaturate(u, d_t)
        u = _desaturate(u, d_y)
    else:
        u = part[0] + part[1] + part[2]
        u = _desaturate(u, d_t, reduce_only=airmode == 0)
        if airmode == 0:
            u = _desaturate(u, d_r)
            u = _desaturate(u, d_p)
        # yaw last: given up first, with PX4's headroom above full thrust, then less thrust
        u = u + part[3]
        u = _desaturate(u, d_y, hi=1.0 + MINIMUM_YAW_MARGIN)
        u = _desaturate(u, d_t, reduce_only=True)
    return jnp.clip(u, 0.0, 1.0)


def _householder_lstsq(a: Array, y: Array) -> Array:
    """``argmin ‖a x − y‖`` for small tall ``a`` (m, n, *batch) of full column rank and
    ``y`` (m, *batch), batch last: Householder QR written out (n reflections, then back
    substitution) as elementwise operations over the batch, where a LAPACK call per
    vehicle and step would cost tens of times the rest of a rollout's step. Rows of very
    different scale (``γ W_v B`` above ``W_u``) come first, the order in which Householder
    QR is accurate. **Returns:** ``x`` (n, *batch)."""
    m, n = a.shape[:2]
    rows = jnp.arange(m).reshape((m,) + (1,) * (a.ndim - 2))
    for k in range(n):
        x = jnp.where(rows >= k, a[:, k], 0.0)  # (m, *batch)
        norm = jnp.sqrt(jnp.sum(x * x, axis=0))
        alpha = jnp.where(x[k] >= 0.0, -norm, norm)
        v = x.at[k].add(-alpha)
        scale = 2.0 / jnp.sum(v * v, axis=0)
        a = a - v[:, None] * (scale[None] * jnp.sum(v[:, None] * a, axis=0))[None]
        y = y - v * (scale * jnp.sum(v * y, axis=0))[None]
    x = [None] * n
    for k in reversed(range(n)):
        acc = y[k] - sum(a[k, j] * x[j] for j in range(k + 1, n))
        x[k] = acc / a[k, k]
    return jnp.stack(x)


def wls_active_set(
    B: Array,
    v: Array,
    u_min: Array,
    u_max: Array,
    w_v: Array,
    w_u: Array,
    u_pref: Array,
    gamma: float = WLS_GAMMA,
    iterations: int = WLS_ITERATIONS,
) -> tuple[Array, Array]:
    """The bounded weighted least-squares allocation (module docstring),
    ``min ‖W_u (u − u_pref)‖² + γ² ‖W_v (B u − v)‖²`` over ``u_min ≤ u ≤ u_max``, by the
    active-set method of Paparazzi's ``wls_alloc`` (Härkegård 2002): start at mid-range with
    no bound active; each iteration solves the least-squares problem on the free controls
    (Householder QR of the stacked ``[γ W_v B; W_u]``, :func:`_householder_lstsq`); a
    solution outside the bounds is walked back to the first bound it meets, which becomes
    active; a solution within them frees the active bounds whose multipliers say the cost
    falls off them, or ends the search. ``B`` (n_v, n_u) and ``w_v`` (n_v,), ``w_u``
    (n_u,) shared; ``v`` (n_v, *batch), ``u_min``, ``u_max``, ``u_pref`` (n_u,) or
    (n_u, *batch). A fixed number of ``iterations`` (a search that has converged holds; one
    that has not returns its last feasible point, as Paparazzi's does), so it compiles to
    one loop and is differentiable where the active set does not change. The first
    iteration, with no bound active, is one constant matrix (the stacked matrix's
    pseudo-inverse); the later ones run only while some request of the batch has not
    converged, so a batch that saturates nothing costs one matrix product.

    **Returns:** ``(u (n_u, *batch), iterations used (*batch))``, ``iterations + 1`` where
    it did not converge."""
    n_u = B.shape[1]
    batch = v.shape[1:]
    tail = (1,) * len(batch)
    dtype = v.dtype

    def col(x):  # (k,) or (k, *batch) -> (k, *batch)
        x = jnp.asarray(x, dtype)
        return jnp.broadcast_to(
            x.reshape(x.shape + (1,) * (1 + len(batch) - x.ndim)), x.shape[:1] + batch
        )

    u_min, u_max, u_pref = col(u_min), col(u_max), col(u_pref)
    A = jnp.concatenate([gamma * w_v[:, None] * B, jnp.diag(w_u)]).astype(dtype)  # (m, n_u)
    b = jnp.concatenate([gamma * col(w_v) * v, col(w_u) * u_pref])  # (m, *batch)
    n_v = B.shape[0]
    A_b = A.reshape(A.shape + tail)
    # a multiplier below −tol frees its bound (Paparazzi: FLT_EPSILON, absolute; here scaled
    # to the problem, so that float32 and float64 both mean "negative beyond rounding")
    tol = 100 * jnp.finfo(dtype).eps * jnp.max(jnp.abs(A)) * (jnp.max(jnp.abs(b), axis=0) + 1.0)

    def residual(u):
        return b - jnp.einsum("ij,j...->i...", A, u)

    # with no bound active (the first iteration) the solve is one constant matrix
    m = A.shape[0]
    pinv = _householder_lstsq(
        jnp.broadcast_to(A[..., None], A.shape + (m,)), jnp.eye(m, dtype=dtype)
    )

    def step(carry, first: bool):
        u, active, done, used = carry
        free = active == 0  # (n_u, *batch)
        if first:  # every control free: the unconstrained optimum
            p = jnp.einsum("ij,j...->i...", pinv, b) - u
        else:  # the active ones held: their columns keep only their W_u row, whose
            # right-hand side is zeroed, so their step is 0 and the matrix keeps full rank
            keep = jnp.concatenate(
                [
                    jnp.broadcast_to(free[None], (n_v,) + free.shape),
                    jnp.ones((n_u,) + free.shape, bool),
                ]
            )
            r = residual(u)
            rhs = jnp.concatenate([r[:n_v], r[n_v:] * free])
            p = jnp.where(free, _householder_lstsq(A_b * keep, rhs), 0.0)
        u_opt = u + p
        outside = free & ((u_opt > u_max) | (u_opt < u_min))
        # within the bounds: the multipliers of the active bounds
        lam = active * jnp.einsum("ij,i...->j...", A, residual(u_opt))
        release = (active != 0) & (lam < -tol[None])
        # outside: the largest step along p that keeps every free control within its bounds
        p_safe = jnp.where(p == 0.0, 1.0, p)
        room = jnp.where(p < 0.0, (u_min - u) / p_safe, (u_max - u) / p_safe)
        room = jnp.where(free & (p != 0.0) & (room >= 0.0), room, 1.0)
        hit = jnp.argmin(room, axis=0)  # (*batch)
        alpha = jnp.minimum(jnp.min(room, axis=0), 1.0)
        walked = jnp.clip(u + alpha[None] * p, u_min, u_max)
        first_hit = jnp.arange(n_u).reshape((n_u,) + tail) == hit[None]
        bound = jnp.where(first_hit, jnp.where(p > 0.0, 1, -1), active)
        stepping = jnp.any(outside, axis=0)
        new_u = jnp.where(stepping[None], walked, u_opt)
        new_active = jnp.where(stepping[None], bound, jnp.where(release, 0, active))
        converged = ~stepping & ~jnp.any(release, axis=0)
        return (
            jnp.where(done[None], u, new_u),
            jnp.where(done[None], active, new_active),
            done | converged,
            used + (~done).astype(used.dtype),
        )

    def later(_, carry):  # skipped at run time once every request of the batch converged
        return jax.lax.cond(jnp.all(carry[2]), lambda c: c, lambda c: step(c, False), carry)

    start = (
        0.5 * (u_min + u_max),
        jnp.zeros((n_u,) + batch, jnp.int32),
        jnp.zeros(batch, bool),
        jnp.zeros(batch, jnp.int32),
    )
    carry = step(start, True)
    u, _, done, used = jax.lax.fori_loop(1, iterations, later, carry)
    return u, jnp.where(done, used, iterations + 1)


def wls_effectiveness(params: UAVParams, dtype=float) -> tuple[Array, Array]:
    """``(B (4, 4), scale (4,))`` of ``wls`` for the airframe ``params``: ``B`` maps the
    normalised rotor thrusts ``u = ω² / ω_max²`` to the specific thrust [m/s²] and the
    angular accelerations [rad/s²], ``scale`` the wrench (N, N m) to those units
    (``1 / m̂`` and ``1 ⊘ J``)."""
    inv = [1.0 / params.m_hat, 1.0 / params.Ixx, 1.0 / params.Iyy, 1.0 / params.Izz]
    scale = jnp.stack([jnp.asarray(x, dtype) for x in inv])
    B = scale[:, None] * (mixer_matrix(params) * params.omega_max**2).astype(dtype)
    return B, scale


def _wls(params: UAVParams, wrench: Array) -> Array:
    """``wls`` on a batch: normalised rotor thrusts (4, *batch) for ``wrench`` (4, *batch)."""
    B, scale = wls_effectiveness(params, wrench.dtype)
    ones = jnp.ones(4, wrench.dtype)
    w_v = jnp.asarray(WLS_PRIORITIES, wrench.dtype)
    v = scale.reshape((4,) + (1,) * (wrench.ndim - 1)) * wrench
    return wls_active_set(B, v, 0.0 * ones, ones, w_v, ones, 0.0 * ones)[0]


def make_allocator(allocation: Allocation, params: UAVParams) -> Callable:
    """``allocate(wrench (4, *batch) [N, N m], mix_inv) -> (speeds (4, *batch) [rad/s],
    saturated (*batch) bool)`` for the airframe ``params``; ``mix_inv`` (4, 4) is
    :func:`agriuav_jax.model.dynamics.mixer_inverse` (precomputed by the caller). ``clip`` is
    :func:`agriuav_jax.model.dynamics.allocate` itself (the paper's rollouts bit for bit)."""
    if allocation.kind == "clip":
        return lambda wrench, mix_inv: clip_allocate(params, wrench, mix_inv)
    w2_max = params.omega_max**2

    def allocate(wrench, mix_inv):
        mix = mix_inv / w2_max  # wrench -> normalised rotor thrust u = ω² / ω_max²
        raw = jnp.stack([sum(mix[i, k] * wrench[k] for k in range(4)) for i in range(4)])
        saturated = jnp.any((raw < 0.0) | (raw > 1.0), axis=0)
        if allocation.kind == "px4":
            u = sequential_desaturation(mix, wrench, allocation.airmode)
        else:
            u = _wls(params, wrench)
        # sqrt has an infinite slope at 0 (as the clip's: the floor keeps gradients finite)
        return jnp.sqrt(jnp.maximum(u, 1e-12) * w2_max), saturated

    return allocate
