"""Stage ``control``: the flight software at its loop rates (SPEC §6; docs/controllers.md).

At a position-loop update: sense (GNSS, accelerometer) → estimate → guide (the mission's
reference as the flight software flies it) → the controller's position loop, whose
setpoint is held until the next one. At an attitude-loop update: the IMU → the
controller's attitude loop → allocate, whose rotor commands are held (ZOH) until the next
one (and the guidance sees them). The controller is any registered
:class:`~agriuav_jax.flight.Controller`, called through its interface: this stage never
branches on which one runs.

The rates are the conditions' ``[rates]`` (:func:`~agriuav_jax.field.conditions.schedule`)
or, under ideal conditions, ``SimConfig.control_every`` for both loops; at one update per
step (the paper's setting) nothing is held and both loops run on every step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ...field.conditions import Schedule
from ...flight import AttitudeInput, Controller, PositionInput
from ...model.params import UAVParams
from .estimate import Estimator
from .guide import Guidance, make_guidance
from .sense import Sensors, Truth

__all__ = ["FlightSoftware", "make_flight_software"]


class FlightSoftware(NamedTuple):
    """``init(x0, batch_shape, dtype) -> {"hold", "sens", "est", "guide"}``, the flight
    software's carry at t = 0 (hovering at m̂) besides the controller's state: the held
    setpoint and saturation (``None`` when nothing is held), the sensors', the estimator's
    and the guidance's states (``None`` when off); and ``step(ctrl, speeds, sw, truth, k)
    -> (speeds, saturated, setpoint, ctrl, sw)``: the rotor commands (4, *batch) [rad/s]
    and their saturation (*batch) over step ``k``, the setpoint they answer and the new
    states. ``ctrl`` and ``speeds`` are the controller's state and the commands held
    from the step before;
    ``sw`` is the rollout's carry of that part, a NamedTuple with (at least) the fields
    ``hold``, ``sens``, ``est`` and ``guide``."""

    init: Callable
    step: Callable


def make_flight_software(
    fsw: Controller,
    gains,
    params: UAVParams,
    ccfg,
    sched: Schedule,
    dt: float,
    sense: Sensors,
    estimate: Estimator,
    allocate: Callable,
    guide: Guidance | None = None,
) -> FlightSoftware:
    """The flight software of controller ``fsw`` with parameters ``gains`` (prepared,
    batch last) on airframe ``params`` (``ccfg``: its static
    :class:`~agriuav_jax.flight.laws.ControllerConfig`), its loops every ``sched.position``
    and ``sched.attitude`` steps of ``dt`` [s], reading the stages ``sense``, ``estimate``
    and ``guide`` (default none: the reference as it is) and commanding through
    ``allocate``."""
    guide = make_guidance(None, params) if guide is None else guide
    P, A = sched.position, sched.attitude
    dt_pos, dt_att = dt * P, dt * A
    held = A > 1 or P > A  # something is held between updates
    needs_accel = fsw.reads_accel(gains)

    def init(x0, batch_shape, dtype) -> dict:
        hold = None
        if held:
            hover = fsw.hover_setpoint(gains, params, params.m_hat, batch_shape, dtype)
            hold = (hover, jnp.zeros(batch_shape, bool))
        return dict(
            hold=hold,
            sens=sense.init(x0[0:3], x0[3:6]),
            est=estimate.init(x0[0:3], x0[3:6]),
            guide=guide.init(batch_shape, dtype),
        )

    def position_update(ctrl, sw, truth: Truth, k):
        """sense → estimate → guide → position loop."""
        meas, sens = sense.position(sw.sens, truth, k)
        (pos, vel), est = estimate.update(sw.est, meas, k)
        ref, guided = guide.reference(sw.guide, vel, meas.accel, truth.ref, dt_pos)
        accel = meas.accel if needs_accel else None
        ctrl, sp = fsw.position(
            gains, params, ccfg, ctrl, PositionInput(pos, vel, accel), ref, dt_pos
        )
        return ctrl, sp, sw._replace(sens=sens, est=est, guide=guided)

    def attitude_update(ctrl, sw, truth: Truth, k):
        """(the position update when due) → IMU → attitude loop → allocate."""
        if P == A:
            ctrl, sp, sw = position_update(ctrl, sw, truth, k)
        else:
            ctrl, sp, sw = jax.lax.cond(
                k % P == 0,
                lambda a: position_update(a[0], a[1], truth, k),
                lambda a: (a[0], a[1].hold[0], a[1]),
                (ctrl, sw),
            )
        ang, rates, ang_rate = sense.attitude(sw.sens, truth, k)
        ctrl, wrench = fsw.attitude(
            gains, params, ccfg, ctrl, sp, AttitudeInput(ang, rates, ang_rate), dt_att
        )
        speeds, saturated = allocate(wrench, k)
        sw = sw._replace(guide=guide.thrust(sw.guide, speeds, ang))
        return speeds, saturated, sp, ctrl, sw

    def step(ctrl, speeds, sw, truth: Truth, k):
        if A == 1:
            speeds, saturated, sp, ctrl, sw = attitude_update(ctrl, sw, truth, k)
        else:
            speeds, saturated, sp, ctrl, sw = jax.lax.cond(
                k % A == 0,
                lambda: attitude_update(ctrl, sw, truth, k),
                lambda: (speeds, sw.hold[1], sw.hold[0], ctrl, sw),
            )
        if held:
            sw = sw._replace(hold=(sp, saturated))
        return speeds, saturated, sp, ctrl, sw

    return FlightSoftware(init, step)
