"""Stage ``sense``: the true state the vehicle's sensors see at a step, and what they
measure of it (:mod:`agriuav_jax.field.sensors`: GNSS fixes with their rate, delay and
noise, the accelerometer, the IMU).

Under conditions without sensing (the paper's) the stage is the identity: the flight
software reads the true state.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from jax import Array

from ...field import sensors
from ...field.conditions import Conditions, Schedule
from ...model.dynamics import StateLayout
from ...model.params import UAVParams

__all__ = ["Truth", "Measurement", "Sensors", "make_observer", "make_sensors"]


class Truth(NamedTuple):
    """The vehicle's true state at a step's start, each (3, *batch) but ``tilt_cos``."""

    ref: tuple  # (p_ref, v_ref, a_ref) [m, m/s, m/s²], what the mission asks for now
    pos: Array  # [m]
    vel: Array  # [m/s]
    ang: Array  # Euler angles Θ [rad]
    ang_rate: Array  # Euler rates W(Θ) ω [rad/s], the T-S premises
    rates: Array  # body rates ω [rad/s]
    tilt_cos: Array  # shape=(*batch), cos φ cos θ
    accel: Array | None  # the true acceleration [m/s²], for a controller that reads one


class Measurement(NamedTuple):
    """What the sensors give at a position-loop update (batch last)."""

    pos: Array  # (3, *batch) the latest available fix's position (or the true one) [m]
    vel: Array  # (3, *batch) its velocity [m/s]
    accel: Array | None  # (3, *batch) the accelerometer's reading (or the true one) [m/s²]
    pending: Array | None  # (6, *batch) the fix in flight (the Kalman filter's), or None


class Sensors(NamedTuple):
    """``init(pos, vel) -> state`` (a :class:`~agriuav_jax.field.sensors.SensorState` or
    ``None``); ``position(state, truth, k) -> (Measurement, state)`` at a position-loop
    update of step ``k``; ``attitude(state, truth, k) -> (ang, rates, ang_rate)`` (3,
    *batch) each, the IMU at an attitude-loop update (after the position update of its
    step, when there is one)."""

    init: Callable
    position: Callable
    attitude: Callable


def make_observer(params: UAVParams, layout: StateLayout, needs_accel: bool) -> Callable:
    """``observe(state, ref, speeds, mass, wind) -> Truth``: the true state of the internal
    ``state`` (``layout``'s coordinates), the mission's ``ref``, and, for a controller that
    reads one (``needs_accel``), the rigid body's true acceleration at the rotor ``speeds``
    acting now (4, *batch) [rad/s], ``mass`` [kg] and ``wind`` (an ideal accelerometer)."""

    def observe(state, ref, speeds, mass, wind) -> Truth:
        ang, ang_rate, tilt_cos, rates = layout.attitude(state)
        accel = None
        if needs_accel:
            accel = layout.deriv(params, state, speeds, mass, wind)[3:6]
        return Truth(ref, state[0:3], state[3:6], ang, ang_rate, rates, tilt_cos, accel)

    return observe


def make_sensors(
    cond: Conditions, sched: Schedule, dt: float, keys: Array, accelerometer: bool
) -> Sensors:
    """The sensors of ``cond`` with the step counts ``sched`` at step ``dt`` [s], their
    noise from the rollouts' ``keys`` (*batch); ``accelerometer``: whether anything reads
    one (the Kalman filter or the controller)."""

    def attitude(s, truth: Truth, k):
        return sensors.imu(cond, sched, s, truth.ang, truth.rates, truth.ang_rate, k)

    if not cond.sensing:
        return Sensors(
            init=lambda pos, vel: None,
            position=lambda s, truth, k: (Measurement(truth.pos, truth.vel, truth.accel, None), s),
            attitude=attitude,
        )
    imu_draws = 6 * (sched.position // sched.attitude) if cond.noise else 0

    def position(s, truth: Truth, k):
        fix, s = sensors.gnss_fix(cond, sched, s, truth.pos, truth.vel, keys, k)
        acc = None
        if accelerometer:
            acc, s = sensors.accelerometer(cond, sched, s, truth.vel, keys, k, dt)
        if cond.noise:
            s = sensors.draw_imu_noise(sched, s, keys, k, truth.pos.dtype)
        return Measurement(fix[0:3], fix[3:6], acc, s.pending), s

    def init(pos, vel):
        return sensors.init_sensors(pos, vel, imu_draws)

    return Sensors(init=init, position=position, attitude=attitude)
