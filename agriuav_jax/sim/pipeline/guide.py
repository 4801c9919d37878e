"""Stage ``guide``: what the flight software does to the mission's reference before its
position loop reads it (issue 50 §3): nothing, or drift compensation
(:mod:`agriuav_jax.flight.drift_guidance`: the wind estimated from the drag, the route moved
upwind by the drift it predicts).

With ``SimConfig.guidance = None`` (the default) the stage is the identity: no state, the
reference as the mission gives it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

from ...flight import drift_guidance
from ...model.params import UAVParams

__all__ = ["Guidance", "make_guidance"]


class Guidance(NamedTuple):
    """``init(batch_shape, dtype) -> state`` (``None`` when off); ``thrust(state, speeds,
    ang) -> state`` at an attitude update (the commanded rotor speeds (4, *batch) [rad/s]
    and the measured attitude (3, *batch) [rad]); ``reference(state, vel, accel, ref, dt)
    -> (ref, state)`` at a position update (the estimated velocity and the accelerometer's
    acceleration (3, *batch), the mission's reference (p, v, a), the position loop's period
    [s]). ``reads_accel``: whether it needs the accelerometer."""

    init: Callable
    thrust: Callable
    reference: Callable
    reads_accel: bool


def make_guidance(settings, params: UAVParams) -> Guidance:
    """The guidance of ``settings`` (a :class:`~agriuav_jax.flight.drift_guidance.
    DriftGuidance`, or ``None``: the identity) on airframe ``params``."""
    if settings is None:
        return Guidance(
            init=lambda batch_shape, dtype: None,
            thrust=lambda s, speeds, ang: s,
            reference=lambda s, vel, accel, ref, dt: (ref, s),
            reads_accel=False,
        )
    g = settings.check()

    def reference(s, vel, accel, ref, dt):
        s = drift_guidance.update(g, params, s, vel, accel, ref, dt)
        return drift_guidance.guided(s, ref), s

    return Guidance(
        init=drift_guidance.init,
        thrust=lambda s, speeds, ang: drift_guidance.hold_force(params, s, speeds, ang),
        reference=reference,
        reads_accel=True,
    )
