"""What a spray job will cost, estimated from its inputs before any of it is planned,
compiled or flown (issue 51 §1; docs/spraying.md, "Limits"), checked against limits, and
whether a sprayer can fly it at all (:func:`sized`: the spacing against the pattern's
swath, the field's reach from home, enough grid cells to measure a dose on).

:func:`estimate` gives, from the field's geometry, the spacing, the speed, the tank and
the grid's cell alone (no row is cut, no trajectory planned):

- the dose grid's shape and cells (the field's extent along and across the rows, plus the
  footprint's and the drift's margin of :func:`~agriuav_jax.mission.spraying.prepare`);
- the rows (the extent across the rows over the spacing, each split once per hole or part
  it may meet) and the waypoints (two per row, or a plan's own);
- the flight: the path (the rows' length and the crossings, or a plan's legs), flown at
  the speed with a stop at each waypoint, the tank's fills and their trips home; its steps
  of ``dt`` and its saved samples;
- the memory [bytes] of its largest arrays: the deposit's weights (two per saved sample
  and grid line), the grid's maps and the saved trajectory.

:class:`Budget` holds the limits, whose defaults fit this project's 2-core, 24 GiB
machine (docs/performance.md: a 55 ha job of 16.8 million steps and a 784 × 784 grid
flies in 111 s in 5 GiB); :func:`check` refuses an estimate over any of them with a
``ValueError`` that says what was asked, what it costs, and which limit (``Budget.<name>``,
the CLI's ``--max-...``) to raise.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..io import as_number
from .coverage import rings
from .dose import Pattern, effective_swath
from .settings import FieldMission

__all__ = [
    "Budget",
    "Estimate",
    "estimate",
    "check",
    "sized",
    "within_limits",
    "capped",
    "speed_warning",
]

#: The widest row spacing, as a multiple of the pattern's effective swath at the spraying
#: height (a camera survey's spacing, 4.5 times a sprayer's swath, is flown as it is).
SWATH_FACTOR = 10.0
#: The most passes a row spacing may lay over each strip (its effective swath over it).
OVERLAP_MAX = 100.0
#: The farthest a field may reach from home [m]: an agricultural multicopter's radio and
#: endurance range, several times over.
MAX_REACH = 50_000.0

#: The fewest dose-grid cells the field's interior must cover for its metrics to mean
#: anything (a CV over fewer is noise, over none NaN).
MIN_CELLS = 16


#: float32 [bytes].
_F32 = 4
#: The floats a saved sample carries (state, reference, mass, rotor speeds, estimates...).
_SAMPLE_FLOATS = 48


@dataclasses.dataclass(frozen=True)
class Budget:
    """The limits of a job (module docstring): ``max_cells`` of the dose grid,
    ``max_waypoints`` of the route, ``max_steps`` of the rollout (of ``dt``, all sorties of
    a Monte-Carlo together) and ``max_memory_gib`` [GiB] of its largest arrays."""

    max_cells: float = 5e7
    max_waypoints: int = 50_000
    max_steps: float = 2e8
    max_memory_gib: float = 8.0

    def check(self) -> Budget:
        """Itself, or ``ValueError`` naming the limit that is not > 0."""
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not as_number(v, f"Budget.{f.name}") > 0.0:
                raise ValueError(f"Budget.{f.name} must be > 0, got {v!r}")
        return self


@dataclasses.dataclass(frozen=True)
class Estimate:
    """A job's size (module docstring): ``grid`` ``(ny, nx)``, ``cells``, ``rows``,
    ``waypoints``, ``flight_s`` [s], ``fills``, ``steps``, ``samples`` and ``memory``
    [bytes]; ``sorties`` the Monte-Carlo's (1 for one job)."""

    grid: tuple[int, int]
    cells: float
    rows: float
    waypoints: float
    flight_s: float
    fills: float
    steps: float
    samples: float
    memory: float
    sorties: int = 1


def _extent(mission: FieldMission) -> tuple[float, float, int, np.ndarray]:
    """The field's extent along and across its rows [m], its holes and parts beyond the
    first (each may split a row once more), and its corners (M, 2) [m]."""
    every = rings(mission.shape())
    corners = np.concatenate(every)
    a = math.radians(as_number(mission.angle, "FieldMission.angle"))
    along = corners @ np.array([math.cos(a), -math.sin(a)])
    across = corners @ np.array([math.sin(a), math.cos(a)])
    return float(np.ptp(along)), float(np.ptp(across)), len(every), corners


