"""Drift compensation in flight (issue 50 §3; docs/plan-optimisation.md): the flight software's
own estimate of the wind, from the drag its rotors hold against, and a guidance that moves
the reference upwind by the drift that estimate predicts.

**The wind from the drag** (the multirotor drag fusion of PX4's EKF2, which estimates the
wind from the drag with a model of it, ``EKF2_BCOEF_X/Y``; here its wind states alone, one
scalar Kalman filter per horizontal axis). The rotors push along the body's thrust axis ``n
= R e3``, so what the accelerometer reads across that axis is the drag: with the specific
force ``s = a + g e3`` (``a`` the accelerometer's acceleration; ``m s = T n − D``), the drag
is ``D = −m (s − (s·n) n)``, and the mass is ``m = T / (s·n)`` with ``T = b Σ ω_cmd²`` the
commanded thrust (SPEC §1–§2; ``n`` the measured attitude's, both held from the last
attitude update). Neither a nominal mass (a tank that drains changes it by half the
vehicle's) nor the thrust's timing enters the drag beyond a relative error on it: the
commanded force itself lags the rotors and the accelerometer's mean over the loop's period
by tens of milliseconds, and in a manoeuvre that lag reads as newtons of drag where the
wind's is 1.8 N (measured: a filter of ``T n_h − m a_h`` rang and diverged). Its horizontal
part is the measurement. The drag model of SPEC §2, ``D_i = k_i (v_i − w_i) |v_i − w_i|``
(``k_i = ½ ρ C S_i``, the airframe's; ``v`` the estimated velocity), is the measurement of
the wind ``w_i``: each update moves ``ŵ_i`` by the Kalman gain of its linearisation,
``∂D_i/∂w_i = −2 k_i |v_i − ŵ_i|``, with the drag's noise ``drag_noise`` [N] and the wind's
random walk ``wind_walk`` [m/s/√s]. Where the air-relative speed is small the drag says
little of the wind, and the gain is small with it; the filter averages rows flown back and
forth, which a filter of the drag itself would mix (their drags have opposite signs).
Updates are made only while the reference's horizontal acceleration is under ``gate`` (on a
row, not in a turn, where ``m a`` dwarfs the drag). The estimate starts at zero, its
standard deviation at 3 m/s, and its speed is saturated (smoothly) at ``max_wind``.

**The guidance.** Droplets released at height ``h`` fall for ``h / v_s`` (the settling
speed ``settling``) and land ``ŵ h / v_s`` downwind (:mod:`agriuav_jax.mission.dose`'s
drift). So the position reference is moved towards ``−ŵ h / v_s`` horizontally (``h`` the
reference's own height: the whole route), each axis's ``ŵ`` shrunk by ``ŵ² / (ŵ² + var)``,
its own confidence: a light wind the drag hardly shows is not acted on (in calm air the
estimate wanders by a few tenths of a m/s, and a shift by its drift moved the rows apart).
The shift approaches its target in 2 s and at most at ``rate`` [m/s], its position alone
(the velocity reference left as it is), and only off the lines: on a row at cruise it
holds, so each row is flown straight where the estimate at its start put it. The drag the
estimate reads is a small part of the thrust (1.8 N of 700 N for the heavy sprayer in a
4 m/s wind), and a shift that followed the estimate at once would move the vehicle, whose
transient the filter would read as drag (measured: without these limits the loop diverged
within 2 s at hover, or drifted its estimate to half the wind). Everything is a JAX function
of the flight software's signals, never of the true wind.

:class:`DriftGuidance` holds the settings (static); :func:`init`, :func:`hold_force`,
:func:`update`, :func:`estimate` and :func:`guided` are the filter and the guidance, batch
last; the stage :mod:`agriuav_jax.sim.pipeline.guide` calls them.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from ..model.dynamics import drag_gains, thrust_direction
from ..model.params import UAVParams

__all__ = ["DriftGuidance", "GuidanceState", "init", "hold_force", "update", "estimate", "guided"]

#: The air-relative speed below which the inverse of the drag model is smoothed [m/s].
_SMOOTH = 0.1
#: The vehicle's measured horizontal acceleration above which the filter holds [m/s²]: a
#: manoeuvre, where the commanded thrust and the accelerometer's mean over the loop's
#: period disagree by more than the drag.
_ACCEL_GATE = 0.5
#: The reference's horizontal speed above which, not accelerating, it is on a line (a
#: row) and the shift holds [m/s]: each line is flown straight, the shift moving in the
#: turns and at rest; the estimate, measured on the lines, then does not see the vehicle
#: follow its own shift.
_CRUISE = 0.5
#: The wind estimate's standard deviation before any drag is measured [m/s].
_PRIOR = 3.0
#: The time constant with which the shift approaches its target, within its rate [s]: a
#: first-order approach, where a bare rate limit chatters about the target.
_SHIFT_TAU = 2.0


@dataclasses.dataclass(frozen=True)
class DriftGuidance:
    """Drift compensation's settings (static, hashable): ``settling`` [m/s] the droplets'
    settling speed the guidance assumes (the spray pattern's), ``drag_noise`` [N] the
    standard deviation of one drag measurement, ``wind_walk`` [m/s/√s] the wind's random
    walk, ``gate`` [m/s²] the reference's horizontal acceleration above which the filter
    holds, ``max_wind`` [m/s] the estimate's saturation, ``rate`` [m/s] the fastest the
    shift of the reference moves."""

    settling: float
    drag_noise: float = 10.0
    wind_walk: float = 0.05
    gate: float = 0.1
    max_wind: float = 15.0
    rate: float = 0.5

    def check(self) -> DriftGuidance:
        """Itself, or ``ValueError`` naming the field out of range."""
        for name, lo, hi in (
            ("settling", 0.0, 100.0), ("drag_noise", 0.0, 1e4), ("wind_walk", 0.0, 100.0),
            ("gate", 0.0, 100.0), ("max_wind", 0.0, 100.0), ("rate", 0.0, 100.0),
        ):  # fmt: skip
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and lo < v <= hi):
                raise ValueError(f"DriftGuidance.{name} must be in ({lo:g}, {hi:g}], got {v!r}")
        return self


class GuidanceState(NamedTuple):
    """The filter's state (batch last): ``axis`` (3, *batch) the measured thrust axis
    ``R e3`` and ``thrust`` (*batch) [N] the commanded thrust held from the last attitude
    update, ``wind`` (2, *batch) [m/s] the horizontal wind estimate
    and ``var`` (2, *batch) [m²/s²] its variance per axis, ``shift`` (2, *batch) [m] the
    reference's horizontal shift."""

    axis: Array
    thrust: Array
    wind: Array
    var: Array
    shift: Array


def init(batch_shape, dtype) -> GuidanceState:
    """Level, no thrust, no wind (its standard deviation :data:`_PRIOR`), no shift."""
    shape = tuple(batch_shape)
    zero = jnp.zeros((2,) + shape, dtype)
    axis = jnp.zeros((3,) + shape, dtype).at[2].set(1.0)
    return GuidanceState(axis, jnp.zeros(shape, dtype), zero, zero + _PRIOR**2, zero)


def hold_force(params: UAVParams, s: GuidanceState, speeds: Array, ang: Array) -> GuidanceState:
    """At an attitude update: the commanded thrust ``b Σ ω²`` (*batch) [N] of the rotor
    ``speeds`` (4, *batch) [rad/s] and the measured attitude's thrust axis ``R e3`` (3,
    *batch) (``ang`` (3, *batch) [rad], Euler)."""
    thrust = params.b * jnp.sum(speeds * speeds, axis=0)
    return s._replace(
        axis=thrust_direction(ang).astype(s.axis.dtype), thrust=thrust.astype(s.thrust.dtype)
    )


def _drag_gain(params: UAVParams, like: Array) -> Array:
    """:func:`~agriuav_jax.model.dynamics.drag_gains` of the horizontal axes, (2, 1, ...)
    [N s²/m²], shaped to broadcast against ``like``."""
    k = jnp.stack(drag_gains(params)[0:2])
    return k.reshape((2,) + (1,) * (like.ndim - 1)).astype(like.dtype)


def update(g: DriftGuidance, params: UAVParams, s: GuidanceState, vel: Array, accel: Array,
           ref, dt: float) -> GuidanceState:  # fmt: skip
    """At a position update ``dt`` [s] after the last: the wind estimate predicted (its
    random walk) and corrected by the drag across the thrust axis (module docstring;
    ``vel`` (3, *batch) [m/s] the estimated velocity, ``accel`` (3, *batch) [m/s²] the
    accelerometer's), not corrected while the reference ``ref`` = (p, v, a) accelerates
    horizontally by more than ``g.gate``; then the shift moved towards ``−ŵ h / v_s`` (a
    first-order approach in :data:`_SHIFT_TAU`, at most ``g.rate`` [m/s])."""
    a_ref = ref[2]
    steady = (a_ref[0] ** 2 + a_ref[1] ** 2 < g.gate**2) & (
        accel[0] ** 2 + accel[1] ** 2 < _ACCEL_GATE**2
    )
    sf = accel.at[2].add(params.g)  # the specific force
    along = jnp.sum(sf * s.axis, axis=0)
    mass = s.thrust / jnp.maximum(along, 0.5 * params.g)
    drag = -mass * (sf - along * s.axis)[0:2]  # m s = T n − D (SPEC §2)
    k = _drag_gain(params, s.wind)
    air = vel[0:2] - s.wind
    speed = jnp.sqrt(air * air + _SMOOTH**2)  # |v − ŵ|, smooth at 0
    var = s.var + g.wind_walk**2 * dt
    h = -2.0 * k * speed  # ∂D/∂w
    gain = jnp.where(steady, var * h / (h * h * var + g.drag_noise**2), 0.0)
    wind = s.wind + gain * (drag - k * air * speed)
    s = s._replace(wind=wind, var=(1.0 - gain * h) * var)
    w = estimate(g, s)
    confident = w * w / (w * w + s.var)  # shrunk where the estimate is within its noise
    target = -w * confident * (ref[0][2] / g.settling)
    v_ref = ref[1]
    on_row = steady & (v_ref[0] ** 2 + v_ref[1] ** 2 > _CRUISE**2)  # the line held
    step = jnp.clip((target - s.shift) * (dt / _SHIFT_TAU), -g.rate * dt, g.rate * dt)
    step = jnp.where(on_row, 0.0, step)
    return s._replace(shift=s.shift + step)


def estimate(g: DriftGuidance, s: GuidanceState) -> Array:
    """The wind estimate (2, *batch) [m/s], its speed saturated at ``g.max_wind`` (``ŵ / (1
    + (|ŵ|/max)⁴)^¼``: within 0.2 % of ŵ below a third of it)."""
    ratio = jnp.sum(s.wind * s.wind, axis=0) / g.max_wind**2  # (|ŵ| / max_wind)²
    return s.wind / (1.0 + ratio**2) ** 0.25


def guided(s: GuidanceState, ref):
    """The reference ``ref`` = (p, v, a) (each (3, ...)) with its position moved by the
    state's shift: (3, *batch) each. The velocity and acceleration references are left
    as they are: the shift's rate follows the estimate's updates, and a velocity reference
    that jumped with them would shake the attitude (measured: the estimate then drifted
    from 4 m/s to 1–2 m/s at hover)."""
    p, v, a = ref
    batch = (3,) + s.shift.shape[1:]
    zero = jnp.zeros((1,) + s.shift.shape[1:], s.shift.dtype)
    p = jnp.broadcast_to(p, batch) + jnp.concatenate([s.shift, zero])
    return p, jnp.broadcast_to(v, batch), jnp.broadcast_to(a, batch)
