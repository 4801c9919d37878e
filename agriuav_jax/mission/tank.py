"""The tank drains while it sprays (issue 30 §3, first part; docs/missions.md).

A sprayer's flow controller meters its liquid to a target **application rate** ``rate``
[L/ha] over its **swath** ``swath`` [m]: the flow is proportional to the ground speed,
``q = rate · swath · |v| / 10⁴`` [L/s] (10⁴ m² in a hectare), up to the pump's largest flow
``max_flow`` [L/min], and zero with the spray off. Uncapped, the volume sprayed over a
distance is ``rate · swath · distance / 10⁴``, whatever the speed profile.

The flow follows the mission's planned ground speed (the reference ``v(t)``), so the mass
history is a function of the mission alone, computed before the rollout, as
:class:`~agriuav_jax.model.mass.MassProfile` breakpoints: a tracking error moves where the liquid
lands, not how much leaves the tank. When the tank runs dry before the mission ends the
sortie ends there, and what is left of the planned area is reported.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..io import as_number
from ..model.mass import MassProfile
from .trajectory import PiecewiseJerk, advance

__all__ = ["Application", "Sortie", "drain"]

#: Square metres in a hectare.
_HA = 1.0e4


@dataclasses.dataclass(frozen=True)
class Application:
    """How the liquid is metered: ``rate`` [L/ha] the target application rate, ``swath``
    [m] the width one pass covers, ``max_flow`` [L/min] the pump's largest flow (``None``: no
    limit), ``density`` [kg/L] of the liquid (water-based mixtures: 1)."""

    rate: float
    swath: float
    max_flow: float | None = None
    density: float = 1.0

    def __post_init__(self):
        for name in ("rate", "swath", "max_flow", "density"):
            if name == "max_flow" and self.max_flow is None:
                continue
            value = as_number(getattr(self, name), f"spray.{name}")
            if not value > 0.0:
                raise ValueError(f"spray.{name} must be > 0, got {getattr(self, name)!r}")


@dataclasses.dataclass(frozen=True)
class Sortie:
    """What one sortie sprays.

    - ``profile``: the vehicle's mass [kg] over the sortie (:class:`MassProfile`, (K,)).
    - ``end`` [s]: when it ends (the mission's end, or the tank running dry).
    - ``dry``: whether the tank ran dry before the mission's end.
    - ``volume`` [L]: the liquid sprayed; ``sprayed_area``, ``planned_area``,
      ``remaining_area`` [m²]: swath × the distance flown with the spray on, by the end and
      over the whole mission, and what was not reached.
    - ``capped`` [-]: the share of the sprayed distance flown faster than the pump can
      follow (the rate there below target).
    - ``sorties``: tank fills flown (1 + the refills).
    """

    profile: MassProfile
    end: float
    dry: bool
    volume: float
    sprayed_area: float
    planned_area: float
    remaining_area: float
    capped: float
    sorties: int = 1


def _sample(ref: PiecewiseJerk, spray: np.ndarray, step: float):
    """Times (S,) [s] through the reference's pieces, at most ``step`` apart and on every
    piece boundary, with the ground speed (S,) [m/s] and the spray state (S,) there."""
    t0 = np.asarray(ref.t0)
    end = ref.duration
    bounds = t0[np.isfinite(t0)]
    times = [np.zeros(1)]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        n = max(1, math.ceil((b - a) / step))
        times.append(np.linspace(a, b, n + 1)[1:])
    t = np.concatenate(times) if end > 0.0 else np.zeros(1)
    piece = np.clip(np.searchsorted(t0, t, side="right") - 1, 0, len(t0) - 1)
    tau = t - t0[piece]
    p0, v0, a0, j = (np.asarray(x)[piece] for x in (ref.p0, ref.v0, ref.a0, ref.j))
    _, vel, _ = advance(p0, v0, a0, j, tau[:, None])
    return t, np.linalg.norm(vel, axis=1), spray[piece]


def drain(
    ref: PiecewiseJerk,
    spray,
    app: Application,
    liquid: float,
    dry_mass: float,
    step: float = 0.25,
    refills=(),
    refill_liquid: float | None = None,
) -> Sortie:
    """The sortie of reference ``ref`` with the spray on in its pieces ``spray`` (N,) bool
    (:func:`~agriuav_jax.mission.spray_pieces`), metered by ``app``,
    from ``liquid`` [L] in the tank on a vehicle of ``dry_mass`` [kg] without it, filled
    to ``refill_liquid`` [L] (default ``liquid``) at each time of ``refills`` [s] (piece
    boundaries of ``ref``, in increasing order: the mass steps up there).

    The flow is integrated by the trapezoid rule on a grid at most ``step`` [s] apart that
    holds every piece boundary (the speed is a quadratic in time on each piece: the
    uncapped volume is exact to the grid's error in the arc length, 1e-6 of it at 0.25 s).
    A tank that runs dry before a refill sprays nothing until it (that distance is not
    reached); one that runs dry after the last refill ends the sortie there.
    **Raises:** ``ValueError`` naming the argument that is out of range."""
    if not as_number(liquid, "liquid") > 0.0:
        raise ValueError(f"liquid must be > 0 L, got {liquid!r}")
    if not as_number(dry_mass, "dry_mass") > 0.0:
        raise ValueError(f"dry_mass must be > 0 kg, got {dry_mass!r}")
    if not as_number(step, "step") > 0.0:
        raise ValueError(f"step must be > 0, got {step!r}")
    spray = np.asarray(spray, bool)
    if spray.shape != np.asarray(ref.t0).shape:
        raise ValueError(
            f"spray must have one flag per piece {np.shape(ref.t0)}, got {spray.shape}"
        )
    t, speed, on = _sample(ref, spray, step)
    cuts = [int(np.searchsorted(t, r)) for r in refills]
    if any(c >= len(t) or abs(t[c] - r) > 1e-9 for c, r in zip(cuts, refills, strict=True)):
        raise ValueError(f"refills must be piece boundaries of the reference, got {refills!r}")
    if any(b <= a for a, b in zip(cuts[:-1], cuts[1:], strict=False)):
        raise ValueError(f"refills must increase, got {refills!r}")
    demand = app.rate * app.swath * speed / _HA  # [L/s]
    cap = math.inf if app.max_flow is None else app.max_flow / 60.0  # [L/s]
    flow = np.minimum(demand, cap)
    # the grid holds every piece boundary, so the interval from t[i] to t[i+1] lies in the
    # piece of t[i], whose spray state is on[i]
    on_iv, dt = on[:-1], np.diff(t)

    def integral(rate, a, b):  # over samples a..b
        iv = 0.5 * (rate[a + 1 : b + 1] + rate[a:b]) * dt[a:b] * on_iv[a:b]
        return np.concatenate([[0.0], np.cumsum(iv)])

    times, masses = [], []
    volume = reached = capped = planned = 0.0
    dry, end = False, float(t[-1])
    bounds = [0, *cuts, len(t) - 1]
    full = liquid if refill_liquid is None else as_number(refill_liquid, "refill_liquid")
    if not full > 0.0:
        raise ValueError(f"refill_liquid must be > 0 L, got {refill_liquid!r}")
    for n, (a, b) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
        last = n == len(bounds) - 2
        liquid = liquid if n == 0 else full
        used, dist = integral(flow, a, b), integral(speed, a, b)
        capped_dist = integral(speed * (demand > cap), a, b)
        tt = t[a : b + 1]
        planned += app.swath * dist[-1]
        if used[-1] > liquid * (1.0 + 1e-9):  # the tank runs dry in interval i: linear there
            i = int(np.searchsorted(used, liquid, side="left"))  # used[i-1] < liquid <= used[i]
            frac = (liquid - used[i - 1]) / (used[i] - used[i - 1])
            t_dry = float(tt[i - 1] + frac * (tt[i] - tt[i - 1]))
            reached += dist[i - 1] + frac * (dist[i] - dist[i - 1])
            capped += capped_dist[i - 1] + frac * (capped_dist[i] - capped_dist[i - 1])
            tt, used = np.append(tt[:i], t_dry), np.append(used[:i], liquid)
            if last:
                dry, end = True, t_dry
            else:  # empty until the refill
                tt, used = np.append(tt, t[b]), np.append(used, liquid)
        else:
            reached += dist[-1]
            capped += capped_dist[-1]
        volume += float(min(used[-1], liquid))
        times.append(tt)
        masses.append(dry_mass + app.density * np.maximum(liquid - used, 0.0))
    profile = MassProfile(
        np.asarray(np.concatenate(times), float), np.asarray(np.concatenate(masses), float)
    )
    return Sortie(
        profile=profile,
        end=end,
        dry=bool(dry),
        volume=volume,
        sprayed_area=float(app.swath * reached),
        planned_area=float(planned),
        remaining_area=float(planned - app.swath * reached),
        capped=float(capped / reached) if reached > 0.0 else 0.0,
        sorties=len(cuts) + 1,
    )
