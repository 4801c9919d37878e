"""The flight stacks' own load estimators, for comparison (docs/controllers.md): a PX4-style
zero-order hover-thrust EKF and ArduPilot-style hover-throttle learning, in the same loop as
:mod:`~agriuav_jax.flight.mass_estimator` (``paper-adaptive`` with ``estimator.kind`` set).

Thrust is normalised by the vehicle's maximum thrust ``T_max = 4 b ω_max²`` (SPEC §3), as
both autopilots normalise it; a hover thrust ``h`` means a mass ``h T_max / g``.

**PX4** (``src/modules/mc_hover_thrust_estimator``, ``ZeroOrderHoverThrustEkf``): the state
is ``h``; the measurement the vertical acceleration ``a_z = g u / h − g`` for the vertical
thrust ``u`` (normalised); ``H = −g u / h²``; the state variance grows by
``HTE_HT_NOISE² Δ²`` per update; an innovation passes a ``HTE_ACC_GATE`` σ test or is not
fused, and when the low-passed (1 s) signed test ratio exceeds 0.2 the variance is bumped by
``10³ HTE_HT_NOISE² Δ``; the acceleration noise is learnt from the residual (2 s, clamped to
[1, 400] (m/s²)²). The estimate is bounded to ``MPC_THR_HOVER ± HTE_THR_RANGE`` (0.2) and the
position loop uses it only once the take-off is over (``takeoff_time``, PX4's
``MPC_TKO_RAMP_T`` = 3 s: our rollouts start airborne). Defaults are PX4's published ones.

**ArduPilot** (``AP_MotorsMulticopter::update_throttle_hover``, called by Copter at 100 Hz):
``MOT_THST_HOVER ← MOT_THST_HOVER + Δ/(Δ + 10 s) (throttle − MOT_THST_HOVER)``, learnt only
in a level hover (roll and pitch within 5°, climb rate below 0.6 m/s), bounded to
[0.125, 0.6875]; the throttle-to-thrust curve taken as linear (``MOT_THST_EXPO`` = 0).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ..model.params import UAVParams
from ._fields import check_shape, read_fields
from .base import MassEstimator, MassMeasurement

__all__ = ["Px4Params", "Px4State", "ArduPilotParams", "ArduPilotState", "PX4", "ARDUPILOT"]


def max_thrust(uav: UAVParams) -> float:
    """``T_max = 4 b ω_max²`` [N], the thrust that normalises both autopilots' thrust."""
    return 4.0 * uav.b * uav.omega_max**2


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Px4Params:
    """PX4's parameters (their published defaults): ``ht_noise`` ``HTE_HT_NOISE``
    [normalised thrust/s], ``acc_gate`` ``HTE_ACC_GATE`` [σ], ``ht_err_init``
    ``HTE_HT_ERR_INIT`` [normalised thrust], ``thr_range`` ``HTE_THR_RANGE`` (the bound
    around the configured hover thrust m̂ g / T_max), ``takeoff_time`` [s] (``MPC_TKO_RAMP_T``:
    the estimate is used from then on)."""

    #: what ``[params] tune_estimator`` tunes under ``mode = "log"`` (the estimate's process
    #: noise sets how fast it follows the mass: px4's slowest mode near the bound)
    TUNABLE: ClassVar[tuple[str, ...]] = ("ht_noise",)

    ht_noise: Array = 0.0036
    acc_gate: Array = 3.0
    ht_err_init: Array = 0.1
    thr_range: Array = 0.2
    takeoff_time: Array = 3.0


class Px4State(NamedTuple):
    hover: Array  # shape=(*batch), h [normalised thrust]
    var: Array  # shape=(*batch), its variance
    ratio_lp: Array  # shape=(*batch), low-passed signed test ratio
    residual_lp: Array  # shape=(*batch), low-passed residual [m/s²]
    acc_var: Array  # shape=(*batch), learnt acceleration noise [(m/s²)²]
    clock: Array  # shape=(*batch), time since the start [s]


def _px4_init(p: Px4Params, uav: UAVParams, batch_shape, dtype) -> Px4State:
    one = jnp.ones(batch_shape, dtype)
    h0 = uav.m_hat * uav.g / max_thrust(uav)
    err = jnp.asarray(p.ht_err_init, dtype)
    return Px4State(h0 * one, err * err * one, 0.0 * one, 0.0 * one, 5.0 * one, 0.0 * one)


def _px4_update(p: Px4Params, uav: UAVParams, s: Px4State, m: MassMeasurement, dt) -> Px4State:
    g = uav.g
    t_max = max_thrust(uav)
    q = jnp.asarray(p.ht_noise, s.hover.dtype) ** 2
    lo, hi = _px4_bounds(p, uav)
    u = m.thrust_z / t_max
    acc = m.f_z - g
    var = s.var + q * dt * dt  # predict
    H = -g * u / (s.hover * s.hover)
    S = jnp.maximum(H * H * var + s.acc_var, s.acc_var)
    innov = acc - (g * u / s.hover - g)
    K = var * H / S
    ratio = innov * innov / (p.acc_gate * p.acc_gate * S)
    passes = ratio < 1.0
    hover = jnp.where(passes, jnp.clip(s.hover + K * innov, lo, hi), s.hover)
    var = jnp.where(passes, jnp.clip((1.0 - K * H) * var, 1e-10, 1.0), var)
    var = jnp.where(~passes & (jnp.abs(s.ratio_lp) > 0.2), var + 1e3 * q * dt, var)
    residual = jnp.where(passes, acc - (g * u / hover - g), innov)
    a = dt / (1.0 + dt)  # the 1 s low-pass
    res_lp = (1.0 - a) * s.residual_lp + a * residual
    ratio_lp = (1.0 - a) * s.ratio_lp + a * jnp.clip(jnp.sign(innov) * ratio, -1.0, 1.0)
    b = dt / (2.0 + dt)  # the 2 s noise learning
    dev = residual - res_lp
    acc_var = jnp.clip((1.0 - b) * s.acc_var + b * (dev * dev + H * H * var), 1.0, 400.0)
    # the clock stops at the take-off time (all it decides): a hover is then a fixed point
    clock = jnp.minimum(s.clock + dt, p.takeoff_time)
    new = Px4State(hover, var, ratio_lp, res_lp, acc_var, clock)
    keep = s._replace(clock=clock)
    return jax.tree.map(lambda x, y: jnp.where(m.valid, x, y), new, keep)


