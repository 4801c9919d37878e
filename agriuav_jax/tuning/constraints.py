"""Closed-loop constraints that tuning keeps at every accepted step (a guard).

A gain set is feasible when, at every mass of a grid over ``mass_range`` (both ends), the
closed loop linearised at its hover trim (:mod:`agriuav_jax.linearize`, the tuner's
conditions) decays at least at ``min_decay_rate`` [1/s] and stays stable with every wrench
channel's deviation at the plant input multiplied by ``10^(±min_gain_margin_db / 20)`` (a
classical gain margin of that many dB on each channel, exact for multi-rate loops too). The
gradient tuner rejects a step whose gains are infeasible (as it rejects a diverging one), the
derivative-free baselines give infeasible candidates the rejected loss, so every accepted
step is feasible; the final gains are then certified by :func:`agriuav_jax.certify.certify`.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .. import linearize as lin
from ..conditions import IDEAL, Conditions
from ..controllers import Gains

__all__ = ["Constraints", "check"]


@dataclasses.dataclass(frozen=True)
class Constraints:
    """What feasible means (``0`` switches a requirement off). Units: 1/s, dB, kg."""

    min_decay_rate: float = 0.0
    min_gain_margin_db: float = 0.0
    mass_range: tuple[float, float] = (1.121, 3.0)
    n_masses: int = 5
    conditions: Conditions = IDEAL

    def __post_init__(self):
        lo, hi = self.mass_range
        if not (0.0 < lo < hi and math.isfinite(hi)):
            raise ValueError(
                f"constraints.mass_range must satisfy 0 < lo < hi, got {self.mass_range}"
            )
        if not (isinstance(self.n_masses, int) and self.n_masses >= 2):
            raise ValueError(f"constraints.n_masses must be an integer >= 2, got {self.n_masses}")
        if self.min_decay_rate < 0.0 or self.min_gain_margin_db < 0.0:
            raise ValueError("constraints: min_decay_rate and min_gain_margin_db must be >= 0")

    @property
    def active(self) -> bool:
        return self.min_decay_rate > 0.0 or self.min_gain_margin_db > 0.0


def check(c: Constraints, gains: Gains) -> tuple[bool, dict]:
    """Whether ``gains`` are feasible, with the worst decay rate [1/s] over the grid and, per
    channel, whether the ±margin factors keep the loop stable."""
    loop = lin.closed_loop(conditions=c.conditions)
    worst, margin_ok = math.inf, True
    for m in np.linspace(*c.mass_range, c.n_masses):
        m = float(m)
        z, _ = lin.trim(loop, m, gains)
        rho = float(np.max(np.abs(np.linalg.eigvals(np.asarray(lin.jacobian(loop, z, m, gains))))))
        worst = min(worst, -math.log(rho) / loop.period)
        if rho >= 1.0:
            margin_ok = False
            break
        if c.min_gain_margin_db > 0.0 and margin_ok:
            offset = lin.trim_wrench(loop, z, m, gains)
            k = 10.0 ** (c.min_gain_margin_db / 20.0)
            margin_ok = all(
                lin.channel_radius(loop, z, m, gains, offset, j, factor) < 1.0
                for j in range(4)
                for factor in (1.0 / k, k)
            )
    ok = worst >= c.min_decay_rate and (c.min_gain_margin_db == 0.0 or margin_ok)
    return ok, {"decay_rate_min": worst, "gain_margin_ok": margin_ok}
