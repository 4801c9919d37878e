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
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import linearize as lin
from ..conditions import IDEAL, Conditions
from ..controllers import Gains

__all__ = ["Constraints", "Slack", "slacks", "check", "slack_value_and_grad", "restore"]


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

    @classmethod
    def from_recipe(cls, recipe: dict, conditions: Conditions = IDEAL) -> Constraints:
        """The validated recipe's ``[constraints]`` (an empty ``mass_range``: the
        Monte-Carlo families' declared range), under ``conditions``."""
        from ..montecarlo import FamilyConfig

        rc = recipe["constraints"]
        return cls(
            min_decay_rate=rc["min_decay_rate"],
            min_gain_margin_db=rc["min_gain_margin_db"],
            mass_range=tuple(rc["mass_range"]) or FamilyConfig().mass_range,
            n_masses=rc["n_masses"],
            conditions=conditions,
        )

    @property
    def active(self) -> bool:
        return self.min_decay_rate > 0.0 or self.min_gain_margin_db > 0.0


class Slack(NamedTuple):
    """One requirement at one mass: ``channel`` None is the decay requirement (slack
    ``decay − min_decay_rate``), else the gain ``factor`` on that wrench channel (slack: the
    perturbed loop's decay rate, > 0 while it stays stable). Units: kg, 1/s."""

    mass: float
    channel: int | None
    factor: float
    value: float


def slacks(c: Constraints, gains: Gains) -> list[Slack]:
    """Every requirement's slack at every grid mass [1/s]: feasible when the decay slacks
    are ≥ 0 and the margin slacks > 0 (:func:`check`)."""
    loop = lin.closed_loop(conditions=c.conditions)
    out = []
    k = 10.0 ** (c.min_gain_margin_db / 20.0)
    for m in np.linspace(*c.mass_range, c.n_masses):
        m = float(m)
        z, _ = lin.trim(loop, m, gains)
        rho = float(np.max(np.abs(np.linalg.eigvals(np.asarray(lin.jacobian(loop, z, m, gains))))))
        out.append(Slack(m, None, 1.0, -math.log(rho) / loop.period - c.min_decay_rate))
        if c.min_gain_margin_db > 0.0:
            offset = lin.trim_wrench(loop, z, m, gains)
            for j in range(4):
                for f in (1.0 / k, k):
                    r = lin.channel_radius(loop, z, m, gains, offset, j, f)
                    out.append(Slack(m, j, f, -math.log(r) / loop.period))
    return out


def _feasible(s: list[Slack]) -> bool:
    return all(x.value >= 0.0 if x.channel is None else x.value > 0.0 for x in s)


def check(c: Constraints, gains: Gains) -> tuple[bool, dict]:
    """Whether ``gains`` are feasible, with the worst decay rate [1/s] over the grid and
    whether every channel's ±margin factors keep the loop stable."""
    s = slacks(c, gains)
    worst = min(x.value for x in s if x.channel is None) + c.min_decay_rate
    margin_ok = all(x.value > 0.0 for x in s if x.channel is not None)
    return _feasible(s), {"decay_rate_min": worst, "gain_margin_ok": margin_ok}


def slack_value_and_grad(c: Constraints, param, seed_gains: Gains, theta, s: Slack):
    """The slack ``s`` [1/s] at θ and its exact gradient with respect to θ
    (:func:`agriuav_jax.linearize.decay_rate`, forward mode)."""
    loop = lin.closed_loop(conditions=c.conditions)
    shift = c.min_decay_rate if s.channel is None else 0.0

    def f(th):
        g = param.gains(seed_gains, th)
        return lin.decay_rate(g, s.mass, loop, channel=s.channel, factor=s.factor) - shift

    return float(f(theta)), np.asarray(jax.jacfwd(f)(jnp.asarray(theta, jnp.float64)))


def restore(
    c: Constraints,
    param,
    seed_gains: Gains,
    theta0=None,
    *,
    target: float = 0.01,
    step: float = 0.1,
    max_iter: int = 60,
    active: int = 3,
    progress: Callable[[dict], None] | None = None,
) -> tuple[np.ndarray, list[dict]]:
    """Phase 1: climb from ``theta0`` (default the seed, θ = 0) into the feasible set.

    Maximises the smallest slack (:func:`slacks`) by projected gradient ascent within the
    parametrisation's bounds: each iteration differentiates the ``active`` smallest slacks
    (:func:`slack_value_and_grad`), steps by ``step`` (in θ, the log of the gains) along the
    normalised gradient of their soft minimum, and keeps the step only if the smallest slack
    grows (else the step halves). Ends when every slack is at least ``target`` [1/s] (a
    buffer, so the guarded tuning that follows does not start on the boundary).

    **Returns:** ``(theta, rows)``: the last accepted θ (feasible when the last row says
    so) and one row per iteration (``min_slack``, ``feasible``, ``step``).
    """
    theta = np.zeros(param.size) if theta0 is None else np.asarray(theta0, float)
    s = slacks(c, param.gains(seed_gains, jnp.asarray(theta)))
    low = min(x.value for x in s)
    rows = [{"iter": 0, "min_slack": low, "feasible": _feasible(s), "step": step}]
    for it in range(1, max_iter + 1):
        if low >= target:
            break
        worst = sorted(s, key=lambda x: x.value)[:active]
        vg = [slack_value_and_grad(c, param, seed_gains, theta, x) for x in worst]
        v = np.array([a for a, _ in vg])
        w = np.exp(-(v - v.min()) / max(1e-3, 0.5 * abs(v.min())))
        d = sum(wi * g for wi, (_, g) in zip(w / w.sum(), vg, strict=True))
        norm = float(np.linalg.norm(d))
        if not norm > 0.0:
            break
        while step > 1e-4:
            cand = np.asarray(param.clip(jnp.asarray(theta + step * d / norm)))
            s_new = slacks(c, param.gains(seed_gains, jnp.asarray(cand)))
            if min(x.value for x in s_new) > low:
                theta, s, low = cand, s_new, min(x.value for x in s_new)
                step = min(0.3, 1.5 * step)
                break
            step *= 0.5
        rows.append({"iter": it, "min_slack": low, "feasible": _feasible(s), "step": step})
        if progress is not None:
            progress(rows[-1])
        if step <= 1e-4:
            break
    return theta, rows