def _px4_bounds(p: Px4Params, uav: UAVParams):
    """The estimate's range ``MPC_THR_HOVER ± HTE_THR_RANGE`` (within PX4's [0, 0.8] and
    [0.2, 0.9] for the lower and upper bound), normalised."""
    h0 = uav.m_hat * uav.g / max_thrust(uav)
    return jnp.clip(h0 - p.thr_range, 0.0, 0.8), jnp.clip(h0 + p.thr_range, 0.2, 0.9)


def _px4_trim(p: Px4Params, uav: UAVParams, mass, s: Px4State, period) -> Px4State:
    """After the take-off, the estimate at ``mass`` [kg] (within its range) with the steady
    variance of a noiseless hover, the root of ``H² P² + H² Q P − Q R = 0`` (``Q =
    HTE_HT_NOISE² Δ²``, ``R`` = 1 (m/s²)², the learnt noise's floor): the variance's own
    dynamics near it are nearly a double root, which Newton's method would only halve."""
    lo, hi = _px4_bounds(p, uav)
    u = mass * uav.g / max_thrust(uav)
    hover = jnp.clip(u, lo, hi)
    H2 = (uav.g * u / (hover * hover)) ** 2
    Q = jnp.asarray(p.ht_noise, s.hover.dtype) ** 2 * period * period
    var = (-H2 * Q + jnp.sqrt(H2 * H2 * Q * Q + 4.0 * H2 * Q)) / (2.0 * H2)
    one = jnp.ones_like(s.hover)
    return s._replace(
        hover=hover * one,
        var=var * one,
        acc_var=one,
        clock=jnp.asarray(p.takeoff_time, s.clock.dtype) * jnp.ones_like(s.clock),
    )


def _px4_mass(p: Px4Params, uav: UAVParams, s: Px4State) -> Array:
    used = jnp.where(s.clock >= p.takeoff_time, s.hover, uav.m_hat * uav.g / max_thrust(uav))
    return used * max_thrust(uav) / uav.g


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ArduPilotParams:
    """ArduPilot's hover learning: ``time_constant`` [s] (``AP_MOTORS_THST_HOVER_TC`` = 10),
    ``hover_min``, ``hover_max`` (``AP_MOTORS_THST_HOVER_MIN/MAX``, normalised thrust),
    ``max_tilt_deg`` [deg] and ``max_climb`` [m/s]: the level-hover condition of Copter's
    ``update_throttle_hover``."""

    time_constant: Array = 10.0
    hover_min: Array = 0.125
    hover_max: Array = 0.6875
    max_tilt_deg: Array = 5.0
    max_climb: Array = 0.6


class ArduPilotState(NamedTuple):
    hover: Array  # shape=(*batch), MOT_THST_HOVER [normalised thrust]


def _ap_init(p: ArduPilotParams, uav: UAVParams, batch_shape, dtype) -> ArduPilotState:
    return ArduPilotState(jnp.full(batch_shape, uav.m_hat * uav.g / max_thrust(uav), dtype))


def _ap_update(p: ArduPilotParams, uav, s: ArduPilotState, m: MassMeasurement, dt):
    u = m.thrust / max_thrust(uav)
    # level: mean cos φ cos θ over the interval within cos(max tilt); slow vertically
    level = m.thrust_z >= m.thrust * jnp.cos(jnp.deg2rad(p.max_tilt_deg))
    learn = m.valid & level & (jnp.abs(m.vel[2]) < p.max_climb) & (m.thrust > 0.0)
    new = s.hover + dt / (dt + p.time_constant) * (u - s.hover)
    return ArduPilotState(jnp.where(learn, jnp.clip(new, p.hover_min, p.hover_max), s.hover))


def _ap_mass(p: ArduPilotParams, uav: UAVParams, s: ArduPilotState) -> Array:
    return s.hover * max_thrust(uav) / uav.g


def _record(kind, cls, init, update, mass, trim=None):
    names = [f.name for f in dataclasses.fields(cls)]

    def check(p, lead, prefix="estimator"):
        for name in names:
            check_shape(f"{prefix}.{name}", getattr(p, name), lead)

    return MassEstimator(
        kind=kind,
        params_type=cls,
        init=init,
        update=update,
        mass=mass,
        check=check,
        to_dict=lambda p: {"kind": kind, **{n: float(getattr(p, n)) for n in names}},
        from_dict=lambda d, where: cls(**read_fields(d, names, where, kind)),
        **({} if trim is None else {"trim": trim}),
    )


PX4 = _record("px4", Px4Params, _px4_init, _px4_update, _px4_mass, _px4_trim)
ARDUPILOT = _record("ardupilot", ArduPilotParams, _ap_init, _ap_update, _ap_mass)
