"""Sensing stage: GNSS fixes (rate, exact delay, noise) and the IMU (rates, attitude,
accelerometer), batch last like the rollout state.

- GNSS: a fix of the true position and velocity plus white noise (``gnss.position_noise``,
  ``velocity_noise``, 1σ per axis) is taken every ``Schedule.gnss`` steps and becomes
  available ``Schedule.delay`` steps later, exactly (the delay is shorter than the fix
  period, so one fix is in flight at a time). It is read at position-loop updates.
- IMU, at attitude-loop updates: body rates + ``imu.rate_noise``, Euler angles +
  ``imu.attitude_noise_deg``; the premises (Euler rates ``W(Θ) ω``) are computed from
  the measured values, as a flight controller would.
- Accelerometer, at position-loop updates: the mean inertial acceleration since the last
  update, ``(v_k − v_{k−P}) / (P dt)`` (a delta-velocity reading, gravity removed with
  the true attitude) + ``imu.accel_noise``.

Noise comes from the rollout's key (:mod:`agriuav_jax.field.noise`), one stream per sensor.
The IMU's noise is drawn per position period: at each position-loop update one draw of
``6 P/A`` normals (block ``k // P`` of the stream) for the period's ``P/A`` attitude updates,
which read their six in turn. One draw of 60 costs a third of ten draws of 6
(docs/performance.md, "Where a field step's time goes").
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ..model.dynamics import euler_rates
from . import noise
from .conditions import Conditions, Schedule

__all__ = [
    "SensorState",
    "init_sensors",
    "gnss_sigma",
    "gnss_fix",
    "accelerometer",
    "draw_imu_noise",
    "imu",
]


class SensorState(NamedTuple):
    """What the sensors carry between steps (batch last)."""

    pending: Array  # shape=(6, *batch), the fix in flight: position [m], velocity [m/s]
    fix: Array  # shape=(6, *batch), the latest available fix
    last_vel: Array  # shape=(3, *batch), true velocity at the last position update [m/s]
    #: shape=(6 P/A, *batch), the IMU's standard normals for this position period's
    #: attitude updates (:func:`draw_imu_noise`); ``None`` without noise
    imu: Array | None = None


def init_sensors(pos: Array, vel: Array, imu_draws: int = 0) -> SensorState:
    """At t = 0 the vehicle holds a perfect fix of its initial state (3, *batch) each;
    ``imu_draws``: the rows of the IMU's noise block (``6 P/A`` with noise, else 0)."""
    pv = jnp.concatenate([pos, vel])
    imu = jnp.zeros((imu_draws,) + pos.shape[1:], pos.dtype) if imu_draws else None
    return SensorState(pending=pv, fix=pv, last_vel=vel, imu=imu)


def gnss_sigma(cond: Conditions, dtype, ndim: int) -> tuple[Array, Array]:
    """The GNSS noise levels σ_p [m] and σ_v [m/s] as (3, 1, ...) columns that broadcast
    against (3, *batch) with ``ndim`` batch axes."""
    shape = (3,) + (1,) * ndim

    def col(values):
        return jnp.stack([jnp.asarray(v, dtype) for v in values]).reshape(shape)

    return col(cond.gnss.position_noise), col(cond.gnss.velocity_noise)


def gnss_fix(
    cond: Conditions, sched: Schedule, s: SensorState, pos, vel, keys, k
) -> tuple[Array, SensorState]:
    """Capture (every ``sched.gnss`` steps) and release (``sched.delay`` later) GNSS fixes;
    called at position-loop updates. **Returns:** ``(fix (6, *batch), state)``."""
    dtype = pos.dtype
    nb = pos.ndim - 1

    def capture(pending):
        pv = jnp.concatenate([pos, vel])
        if not cond.noise:
            return pv
        sigma = jnp.concatenate(gnss_sigma(cond, dtype, nb))
        return pv + sigma * noise.normals(keys, noise.GNSS, k, 6, dtype)

    phase = k % sched.gnss
    if sched.gnss == 1:
        pending = capture(s.pending)
    else:
        pending = jax.lax.cond(phase == 0, capture, lambda p: p, s.pending)
    fix = jnp.where(phase >= sched.delay, pending, s.fix)
    return fix, s._replace(pending=pending, fix=fix)


def accelerometer(
    cond: Conditions, sched: Schedule, s: SensorState, vel, keys, k, dt: float
) -> tuple[Array, SensorState]:
    """Mean acceleration (3, *batch) [m/s²] since the previous position update, with noise."""
    acc = (vel - s.last_vel) / (sched.position * dt)
    if cond.noise:
        acc = acc + jnp.asarray(cond.imu.accel_noise, vel.dtype) * noise.normals(
            keys, noise.ACCEL, k, 3, vel.dtype
        )
    return acc, s._replace(last_vel=vel)


def draw_imu_noise(sched: Schedule, s: SensorState, keys, k, dtype) -> SensorState:
    """At the position-loop update of step ``k``: the IMU's standard normals for the
    period's ``P/A`` attitude updates, (6 P/A, *batch), block ``k // P`` of its stream."""
    n = 6 * (sched.position // sched.attitude)
    return s._replace(imu=noise.normals(keys, noise.IMU, k // sched.position, n, dtype))


def imu(cond: Conditions, sched: Schedule, s, ang: Array, rates: Array, ang_rate: Array, k):
    """Measured Euler angles, body rates and premises ``W(Θ) ω`` (3, *batch) each at the
    attitude update of step ``k``, its noise the update's six rows of ``s.imu``.

    Without noise the true values pass through (``ang_rate`` as the rollout has it)."""
    if not cond.noise:
        return ang, rates, ang_rate
    dtype = ang.dtype
    row = 6 * ((k % sched.position) // sched.attitude)
    n = jax.lax.dynamic_slice_in_dim(s.imu, row, 6, 0)
    ang_m = ang + jnp.asarray(cond.imu.attitude_noise_deg, dtype) * (math.pi / 180.0) * n[0:3]
    rates_m = rates + jnp.asarray(cond.imu.rate_noise, dtype) * n[3:6]
    return ang_m, rates_m, euler_rates(ang_m, rates_m)
