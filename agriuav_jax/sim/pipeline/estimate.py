"""Stage ``estimate``: the position and velocity the flight software believes, from what the
sensors measured (:mod:`agriuav_jax.flight.state_estimator`: the latest fix as it is, or a
Kalman filter predicted with the accelerometer and corrected by the delayed fixes).

With ``estimator.kind = "none"`` the stage is the identity on the measurement.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from ...field.conditions import Conditions, Schedule
from ...flight import state_estimator
from .sense import Measurement

__all__ = ["Estimator", "make_estimator"]


class Estimator(NamedTuple):
    """``init(pos, vel) -> state`` (a
    :class:`~agriuav_jax.flight.state_estimator.KalmanState` or ``None``);
    ``update(state, meas: Measurement, k) -> ((pos, vel) (3, *batch) each, state)`` at a
    position-loop update of step ``k``."""

    init: Callable
    update: Callable


def make_estimator(cond: Conditions, sched: Schedule, dt: float) -> Estimator:
    """The estimator of ``cond`` with the step counts ``sched`` at step ``dt`` [s]."""
    if cond.estimator.kind != "kalman":
        return Estimator(
            init=lambda pos, vel: None, update=lambda s, meas, k: ((meas.pos, meas.vel), s)
        )

    def update(s, meas: Measurement, k):
        s = state_estimator.kalman_update(cond, sched, s, meas.accel, meas.pending, k, dt)
        return (s.x[0], s.x[1]), s

    return Estimator(
        init=lambda pos, vel: state_estimator.init_kalman(cond, pos, vel), update=update
    )
