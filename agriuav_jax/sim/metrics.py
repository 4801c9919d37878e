"""Rollout metrics (SPEC §7), accumulated online at every step so no time series is needed.

The rollout carries an :class:`Accumulator` (a few numbers) and turns it into
:class:`Metrics` at the end, so a batch of thousands of 50 s rollouts never stores its
per-step states to be scored. Everything stays finite for a diverged rollout: the simulator
freezes its state at divergence and the ``diverged`` flag says so.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

__all__ = [
    "MetricsConfig",
    "Accumulator",
    "Metrics",
    "init_accumulator",
    "accumulate",
    "finalize",
    "metrics_to_dict",
]

_BIG = 1.0e6


@dataclasses.dataclass(frozen=True)
class MetricsConfig:
    """Static settings of the metrics.

    - ``settle_time`` [s]: attitude statistics use ``t >= settle_time`` (SPEC §9.13); the
      default 20 s lies after the start-up transient and the 10 s steps of the paper.
    - ``window`` ``(t0, t1)`` [s]: the z-error window (default 10–15 s, after the steps).
    - ``max_position_error`` [m]: beyond it a rollout is ``diverged``.
    - ``max_tilt`` [rad]: tilt ``arccos(cos phi cos theta)`` beyond it is ``diverged`` (80°).
    """

    settle_time: float = 20.0
    window: tuple[float, float] = (10.0, 15.0)
    max_position_error: float = 50.0
    max_tilt: float = math.radians(80.0)

    def __post_init__(self):
        if not (math.isfinite(self.settle_time) and self.settle_time >= 0.0):
            raise ValueError(f"settle_time must be finite and >= 0 s, got {self.settle_time}")
        t0, t1 = self.window
        if not (0.0 <= t0 < t1):
            raise ValueError(f"window must satisfy 0 <= t0 < t1 [s], got {self.window}")
        if not self.max_position_error > 0.0:
            raise ValueError("max_position_error must be > 0 m")
        if not 0.0 < self.max_tilt < math.pi:
            raise ValueError("max_tilt must lie in (0, pi) rad")


class Accumulator(NamedTuple):
    """Running sums and extrema of a rollout (all float unless said).

    Shapes are given for one rollout; a batch appends its axes (``(3, B)``, ``(B,)``).
    """

    sq_err: Array  # shape=(3,), sum over steps of (p - p_ref)^2 [m²]
    max_abs: Array  # shape=(3,), max |p - p_ref| [m]
    max_norm: Array  # shape=(), max ||p - p_ref|| [m]
    att_hi: Array  # shape=(3,), max Euler angle for t >= settle [rad]
    att_lo: Array  # shape=(3,), min Euler angle for t >= settle [rad]
    att_abs: Array  # shape=(3,), max |Euler angle| for t >= settle [rad]
    att_err_abs: Array  # shape=(3,), max |Theta - Theta_ref| for t >= settle [rad]
    win_abs_z: Array  # shape=(), max |e_z| in the window [m]
    win_sum_z: Array  # shape=(), sum of e_z in the window [m]
    win_count: Array  # shape=(), steps in the window
    settled_count: Array  # shape=(), steps with t >= settle
    sq_effort: Array  # shape=(), sum of sum_k (w_k² / w_hover² - 1)² (rotor effort)
    sq_premise_excess: Array  # shape=(), sum of squared premise excursions out of the box [rad²/s²]
    sat_steps: Array  # shape=(), steps with a rotor saturated
    sat_run: Array  # shape=(), the current run of saturated steps (0 after one that was not)
    sat_longest: Array  # shape=(), the longest run of saturated steps
    sat_episodes: Array  # shape=(), runs of saturated steps begun
    oob_steps: Array  # shape=(), steps with a premise outside its box
    diverged: Array  # shape=(), dtype=bool, sticky
    diverge_time: Array  # shape=(), time of divergence [s] (inf-free: T when not diverged)


class Metrics(NamedTuple):
    """SPEC §7 metrics of one rollout (leading batch axes under ``vmap``)."""

    rmse: Array  # (3,) [m]
    rmse_xyz: Array  # () RMS of ||p - p_ref|| [m]
    max_abs_error: Array  # (3,) [m]
    max_abs_error_xyz: Array  # () [m]
    final_error: Array  # (3,) p - p_ref at T [m]
    attitude_max_after_settle_deg: Array  # (3,) max |angle| for t >= settle [deg]
    attitude_variation_after_settle_deg: Array  # (3,) max - min for t >= settle [deg]
    attitude_error_after_settle_deg: Array  # (3,) max |Theta - Theta_ref| for t >= settle [deg]
    window_max_abs_z: Array  # () [m]
    window_mean_z: Array  # () [m]
    saturation_fraction: Array  # () in [0, 1]
    saturation_longest: Array  # () the longest stretch the allocation stayed saturated [s]
    saturation_episodes: Array  # () how many times it became saturated
    premise_out_of_bounds_fraction: Array  # () in [0, 1]
    mean_squared_error: Array  # () mean over steps of ||p - p_ref||² [m²]
    mean_control_effort: Array  # () mean of sum_k (w_k²/w_hover² - 1)², dimensionless
    mean_premise_excess: Array  # () mean squared excursion of P out of its box [rad²/s²]
    diverged: Array  # () bool
    diverge_time: Array  # () [s]


def init_accumulator(dtype, T: float, batch_shape: tuple[int, ...] = ()) -> Accumulator:
    """Empty accumulator for rollouts of horizon ``T`` [s] with trailing ``batch_shape``."""
    z3 = jnp.zeros((3,) + batch_shape, dtype)
    z = jnp.zeros(batch_shape, dtype)
    return Accumulator(
        sq_err=z3,
        max_abs=z3,
        max_norm=z,
        att_hi=jnp.full((3,) + batch_shape, -_BIG, dtype),
        att_lo=jnp.full((3,) + batch_shape, _BIG, dtype),
        att_abs=z3,
        att_err_abs=z3,
        win_abs_z=z,
        win_sum_z=z,
        win_count=z,
        settled_count=z,
        sq_effort=z,
        sq_premise_excess=z,
        sat_steps=z,
        sat_run=z,
        sat_longest=z,
        sat_episodes=z,
        oob_steps=z,
        diverged=jnp.zeros(batch_shape, bool),
        diverge_time=jnp.full(batch_shape, T, dtype),
    )


def accumulate(
    acc: Accumulator,
    cfg: MetricsConfig,
    t: Array,
    err: Array,
    euler: Array,
    euler_err: Array,
    saturated: Array,
    out_of_box: Array,
    effort: Array | float = 0.0,
    premise_excess: Array | float = 0.0,
) -> Accumulator:
    """Add one step at time ``t`` [s].

    ``err`` (3, *batch) position error [m]; ``euler`` (3, *batch) attitude and ``euler_err``
    (3, *batch) its error to the reference [rad]; ``saturated``, ``out_of_box`` (*batch) bool;
    ``effort`` and ``premise_excess`` (*batch): the per-step terms of the smooth penalties.
    """
    settled = t >= cfg.settle_time
    in_win = (t >= cfg.window[0]) & (t < cfg.window[1])
    one = jnp.ones_like(t)
    run = jnp.where(saturated, acc.sat_run + one, 0.0)
    return acc._replace(
        sq_err=acc.sq_err + err * err,
        max_abs=jnp.maximum(acc.max_abs, jnp.abs(err)),
        max_norm=jnp.maximum(acc.max_norm, jnp.sqrt(jnp.sum(err * err, axis=0))),
        att_hi=jnp.where(settled, jnp.maximum(acc.att_hi, euler), acc.att_hi),
        att_lo=jnp.where(settled, jnp.minimum(acc.att_lo, euler), acc.att_lo),
        att_abs=jnp.where(settled, jnp.maximum(acc.att_abs, jnp.abs(euler)), acc.att_abs),
        att_err_abs=jnp.where(
            settled, jnp.maximum(acc.att_err_abs, jnp.abs(euler_err)), acc.att_err_abs
        ),
        win_abs_z=jnp.where(in_win, jnp.maximum(acc.win_abs_z, jnp.abs(err[2])), acc.win_abs_z),
        win_sum_z=acc.win_sum_z + jnp.where(in_win, err[2], 0.0),
        win_count=acc.win_count + jnp.where(in_win, one, 0.0),
        settled_count=acc.settled_count + jnp.where(settled, one, 0.0),
        sq_effort=acc.sq_effort + effort,
        sq_premise_excess=acc.sq_premise_excess + premise_excess,
        sat_steps=acc.sat_steps + jnp.where(saturated, one, 0.0),
        sat_run=run,
        sat_longest=jnp.maximum(acc.sat_longest, run),
        sat_episodes=acc.sat_episodes + jnp.where(saturated & (acc.sat_run == 0.0), one, 0.0),
        oob_steps=acc.oob_steps + jnp.where(out_of_box, one, 0.0),
    )


def finalize(acc: Accumulator, n_steps: int, final_error: Array, dt: float) -> Metrics:
    """Metrics from an accumulator after ``n_steps`` steps of ``dt`` [s] and the error
    (3, *batch) at T [m].

    The fields keep the accumulator's layout (components first, batch last).
    """
    rad2deg = 180.0 / math.pi
    has_settled = acc.settled_count > 0
    variation = jnp.where(has_settled[None], acc.att_hi - acc.att_lo, 0.0)
    return Metrics(
        rmse=jnp.sqrt(acc.sq_err / n_steps),
        rmse_xyz=jnp.sqrt(jnp.sum(acc.sq_err, axis=0) / n_steps),
        max_abs_error=acc.max_abs,
        max_abs_error_xyz=acc.max_norm,
        final_error=final_error,
        attitude_max_after_settle_deg=acc.att_abs * rad2deg,
        attitude_variation_after_settle_deg=variation * rad2deg,
        attitude_error_after_settle_deg=acc.att_err_abs * rad2deg,
        window_max_abs_z=acc.win_abs_z,
        window_mean_z=acc.win_sum_z / jnp.maximum(acc.win_count, 1.0),
        saturation_fraction=acc.sat_steps / n_steps,
        saturation_longest=acc.sat_longest * dt,
        saturation_episodes=acc.sat_episodes,
        premise_out_of_bounds_fraction=acc.oob_steps / n_steps,
        mean_squared_error=jnp.sum(acc.sq_err, axis=0) / n_steps,
        mean_control_effort=acc.sq_effort / n_steps,
        mean_premise_excess=acc.sq_premise_excess / n_steps,
        diverged=acc.diverged,
        diverge_time=acc.diverge_time,
    )


def _xyz(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _rpy(v) -> dict:
    return {"roll": float(v[0]), "pitch": float(v[1]), "yaw": float(v[2])}


def metrics_to_dict(m: Metrics) -> dict:
    """JSON-ready dict of one (unbatched) rollout's metrics, SI units, angles in degrees."""
    m = Metrics(*(np.asarray(x) for x in m))
    return {
        "rmse": {**_xyz(m.rmse), "xyz": float(m.rmse_xyz)},
        "max_abs_error": {**_xyz(m.max_abs_error), "xyz": float(m.max_abs_error_xyz)},
        "final_error": _xyz(m.final_error),
        "attitude_after_settle_deg": _rpy(m.attitude_max_after_settle_deg),
        "attitude_variation_after_settle_deg": _rpy(m.attitude_variation_after_settle_deg),
        "attitude_error_after_settle_deg": _rpy(m.attitude_error_after_settle_deg),
        "z_error_window": {"max_abs": float(m.window_max_abs_z), "mean": float(m.window_mean_z)},
        "saturation_fraction": float(m.saturation_fraction),
        "saturation_longest_s": float(m.saturation_longest),
        "saturation_episodes": int(m.saturation_episodes),
        "premise_out_of_bounds_fraction": float(m.premise_out_of_bounds_fraction),
        "mean_squared_error": float(m.mean_squared_error),
        "mean_control_effort": float(m.mean_control_effort),
        "mean_premise_excess": float(m.mean_premise_excess),
        "diverged": bool(m.diverged),
        "diverge_time": float(m.diverge_time),
    }
