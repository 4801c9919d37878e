"""Estimation stage: what the controllers believe the state is.

``estimator.kind = "none"``: the latest available (delayed, noisy, held) GNSS fix for
position and velocity, the IMU for attitude and rates (:mod:`agriuav_jax.field.sensors`).

``estimator.kind = "kalman"``: per axis, a linear Kalman filter of ``x = (p, v)`` run at
the position-loop period ``Δ = P dt``, predicted with the accelerometer reading ``a``::

    x⁻ = F x + G a,   P⁻ = F P Fᵀ + σ_a² G Gᵀ,   F = [[1, Δ], [0, 1]],  G = [Δ²/2, Δ]

and corrected by each GNSS fix ``z = (p, v) + noise`` (``R = diag(σ_p², σ_v²)``) when it
reaches a position-loop update, ``n`` updates after it was taken. The filter keeps its
prior ``(x_c, P_c)`` at the capture time; since nothing else corrects it in between and the
prediction is linear, re-propagating the corrected capture-time estimate through the
buffered inputs is the same as (exactly)::

    K = P_c (P_c + R)⁻¹,   x ← x + Φ K (z − x_c),   P ← P − Φ K P_c Φᵀ,   Φ = Fⁿ

so no input buffer is needed. ``R`` is floored at (1e-4)² so a noise-free fix keeps the
gain finite.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ..field.conditions import Conditions, Schedule
from ..field.sensors import gnss_sigma

__all__ = ["KalmanState", "init_kalman", "kalman_predict", "kalman_capture", "kalman_correct"]

_R_FLOOR = 1e-8


class KalmanState(NamedTuple):
    """Per-axis filter state (batch last)."""

    x: Array  # shape=(2, 3, *batch), estimated position [m] and velocity [m/s]
    P: Array  # shape=(3, 3, *batch), covariance entries P11 [m²], P12 [m²/s], P22 [m²/s²]
    x_c: Array  # shape=(2, 3, *batch), prior at the capture of the fix in flight
    P_c: Array  # shape=(3, 3, *batch)


def _noise(cond: Conditions, dtype, ndim: int):
    """The fix's noise variances (R's diagonal), floored."""
    sp, sv = gnss_sigma(cond, dtype, ndim)
    return jnp.maximum(sp * sp, _R_FLOOR), jnp.maximum(sv * sv, _R_FLOOR)


def init_kalman(cond: Conditions, pos: Array, vel: Array) -> KalmanState:
    """Start at the initial state (3, *batch) each, with the GNSS noise as uncertainty."""
    r_p, r_v = _noise(cond, pos.dtype, pos.ndim - 1)
    x = jnp.stack([pos, vel])
    P = jnp.stack([r_p * jnp.ones_like(pos), jnp.zeros_like(pos), r_v * jnp.ones_like(pos)])
    return KalmanState(x=x, P=P, x_c=x, P_c=P)


def kalman_predict(cond: Conditions, s: KalmanState, acc: Array, period: float) -> KalmanState:
    """One prediction over ``period`` [s] with the acceleration ``acc`` (3, *batch) [m/s²]."""
    d = period
    p, v = s.x[0], s.x[1]
    x = jnp.stack([p + d * v + 0.5 * d * d * acc, v + d * acc])
    q = jnp.asarray(cond.imu.accel_noise, acc.dtype) ** 2
    p11, p12, p22 = s.P[0], s.P[1], s.P[2]
    P = jnp.stack(
        [
            p11 + 2.0 * d * p12 + d * d * p22 + q * d**4 / 4.0,
            p12 + d * p22 + q * d**3 / 2.0,
            p22 + q * d * d,
        ]
    )
    return s._replace(x=x, P=P)


def kalman_capture(s: KalmanState) -> KalmanState:
    """Remember the prior at the time a fix is taken."""
    return s._replace(x_c=s.x, P_c=s.P)


def kalman_correct(cond: Conditions, s: KalmanState, z: Array, lag: float) -> KalmanState:
    """Fuse the fix ``z`` (6, *batch) taken ``lag`` [s] ago (module docstring)."""
    r_p, r_v = _noise(cond, z.dtype, z.ndim - 1)
    p11, p12, p22 = s.P_c[0], s.P_c[1], s.P_c[2]
    s11, s12, s22 = p11 + r_p, p12, p22 + r_v
    inv = 1.0 / (s11 * s22 - s12 * s12)
    k11 = (p11 * s22 - p12 * s12) * inv
    k12 = (p12 * s11 - p11 * s12) * inv
    k21 = (p12 * s22 - p22 * s12) * inv
    k22 = (p22 * s11 - p12 * s12) * inv
    y_p, y_v = z[0:3] - s.x_c[0], z[3:6] - s.x_c[1]
    dp, dv = k11 * y_p + k12 * y_v, k21 * y_p + k22 * y_v
    x = jnp.stack([s.x[0] + dp + lag * dv, s.x[1] + dv])
    # M = K P_c (symmetric), then P -= Φ M Φᵀ with Φ = [[1, lag], [0, 1]]
    m11 = k11 * p11 + k12 * p12
    m12 = k11 * p12 + k12 * p22
    m22 = k21 * p12 + k22 * p22
    P = jnp.stack(
        [
            s.P[0] - (m11 + 2.0 * lag * m12 + lag * lag * m22),
            s.P[1] - (m12 + lag * m22),
            s.P[2] - m22,
        ]
    )
    return s._replace(x=x, P=P)


def kalman_update(
    cond: Conditions,
    sched: Schedule,
    s: KalmanState,
    acc: Array,
    pending: Array,
    k: Array,
    dt: float,
) -> KalmanState:
    """The filter's work at a position-loop update at step ``k``: predict, remember the
    prior when a fix is taken now, fuse the fix in flight when it arrives now."""
    s = kalman_predict(cond, s, acc, sched.position * dt)
    if sched.gnss == 1:
        s = kalman_capture(s)
        return kalman_correct(cond, s, pending, 0.0)
    s = jax.lax.cond(k % sched.gnss == 0, kalman_capture, lambda q: q, s)
    arrives = (k >= sched.release) & ((k - sched.release) % sched.gnss == 0)
    lag = sched.release * dt
    return jax.lax.cond(arrives, lambda q: kalman_correct(cond, q, pending, lag), lambda q: q, s)
