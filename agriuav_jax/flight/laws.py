"""Controllers (SPEC §6): the PID position loop and the robust T-S fuzzy PDC attitude loop.

- Position loop, paper eq. 32–34 in the corrected form of SPEC §6: ``a_cmd = a_ref + K_pid xi``
  with ``xi = [e_x, ė_x, e_y, ė_y, e_z, ė_z, ∫e_x, ∫e_y, ∫e_z]`` (9,), then the thrust
  ``U1`` and the roll/pitch references from ``a_cmd``.
- Attitude loop, paper eq. 26–31: error state
  ``X_E = [e_phi, ė_phi, e_theta, ė_theta, e_psi, ė_psi, q1, q2, q3]`` (9,), premises
  ``P = Theta_dot`` (3,), memberships of the 8 rules in Table 1's order, and
  ``(U2, U3, U4) = sum_i h_i K_i X_E`` (eq. 31, plus sign per SPEC §9.5).

Both are pure functions; the gains are a pytree (:class:`Gains`) so ``jax.grad`` with
respect to the gains works. Like :mod:`agriuav_jax.model.dynamics`, they take components on the
leading axis and any trailing batch shape (``pos`` (3, *batch) ...); batched gains carry the
batch last too (``K_pid`` (3, 9, *batch), ``K_ts`` (8, 3, 9, *batch)). Settings that change
the program (bounds, limits) live in the hashable, static :class:`ControllerConfig`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ..model import _math
from ..model.dynamics import euler_rates
from ..model.params import UAVParams
from ._fields import allocation_field

__all__ = [
    "Setpoint",
    "hover_setpoint",
    "integrate_position",
    "integrate_attitude",
    "weight_integral",
    "Gains",
    "ControllerConfig",
    "ControllerState",
    "NUM_RULES",
    "rule_vertices",
    "memberships",
    "position_control",
    "attitude_control",
    "pid_gain_matrix",
]

#: Number of T-S rules: 2 sets (Min, Max) for each of the 3 premises (paper Table 1).
NUM_RULES = 8


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Gains:
    """Controller gains, SI units.

    - ``K_pid``: (3, 9) position-loop gain of eq. 34 [1/s², 1/s, 1/s³ on the e, ė, ∫e columns];
      stabilising gains have negative entries (``a = a_ref - k_p e - k_d ė - k_i ∫e``).
    - ``K_ts``: (8, 3, 9) attitude PDC gains of eq. 31, rule order of Table 1
      [N m/rad, N m s/rad, N m/(rad s)].
    - ``allocation``: ``None`` (the paper's per-rotor clip) or the allocation a gains file
      names instead (every controller's parameters end with this static field,
      :func:`~agriuav_jax.flight._fields.allocation_field`).
    """

    K_pid: Array
    K_ts: Array
    allocation: str | None = allocation_field()


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Static controller settings (changing one recompiles).

    - ``premise_min, premise_max``: premise box ``[alpha_min, alpha_max]`` of eq. 27 [rad/s].
    - ``tilt_max``: limit on the roll and pitch references [rad] (default 35°).
    - ``min_vertical_accel``: floor on ``a_z + g`` [m/s²] so the thrust stays upward.
    - ``pos_integral_limit``: clamp on each ``∫e`` of the position loop [m s] (anti-windup).
    - ``att_integral_limit``: clamp on each attitude integral ``q_j`` [rad s].
    """

    premise_min: float = -2.0
    premise_max: float = 2.0
    tilt_max: float = math.radians(35.0)
    min_vertical_accel: float = 0.2 * 9.81
    pos_integral_limit: float = 20.0
    att_integral_limit: float = 0.5

    def __post_init__(self):
        if not self.premise_max > self.premise_min:
            raise ValueError(
                f"ControllerConfig: premise_max ({self.premise_max}) must exceed premise_min"
                f" ({self.premise_min}) [rad/s]"
            )
        if not 0.0 < self.tilt_max < math.pi / 2:
            raise ValueError(
                f"ControllerConfig.tilt_max must lie in (0, pi/2) rad, got {self.tilt_max}"
            )
        for name in ("min_vertical_accel", "pos_integral_limit", "att_integral_limit"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"ControllerConfig.{name} must be > 0, got {getattr(self, name)}")


class ControllerState(NamedTuple):
    """Internal controller state carried between steps."""

    pos_integral: Array  # shape=(3,), ∫(p - p_ref) dt [m s], clamped
    att_integral: Array  # shape=(3,), q = ∫(Theta - Theta_ref) dt [rad s], clamped


def pid_gain_matrix(kp, kd, ki) -> Array:
    """Eq. 34's (3, 9) ``K_pid`` from per-axis gains (each a scalar or (3,)), positive values.

    Returns the matrix with ``-k_p, -k_d`` on each axis's (e, ė) columns and ``-k_i`` on its
    integral column, zeros elsewhere.
    """
    kp, kd, ki = (jnp.broadcast_to(jnp.asarray(k, dtype=float), (3,)) for k in (kp, kd, ki))
    k = jnp.zeros((3, 9))
    for j in range(3):
        k = k.at[j, 2 * j].set(-kp[j]).at[j, 2 * j + 1].set(-kd[j]).at[j, 6 + j].set(-ki[j])
    return k


def rule_vertices(cfg: ControllerConfig = ControllerConfig()) -> list[tuple[float, float, float]]:
    """Premise values ``(phi_dot, theta_dot, psi_dot)`` [rad/s] at each rule's vertex.

    Table 1's order: h1 = (Min, Min, Min), h2 = (Min, Min, Max), ..., h8 = (Max, Max, Max),
    phi_dot the most significant.
    """
    lo, hi = cfg.premise_min, cfg.premise_max
    return [tuple(hi if (i >> (2 - j)) & 1 else lo for j in range(3)) for i in range(NUM_RULES)]


def memberships(premise: Array, cfg: ControllerConfig = ControllerConfig()) -> Array:
    """Rule memberships ``h`` (8, *batch), eq. 27–28, for ``P = Theta_dot`` (3, *batch) [rad/s].

    ``w1_j = (P_j - alpha_min)/(alpha_max - alpha_min)`` (the "Max" weight), ``w0_j = 1 - w1_j``,
    with P clipped to the box; ``h_i = prod_j w_{i_j}^j`` in Table 1's order, so
    ``h >= 0`` and ``sum(h) = 1``.
    """
    lo, hi = cfg.premise_min, cfg.premise_max
    w1 = (jnp.clip(premise, lo, hi) - lo) / (hi - lo)
    w0 = 1.0 - w1
    # outer products with phi_dot as the most significant index reproduce Table 1's order
    h = (
        jnp.stack([w0[0], w1[0]])[:, None, None]
        * jnp.stack([w0[1], w1[1]])[None, :, None]
        * jnp.stack([w0[2], w1[2]])[None, None, :]
    )
    return h.reshape((NUM_RULES,) + h.shape[3:])


def _gain_times(k: Array, x: Array, gain_ndim: int) -> Array:
    """``K x`` contracting K's last gain axis with x's leading axis; K may carry batch axes."""
    if k.ndim == gain_ndim:  # shared gains: one matmul for the whole batch
        return jnp.matmul(k, x)
    # per-rollout gains (..., n, *batch): unrolled over n so every term is an element-wise
    # product of batch-last arrays (a reduction over a middle axis vectorises poorly on CPUs)
    lead = (slice(None),) * (gain_ndim - 1)
    pad = (None,) * (gain_ndim - 1)
    return sum(k[lead + (j,)] * x[j][pad] for j in range(x.shape[0]))


def position_control(
    params: UAVParams,
    cfg: ControllerConfig,
    K_pid: Array,
    pos: Array,
    vel: Array,
    reference: tuple[Array, Array, Array],
    integral: Array,
    mass: Array | None = None,
) -> tuple[Array, Array]:
    """PID position loop (eq. 32–34, corrected per SPEC §6 and §9.6–9.7).

    **Arguments:** ``pos, vel`` (3, *batch) [m, m/s]; ``reference`` = ``(p_ref, v_ref, a_ref)``
    each (3, *batch) or broadcastable to it; ``integral`` (3, *batch) ``∫e`` [m s]; ``K_pid``
    (3, 9) or (3, 9, *batch).

    ``mass`` (*batch) [kg]: the mass the thrust is computed for, default the nominal
    ``m_hat`` (the paper: the true mass is the unknown disturbance); an online estimate
    (:mod:`agriuav_jax.flight.mass_estimator`) goes here.

    **Returns:** ``(U1 (*batch) [N], euler_ref (3, *batch) [rad])`` with ``psi_ref = 0``.
    """
    m = params.m_hat if mass is None else mass
    p_ref, v_ref, a_ref = reference
    e, ed = pos - p_ref, vel - v_ref
    xi = jnp.stack([e[0], ed[0], e[1], ed[1], e[2], ed[2], integral[0], integral[1], integral[2]])
    a = a_ref + _gain_times(K_pid, xi, 2)  # eq. 34
    ax, ay = a[0], a[1]
    az_g = jnp.maximum(a[2] + params.g, cfg.min_vertical_accel)  # a_z + g kept positive
    psi_ref = jnp.zeros_like(ax)
    c, s = jnp.cos(psi_ref), jnp.sin(psi_ref)
    u1 = m * jnp.sqrt(ax * ax + ay * ay + az_g * az_g)
    sin_phi = m * (ax * s - ay * c) / u1
    sin_lim = math.sin(cfg.tilt_max)
    phi_ref = _math.asin(jnp.clip(sin_phi, -sin_lim, sin_lim))
    theta_ref = jnp.clip(_math.atan2(ax * c + ay * s, az_g), -cfg.tilt_max, cfg.tilt_max)
    return u1, jnp.stack([phi_ref, theta_ref, psi_ref])


def _wrap_angle(a: Array) -> Array:
    """Wrap to [-pi, pi) without trigonometric calls."""
    return a - (2.0 * math.pi) * jnp.floor((a + math.pi) / (2.0 * math.pi))


def attitude_control(
    cfg: ControllerConfig,
    K_ts: Array,
    euler: Array,
    body_rates: Array,
    euler_ref: Array,
    att_integral: Array,
    euler_rate: Array | None = None,
) -> tuple[Array, Array, Array]:
    """T-S fuzzy PDC attitude loop (eq. 26–31).

    **Arguments:** ``euler`` (3, *batch) [rad]; ``body_rates`` (3, *batch) [rad/s];
    ``euler_ref`` (3, *batch) [rad]; ``att_integral`` (3, *batch) q [rad s]; ``K_ts`` (8, 3, 9)
    or (8, 3, 9, *batch); ``euler_rate`` (3, *batch) [rad/s]: ``W(Theta) omega`` when the
    caller has it already (the quaternion rollout), else computed here.

    **Returns:** ``(torque (3, *batch) [N m], error (3, *batch) e = Theta - Theta_ref [rad],
    out_of_box (*batch) bool)``; ``out_of_box`` is True when a premise left the box of eq. 27.
    The reference rate ``Theta_ref_dot`` is taken as 0 (SPEC §6 leaves it open; see
    ``docs/decisions.md``).
    """
    if euler_rate is None:
        euler_rate = euler_rates(euler, body_rates)  # premises P = Theta_dot
    err = (euler - euler_ref).at[2].set(_wrap_angle(euler[2] - euler_ref[2]))
    x_e = jnp.stack(
        [
            err[0],
            euler_rate[0],
            err[1],
            euler_rate[1],
            err[2],
            euler_rate[2],
            att_integral[0],
            att_integral[1],
            att_integral[2],
        ]
    )
    h = memberships(euler_rate, cfg)
    per_rule = _gain_times(K_ts, x_e, 3)  # (8, 3, *batch): K_i X_E
    torque = jnp.sum(h[:, None] * per_rule, axis=0)  # eq. 31: sum_i h_i K_i X_E
    out_of_box = jnp.any((euler_rate < cfg.premise_min) | (euler_rate > cfg.premise_max), axis=0)
    return torque, err, out_of_box


# The paper's loops as a controller's stages (shared by every controller that builds on
# the paper's position loop or its integrators: paper, paper-adaptive, lqr, se3).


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


def hover_setpoint(gains, uav: UAVParams, mass, batch_shape, dtype) -> Setpoint:
    """The hover setpoint with ``mass`` [kg]: thrust ``m g``, level."""
    return Setpoint(
        thrust=jnp.full(batch_shape, mass * uav.g, dtype),
        attitude=jnp.zeros((3,) + tuple(batch_shape), dtype),
    )