def estimate(mission: FieldMission, *, height: float, speed: float, spread: float,
             along: float, settling: float, wind: float, cell: float, tank_l: float,
             dt: float, save_every: int, sorties: int = 1) -> Estimate:  # fmt: skip
    """The size of ``mission`` flown at ``height`` [m] and ``speed`` [m/s] with the pattern
    ``spread`` [-], ``along`` [m], ``settling`` [m/s] in a mean ``wind`` [m/s], its dose on
    ``cell`` [m] cells, a tank of ``tank_l`` [L], steps of ``dt`` [s], a sample every
    ``save_every``, ``sorties`` of them (a Monte-Carlo). NumPy arithmetic on the inputs
    only: instant whatever they ask (module docstring)."""
    length, width, pieces, corners = _extent(mission)
    margin = 5.0 * max(spread * height * 1.5, along) + wind * height * 1.5 / settling + cell
    ny = (width + 2.0 * margin) / cell
    nx = (length + 2.0 * margin) / cell
    cells = nx * ny
    reach = float(np.max(np.linalg.norm(corners, axis=1)))  # the farthest corner from home
    if mission.waypoints is not None:
        pts = np.asarray(mission.waypoints, float)
        rows = float(np.sum(mission.spray)) if mission.spray is not None else 0.0
        waypoints = float(len(pts))
        path = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
        holds = float(np.sum(mission.holds)) if mission.holds is not None else 0.0
        sprayed = path
    else:
        rows = max(1.0, width / mission.spacing) * pieces
        waypoints = 2.0 * rows
        sprayed = rows / pieces * length
        path, holds = sprayed + width + 2.0 * reach, float(mission.lead_in)
        if mission.headland_passes:  # each lap at most the boundary's length, a stop a corner
            laps = float(mission.headland_passes)
            sprayed += laps * float(mission.shape().length)
            path += laps * float(mission.shape().length)
            waypoints += laps * (len(corners) + 1.0)
    area = sprayed * mission.spacing
    needed = area * mission.rate / 1e4 / tank_l if tank_l > 0 else 1.0  # tank fills
    fills = 1.0 if mission.refill is None else max(1.0, float(np.ceil(needed)))
    stop = speed / mission.accel + mission.accel / mission.jerk  # a rest-to-rest leg's extra
    flight = path / speed + waypoints * stop + holds
    flight += (fills - 1.0) * (2.0 * reach / speed + as_number(mission.refill or 0.0, "refill"))
    steps = flight / dt * sorties
    samples = steps / save_every
    memory = _F32 * (2.0 * samples * (nx + ny) + 4.0 * cells * sorties + samples * _SAMPLE_FLOATS)
    return Estimate((math.ceil(ny), math.ceil(nx)), cells, rows, waypoints, flight, fills,
                    steps, samples, memory, sorties)  # fmt: skip


def _count(x: float) -> str:
    return f"{x:,.0f}" if x < 1e7 else f"{x:.2g}"


def _bytes(b: float) -> str:
    for unit, size in (("TiB", 2**40), ("GiB", 2**30), ("MiB", 2**20)):
        if b >= size:
            return f"{b / size:.3g} {unit}"
    return f"{b / 2**10:.3g} KiB"


def check(e: Estimate, budget: Budget, asked: dict[str, str]) -> Estimate:
    """``e``, or a ``ValueError`` for the first limit of ``budget`` it is over, saying what
    was asked (``asked``: the settings that set each size, ``{"cells": "fly_field.cell 1e-04
    m", ...}``), what it costs and which limit to raise."""
    budget.check()
    ny, nx = e.grid
    over = [
        (e.cells > budget.max_cells, "cells",
         f"a {_count(ny)} × {_count(nx)} grid ({e.cells:.2g} cells, "
         f"{_bytes(_F32 * e.cells)} a map)", f"{budget.max_cells:.2g} cells", "max_cells"),
        (e.waypoints > budget.max_waypoints, "waypoints",
         f"{_count(e.rows)} rows and {_count(e.waypoints)} waypoints",
         f"{budget.max_waypoints:,} waypoints", "max_waypoints"),
        (e.steps > budget.max_steps, "steps",
         f"{e.flight_s / 3600:.3g} h of flight{' per sortie' if e.sorties > 1 else ''}"
         f"{f', {e.sorties} sorties' if e.sorties > 1 else ''} ({e.steps:.2g} steps)",
         f"{budget.max_steps:.2g} steps", "max_steps"),
        (e.memory > budget.max_memory_gib * 2**30, "memory",
         f"about {_bytes(e.memory)} of arrays", f"{budget.max_memory_gib:g} GiB",
         "max_memory_gib"),
    ]  # fmt: skip
    for bad, key, cost, limit, name in over:
        if bad:
            raise ValueError(
                f"{asked.get(key, 'the job')} asks for {cost}; the limit is {limit} (Budget.{name})"
            )
    return e


