"""Online mass estimation from the accelerometer and the commanded thrust (docs/controllers.md).

A one-state Kalman filter on the inverse mass ``θ = 1/m`` [1/kg], the part of PX4's
hover-thrust estimator that matters here, written in the quantity that makes the
measurement linear. Along the vertical, Newton's law with the thrust the vehicle commanded
is::

    f_z = a_z + g = θ · H,        H = U1 cos φ cos θ_pitch   [N]

(``a_z`` the measured inertial acceleration [m/s²], ``H`` the vertical part of the
commanded thrust over the same interval, vertical drag neglected). At each position-loop
update of period Δ [s]:

- predict: ``P⁻ = P + q θ² Δ`` (a random walk of ln θ, density ``q`` [1/s]: the mass drifts
  by a relative amount, so the filter's steady gain, its bandwidth, is the same at every
  mass: with an absolute ``q`` the filter's bandwidth grows with the mass, ``H² P⁻ / r ∝ m``,
  and so does its share of the height loop, which ate the thrust channel's disk margin of a
  heavy vehicle in the certificate);
- innovation ``ν = f_z − θ H``, its variance ``S = H² P⁻ + r`` (``r = σ_f²``);
- gate: the test ratio ``ν² / (γ² S)`` (γ = ``gate`` [σ]); a measurement that fails it is
  not fused, unless the failures persist: the signed test ratio (capped at ±1) is low-passed
  with time constant ``bias_time`` [s], and past ½ the variance is re-opened to its initial
  value (PX4's "bump"), so that a payload step is followed within a few updates instead of
  being rejected for ever;
- update: ``K = P⁻ H / S``, ``θ ← θ + K ν``, ``P ← P⁻ r / S``; θ clipped to the range
  ``[1/(m_max m̂), 1/(m_min m̂)]`` (default masses 0.5 m̂ to 3 m̂).

Unlike PX4's estimator it runs from the first update (a take-off with a full tank) and is
not bounded to ±0.2 of a configured hover thrust; unlike ArduPilot's hover learning it
learns in any flight phase. The measurement noise is a parameter (PX4 adapts it online).
The filter is smooth in its parameters away from the gate's switching, so the tuner's
gradients reach ``q`` and ``r`` (tuned on a log scale).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ..model.params import UAVParams
from ._fields import array_field, check_keys, check_shape
from .base import MassEstimator, MassMeasurement

__all__ = [
    "MassEstimatorParams",
    "MassEstimate",
    "init_estimate",
    "update",
    "estimate_mass",
    "FIELDS",
    "KALMAN",
    "steady_variance",
]

#: The estimator's gains-file fields: name -> (allowed range, units).
FIELDS = {
    "process_noise": ((1e-12, 1e3), "1/s"),
    "accel_noise": ((1e-6, 1e2), "m/s^2"),
    "gate": ((0.5, 100.0), "sigma"),
    "bias_time": ((1e-4, 10.0), "s"),
    "init_std": ((1e-3, 10.0), "relative to 1/m_hat"),
    "mass_min": ((0.01, 1.0), "x m_hat"),
    "mass_max": ((1.0, 100.0), "x m_hat"),
}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class MassEstimatorParams:
    """The estimator's parameters (every one a traced scalar).

    - ``process_noise`` q [1/s]: random-walk density of ln θ = −ln m (how fast it follows).
    - ``accel_noise`` σ_f [m/s²]: 1σ of the vertical specific force per update (r = σ_f²).
    - ``gate`` γ [σ]: innovation gate (PX4's ``HTE_ACC_GATE`` = 3).
    - ``bias_time`` [s]: time constant of the low-passed signed test ratio that re-opens the
      filter when gated measurements persist.
    - ``init_std``: initial 1σ of θ relative to 1/m̂ (and the variance a re-opening restores).
    - ``mass_min``, ``mass_max``: the estimate's range, in units of m̂.
    """

    process_noise: Array = 6e-4
    accel_noise: Array = 0.2
    gate: Array = 3.0
    bias_time: Array = 0.05
    init_std: Array = 0.5
    mass_min: Array = 0.5
    mass_max: Array = 3.0


class MassEstimate(NamedTuple):
    """The filter's state (batch last)."""

    inv_mass: Array  # shape=(*batch), θ = 1/m [1/kg]
    var: Array  # shape=(*batch), its variance P [(1/kg)²]
    ratio_lp: Array  # shape=(*batch), low-passed signed test ratio, in [-1, 1]


def init_estimate(p: MassEstimatorParams, m_hat: float, batch_shape, dtype) -> MassEstimate:
    """At t = 0: θ = 1/m̂ with 1σ ``init_std / m̂``."""
    one = jnp.ones(batch_shape, dtype)
    std = jnp.asarray(p.init_std, dtype) / m_hat
    return MassEstimate(inv_mass=one / m_hat, var=one * std * std, ratio_lp=0.0 * one)


def update(
    p: MassEstimatorParams, m_hat: float, est: MassEstimate, f_z: Array, H: Array, period: float
) -> MassEstimate:
    """One predict–gate–update of the filter (module docstring) over ``period`` [s] with the
    vertical specific force ``f_z`` (*batch) [m/s²] and vertical commanded thrust ``H``
    (*batch) [N] averaged over the same interval."""
    dtype = est.inv_mass.dtype
    q, sigma = jnp.asarray(p.process_noise, dtype), jnp.asarray(p.accel_noise, dtype)
    gate = jnp.asarray(p.gate, dtype)
    r = sigma * sigma
    P = est.var + q * est.inv_mass * est.inv_mass * period
    nu = f_z - est.inv_mass * H
    S = H * H * P + r
    ratio = nu * nu / (gate * gate * S)
    alpha = jnp.minimum(period / jnp.asarray(p.bias_time, dtype), 1.0)
    lp = est.ratio_lp + alpha * (jnp.sign(nu) * jnp.minimum(ratio, 1.0) - est.ratio_lp)
    passes = ratio <= 1.0
    bump = ~passes & (jnp.abs(lp) > 0.5)
    std0 = jnp.asarray(p.init_std, dtype) / m_hat
    P = jnp.where(bump, jnp.maximum(P, std0 * std0), P)
    S = H * H * P + r
    K = P * H / S
    fuse = passes | bump
    inv = jnp.where(fuse, est.inv_mass + K * nu, est.inv_mass)
    P = jnp.where(fuse, P * r / S, P)
    lo = 1.0 / (jnp.asarray(p.mass_max, dtype) * m_hat)
    hi = 1.0 / (jnp.asarray(p.mass_min, dtype) * m_hat)
    return MassEstimate(inv_mass=jnp.clip(inv, lo, hi), var=P, ratio_lp=jnp.where(bump, 0.0, lp))


def estimate_mass(est: MassEstimate) -> Array:
    """The estimated mass (*batch) [kg]."""
    return 1.0 / est.inv_mass


def check(p: MassEstimatorParams, lead: tuple[int, ...], prefix: str = "estimator") -> None:
    """``ValueError`` naming the field unless every parameter has the shape ``lead``."""
    for name in FIELDS:
        check_shape(f"{prefix}.{name}", getattr(p, name), lead)


def to_dict(p: MassEstimatorParams) -> dict:
    """The parameters as plain numbers (the gains file's ``"estimator"`` object)."""
    return {"kind": "kalman", **{name: float(getattr(p, name)) for name in FIELDS}}


def from_dict(data, where: str) -> MassEstimatorParams:
    """Read the ``"estimator"`` object; ``ValueError`` naming ``estimator.FIELD`` when one is
    missing, extra, not a finite number or outside its range."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: field 'estimator' must be an object with {sorted(FIELDS)}")
    check_keys(data, set(FIELDS) | {"kind"}, f"{where}: estimator", "estimator kalman")
    values = {}
    for name, ((lo, hi), unit) in FIELDS.items():
        v = float(array_field(data, name, (), f"{where}: estimator"))
        if not lo <= v <= hi:
            raise ValueError(
                f"{where}: field 'estimator.{name}' = {v:g} is outside [{lo:g}, {hi:g}] {unit}"
            )
        values[name] = v
    if values["mass_min"] >= values["mass_max"]:
        raise ValueError(f"{where}: field 'estimator.mass_min' must be below 'estimator.mass_max'")
    return MassEstimatorParams(**values)


def _step(p: MassEstimatorParams, uav: UAVParams, est: MassEstimate, m: MassMeasurement, dt):
    new = update(p, uav.m_hat, est, m.f_z, m.thrust_z, dt)
    return jax.tree.map(lambda a, b: jnp.where(m.valid, a, b), new, est)


def steady_variance(p: MassEstimatorParams, mass, g: float, period: float):
    """The variance P⁺ the filter settles at hovering with ``mass`` [kg] (θ = 1/m, the
    measurement ``H = m g``), updated every ``period`` [s]: the fixed point of
    ``P⁻ = P⁺ + q θ² Δ, P⁺ = P⁻ r / (H² P⁻ + r)``, the positive root of
    ``H² x² − c H² x − c r = 0`` for ``x = P⁻``, ``c = q θ² Δ``, less ``c``."""
    theta, H = 1.0 / mass, mass * g
    c, r = p.process_noise * theta * theta * period, p.accel_noise * p.accel_noise
    h2 = H * H
    x = (c * h2 + jnp.sqrt(c * c * h2 * h2 + 4.0 * h2 * c * r)) / (2.0 * h2)
    return x - c


def _trim(p, uav: UAVParams, mass, est: MassEstimate, period) -> MassEstimate:
    dtype = est.inv_mass.dtype
    inv = (1.0 / jnp.asarray(mass, dtype)) * jnp.ones_like(est.inv_mass)
    var = steady_variance(p, jnp.asarray(mass, dtype), uav.g, period) * jnp.ones_like(inv)
    return MassEstimate(inv_mass=inv, var=var.astype(dtype), ratio_lp=jnp.zeros_like(inv))


#: The estimator of ``paper-adaptive`` by default (``estimator.kind = "kalman"``).
KALMAN = MassEstimator(
    kind="kalman",
    params_type=MassEstimatorParams,
    init=lambda p, uav, batch_shape, dtype: init_estimate(p, uav.m_hat, batch_shape, dtype),
    update=_step,
    mass=lambda p, uav, est: estimate_mass(est),
    check=check,
    to_dict=to_dict,
    from_dict=from_dict,
    trim=_trim,
)