def within_limits(limits, heights, speeds, where: str, items=None) -> tuple[np.ndarray, list[int]]:
    """A path's ``speeds`` (L,) [m/s] capped at ``limits.speed`` (a vehicle's
    :class:`~agriuav_jax.model.vehicle.Limits`; NaN, a default speed, kept) and the indices
    of the legs capped; ``heights`` (W,) [m above home] checked against ``limits.ceiling``.
    **Raises:** ``ValueError`` naming the first waypoint over the ceiling: ``where[item]``
    (``items`` (W,) the plan's item of each), else ``where``'s waypoint ``k``."""
    z = np.asarray(heights, float)
    over = np.flatnonzero(z > limits.ceiling)
    if over.size:
        k = int(over[0])
        name = f"{where}[{int(items[k])}]" if items is not None else f"{where}'s waypoint {k}"
        raise ValueError(
            f"{name} is {z[k]:.6g} m above home, over the vehicle's ceiling "
            f"limits.ceiling {limits.ceiling:g} m (a vehicle file's [limits] raises it)"
        )
    v = np.asarray(speeds, float)
    fast = np.flatnonzero(v > limits.speed)  # NaN compares False: kept
    return np.where(v > limits.speed, limits.speed, v), [int(k) for k in fast]


def capped(vehicle, mission: FieldMission) -> tuple[FieldMission, str | None]:
    """``mission`` with its plan's leg speeds (``FieldMission.speeds``) capped at
    ``vehicle.limits.speed`` (:func:`within_limits`), and the warning a user is shown
    (``None``: nothing capped). **Raises:** ``ValueError`` for a height over the ceiling."""
    if mission.waypoints is None:
        return mission, None
    speeds = (
        mission.speeds
        if mission.speeds is not None
        else np.full(len(mission.waypoints) - 1, np.nan)
    )
    v, fast = within_limits(vehicle.limits, np.asarray(mission.waypoints)[:, 2], speeds, "the plan")
    if not fast:
        return mission, None
    top = float(np.nanmax(np.asarray(speeds, float)[fast]))
    return dataclasses.replace(mission, speeds=v), speed_warning(vehicle, len(fast), top)


def speed_warning(vehicle, legs: int, top: float) -> str:
    """The line a user is shown when ``legs`` of a plan's legs, asking up to ``top`` [m/s],
    are capped at ``vehicle.limits.speed``."""
    limit = vehicle.limits.speed
    return (
        f"warning: {legs} of the plan's legs ask up to {top:g} m/s, over vehicle "
        f"{vehicle.name}'s limits.speed {limit:g} m/s: flown at {limit:g} m/s"
    )


def _envelope(vehicle, mission: FieldMission, height: float, speed: float) -> None:
    """``ValueError`` for a job outside ``vehicle.limits``: the rows' ``height`` [m] or a
    plan's waypoints over the ceiling, the ``speed`` [m/s] or a plan's legs over the speed
    (:func:`capped` caps those first where a warning is wanted instead)."""
    limits = vehicle.limits
    if mission.waypoints is None and height > limits.ceiling:
        raise ValueError(
            f"FieldMission.height {height:g} m is over vehicle {vehicle.name}'s ceiling "
            f"limits.ceiling {limits.ceiling:g} m"
        )
    speeds = [speed] if mission.speeds is None else [speed, *np.asarray(mission.speeds, float)]
    if mission.waypoints is not None:
        within_limits(limits, np.asarray(mission.waypoints)[:, 2], [], "the plan")
    top = float(np.nanmax(speeds))
    if top > limits.speed:
        raise ValueError(
            f"the job flies at {top:g} m/s, over vehicle {vehicle.name}'s limits.speed "
            f"{limits.speed:g} m/s (budget.capped caps a plan's legs)"
        )


def _tank_liquid(vehicle) -> float:
    """A full tank of ``vehicle`` [L]: its mass range over the liquid's density."""
    from ..model.vehicle import LIQUID_DENSITY

    dry, full = vehicle.mass_range
    return (full - dry) / LIQUID_DENSITY


def sized(vehicle, mission: FieldMission, conditions, pattern: Pattern, cell: float,
          dt: float, save_every: int, sorties: int = 1, budget: Budget | None = None,
          ) -> Estimate:  # fmt: skip
    """The size of ``sorties`` flights of ``mission`` (the arguments of
    :func:`~agriuav_jax.mission.spraying.prepare`) before
    any is planned (:func:`~agriuav_jax.mission.budget.estimate`), checked against
    ``budget`` (default :class:`~agriuav_jax.mission.budget.Budget`'s limits).
    **Raises:** ``ValueError`` saying what was asked, what it costs and the limit."""
    if vehicle.spray is None:
        raise ValueError(f"vehicle {vehicle.name} has no [spray]: it does not spray")
    mission.check()
    pattern.check()
    if not (as_number(cell, "fly_field.cell") > 0.0 and math.isfinite(cell)):
        raise ValueError(f"fly_field.cell must be a finite size > 0 m, got {cell!r}")
    height = mission.height or vehicle.spray.height
    speed = mission.speed or vehicle.spray.speed
    _envelope(vehicle, mission, height, speed)
    wind = (
        float(np.hypot(*np.asarray(conditions.wind.mean, float)[:2])) if conditions.wind.on else 0.0
    )
    e = estimate(
        mission, height=height, speed=speed, spread=pattern.spread, along=pattern.along,
        settling=pattern.settling, wind=wind, cell=cell, tank_l=_tank_liquid(vehicle), dt=dt,
        save_every=save_every, sorties=sorties,
    )  # fmt: skip
    swath = effective_swath(pattern, height)
    if mission.spacing < swath / OVERLAP_MAX:
        raise ValueError(
            f"FieldMission.spacing {mission.spacing:g} m is under 1/{OVERLAP_MAX:g} of the "
            f"pattern's effective swath ({swath:.3g} m at {height:g} m): {OVERLAP_MAX:g} passes "
            "over every strip (a survey's spacing, or --spacing, in metres?)"
        )
    if mission.spacing > SWATH_FACTOR * swath:
        raise ValueError(
            f"FieldMission.spacing {mission.spacing:g} m is over {SWATH_FACTOR:g} times the "
            f"pattern's effective swath ({swath:.3g} m at {height:g} m): the rows would leave "
            "the field bare between them"
        )
    shape = mission.shape()
    reach = max(float(np.max(np.linalg.norm(r, axis=1))) for r in rings(shape))
    if reach > MAX_REACH:
        raise ValueError(
            f"the field reaches {reach / 1e3:.4g} km from home, over the {MAX_REACH / 1e3:g} km "
            "a sprayer flies out: is the home (FieldMission.home) the field's?"
        )
    inner = shape.buffer(-mission.headland, join_style="mitre") if mission.headland else shape
    if inner.is_empty or inner.area <= 0.0:  # coverage_rows' own words, said before the work
        raise ValueError(f"field.headland {float(mission.headland)} m leaves no field to spray")
    if inner.area < MIN_CELLS * cell**2:  # the dose's mean and CV would be NaN
        raise ValueError(
            f"fly_field.cell {cell:g} m: the field less its headland ({inner.area:.4g} m²) "
            f"covers under {MIN_CELLS} cells of the dose grid, the fewest a dose map is "
            "measured on (finer cells, a narrower headland or a larger field)"
        )
    field = f"a {e.grid[1] * cell:.4g} × {e.grid[0] * cell:.4g} m field with its margins"
    route = (f"the plan's {e.waypoints:,.0f} waypoints" if mission.waypoints is not None else
             f"FieldMission.spacing {mission.spacing:g} m")  # fmt: skip
    asked = {
        "cells": f"fly_field.cell {cell:g} m on {field}",
        "waypoints": route,
        "steps": "the route",
        "memory": f"the job ({field}, {e.samples:.2g} samples)",
    }
    return check(e, Budget() if budget is None else budget, asked)
