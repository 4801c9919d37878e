"""Spraying a field end to end (issue 30; docs/spraying.md): the field's rows, a
trajectory the vehicle can fly, the tank draining while it sprays, one closed-loop
rollout, and where the liquid lands, with the applicators' metrics.

:func:`plan_field` turns a field (a polygon, the row angle, the spacing, the headland)
into the sortie: rows (:func:`~agriuav_jax.mission.coverage_rows`), a jerk-limited
trajectory (:func:`~agriuav_jax.mission.fly`, stop-and-turn or through turns at the speed
their radius allows; spray on along the rows and off in the crossings) and the tank's
mass history (:func:`~agriuav_jax.mission.drain`).
:func:`fly_field` flies it (:func:`~agriuav_jax.sim.rollout.simulate`) and lays the liquid
released between saved samples at the flown positions
(:func:`~agriuav_jax.mission.dose`), on a 1 m grid in the rows' frame.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..field.conditions import with_mean_wind
from ..model.mass import MassProfile, stack_profiles
from ..sim.rollout import SimConfig, Solution, batch_rollout, initial_state, simulate
from .budget import MIN_CELLS, Budget, sized
from .coverage import coverage_rows, headland_laps, rings
from .dose import Grid, Pattern, deposit, dose_metrics, effective_swath
from .settings import FieldMission
from .tank import Application, Sortie, drain
from .trajectory import fly, spray_pieces

__all__ = [
    "FieldMission",
    "Sortie",
    "SprayPlan",
    "SortieSetup",
    "SprayedField",
    "pattern_of",
    "plan_field",
    "mission_of_plan",
    "prepare",
    "release_volumes",
    "lay",
    "spray_state",
    "fly_field",
    "drift_guidance",
    "outcome",
    "sortie_metrics",
    "sortie_with_fill",
    "weather_draws",
    "sortie_draws",
    "fly_draws",
    "fly_draw",
    "sortie_step",
    "release_every",
    "RELEASE_S",
]

#: The time between two releases of the deposit [s]: the saved samples' spacing.
RELEASE_S = 0.1
#: The largest physics step a sortie is flown at [s] (docs/performance.md, "A spray
#: sortie's time"): under ``field`` the heavy sprayer's path at 2 ms stays within a micrometre
#: of 0.5 ms's (float64), where the loops' rates, not the step, set the flight software.
MAX_SORTIE_STEP = 2e-3


def release_every(dt: float) -> int:
    """The steps of ``dt`` [s] between two releases of the deposit (every :data:`RELEASE_S`,
    at least one step)."""
    return max(1, round(RELEASE_S / dt))


def sortie_step(conditions) -> float:
    """The physics step [s] a sortie under ``conditions`` is flown at (issue 50 §5): where
    the conditions set the loops' rates (``[rates]``: the flight software runs at its own
    rates whatever the step), the longest of :data:`MAX_SORTIE_STEP` and 1 ms that their
    periods allow (:func:`~agriuav_jax.field.conditions.schedule`); else 1 ms, the paper's,
    where the controller runs at every step and a longer one would slow it too."""
    from ..field.conditions import schedule

    if conditions.rates.attitude_hz is not None:
        for dt in (MAX_SORTIE_STEP, 1e-3):
            try:
                schedule(conditions, dt)
            except ValueError:
                continue
            return dt
    return 1e-3


@dataclasses.dataclass(frozen=True)
class SprayPlan:
    """A field's sortie before it is flown: ``rows`` (K, 2, 2) [m], ``waypoints`` (W, 3)
    [m], ``spray`` (W - 1,) per leg, the trajectory ``ref`` and its pieces' spray flags
    ``on``, the :class:`Sortie` (mass history, end, area), the ``speed`` (the rows' and the
    transits'), ``height`` and the ``liquid`` [L] at take-off, each leg's speed limit
    ``speeds`` (W - 1,) [m/s], and ``lead``: the waypoints before the first row's start
    (the headland laps', ``FieldMission.headland_passes``, and the lead-in's first point,
    ``FieldMission.lead_in``; 0 without either)."""

    rows: np.ndarray
    waypoints: np.ndarray
    spray: np.ndarray
    ref: object
    on: np.ndarray
    sortie: Sortie
    speed: float
    height: float
    liquid: float
    speeds: np.ndarray
    lead: int = 0


class SortieSetup(NamedTuple):
    """What a flight of a field mission needs before it flies (:func:`prepare`); a pytree.

    - ``plan``: the :class:`SprayPlan` (rows, waypoints, trajectory, the sortie's mass history);
    - ``config``: its :class:`~agriuav_jax.sim.rollout.SimConfig`, 2 s past the sortie's end;
    - ``wind`` (3,) [m/s]: the conditions' mean wind (the grid's margin for the drift);
    - ``grid``: the dose map's :class:`Grid`; ``field``, ``interior`` (ny, nx) bool: the
      cells inside the polygon, and inside it less the headland (where the metrics count);
    - ``rows``: the saved samples on the rows that the tracking metrics are taken over.
    """

    plan: SprayPlan
    config: SimConfig
    wind: np.ndarray
    grid: Grid
    field: np.ndarray
    interior: np.ndarray
    rows: dict


class SprayedField(NamedTuple):
    """A field sprayed (:func:`fly_field`): the sortie, its dose map and its metrics; a pytree.

    - ``plan``: the :class:`SprayPlan` flown; ``solution``: the rollout's
      :class:`~agriuav_jax.sim.rollout.Solution`;
    - ``grid``: the :class:`Grid`; ``dose`` (ny, nx) [L/ha]; ``field``, ``interior`` (ny, nx)
      bool;
    - ``metrics``: JSON-ready: CV, mean dose against target, under- and over-dosed shares of
      the interior, the liquid released [L] and outside the field [L] with its share, the
      effective swath [m], the sortie's time [s], liquid [L], sprayed and remaining area
      [m²], the tracking on the rows (largest |e_z| [m], cross-track RMSE [m]), diverged.
    """

    plan: SprayPlan
    solution: Solution
    grid: Grid
    dose: jax.Array
    field: np.ndarray
    interior: np.ndarray
    metrics: dict


def pattern_of(vehicle) -> Pattern:
    """The ground pattern of ``vehicle``'s ``[spray]`` (its ``spread``, ``along`` and
    ``settling``, each :class:`Pattern`'s default where the file gives none)."""
    base, spray = Pattern(), vehicle.spray
    pick = {k: getattr(spray, k, None) for k in ("spread", "along", "settling")}
    return Pattern(**{k: getattr(base, k) if v is None else v for k, v in pick.items()})


def drift_guidance(pattern: Pattern):
    """The flight software's drift compensation for the spray ``pattern``
    (:class:`~agriuav_jax.flight.drift_guidance.DriftGuidance` at its settling speed, the
    filter's defaults): what ``SimConfig.guidance`` takes (issue 50 §3)."""
    from ..flight.drift_guidance import DriftGuidance

    return DriftGuidance(settling=float(pattern.settling)).check()


def plan_field(vehicle, mission: FieldMission) -> SprayPlan:
    """The sortie of ``mission`` for ``vehicle`` (a :class:`~agriuav_jax.model.vehicle.Vehicle`
    with a ``[spray]``): its dry mass is the low end of its mass range, a full tank the
    rest (``LIQUID_DENSITY``). **Raises:** ``ValueError`` naming the field."""
    if vehicle.spray is None:
        raise ValueError(f"vehicle {vehicle.name} has no [spray]: it does not spray")
    mission.check()
    speed = mission.speed or vehicle.spray.speed
    height = mission.height or vehicle.spray.height
    if mission.waypoints is not None:  # a plan's path
        rows, lead = np.zeros((0, 2, 2)), 0
        waypoints, spray = np.asarray(mission.waypoints, float), np.asarray(mission.spray, bool)
        height = float(np.mean(waypoints[1:][spray, 2])) if spray.any() else height
    else:
        rows = coverage_rows(mission.shape(), mission.angle, mission.spacing, mission.headland)
        pts = np.concatenate([rows[:, 0], rows[:, 1]], axis=1).reshape(-1, 2)  # start, end
        spray = np.arange(len(pts) - 1) % 2 == 0  # the rows; the crossings off
        pts, spray, lead = _laps_first(mission, pts, spray)
        waypoints = np.column_stack([pts, np.full(len(pts), height)])
        if mission.lead_in:  # the first waypoint twice: a hold there, then the route
            waypoints, spray, lead = (
                np.vstack([waypoints[:1], waypoints]),
                np.r_[False, spray],
                lead + 1,
            )
    speeds = np.full(len(waypoints) - 1, float(speed))  # every leg at the one speed
    if mission.waypoints is not None and mission.speeds is not None:  # the plan's own
        legs = np.asarray(mission.speeds, float)
        speeds = np.where(np.isnan(legs), speed, legs)
    limits = dict(accel=mission.accel, jerk=mission.jerk, turn=mission.turn)
    tank = _tank(vehicle, mission)
    liquid = _liquid(vehicle, mission.fill)
    holds = None  # the plan's time at rest at each waypoint (loiters, delays), if any
    if mission.waypoints is not None and mission.holds is not None and np.any(mission.holds):
        holds = np.asarray(mission.holds, float)
    if mission.lead_in:
        holds = np.zeros(len(waypoints))
        holds[1] = float(mission.lead_in)
    dwell, refills, refill_at = holds, (), None
    if mission.refill is not None:
        waypoints, spray, speeds, dwell, refill_at = _with_refills(
            waypoints, spray, speeds, limits, tank, liquid, (height, speed), mission.refill,
            holds,
        )  # fmt: skip
    ref = fly(waypoints, speeds, spray=spray, dwell=dwell, **limits)
    on = spray_pieces(waypoints, spray, speeds, dwell=dwell, **limits)
    if refill_at is not None:  # the holds at home that refill (not the plan's loiters)
        refills = _refill_times(ref, waypoints, np.where(refill_at, dwell, 0.0))
    sortie = drain(ref, on, liquid=liquid, refills=refills, **tank)
    return SprayPlan(rows, waypoints, spray, ref, on, sortie, speed, height, liquid, speeds, lead)


def _laps_first(mission: FieldMission, pts, spray):
    """The rows' route ``pts`` (W, 2) [m] with its legs' ``spray`` (W − 1,) after the
    mission's headland laps (:func:`~agriuav_jax.mission.coverage.headland_laps`: spray on
    around each lap, off between laps and into the first row). **Returns:** the points,
    the flags and the number of points before the first row's start."""
    if not mission.headland_passes:
        return pts, spray, 0
    laps = headland_laps(mission.shape(), mission.spacing, mission.headland_passes)
    lap_pts = np.concatenate(laps)
    lap_on = np.concatenate([np.r_[np.ones(len(r) - 1, bool), False] for r in laps])
    return np.concatenate([lap_pts, pts]), np.concatenate([lap_on, spray]), len(lap_pts)


def _tank(vehicle, mission: FieldMission) -> dict:
    """The metering and the tank of ``mission`` on ``vehicle``: ``app``
    (:class:`~agriuav_jax.mission.Application`), ``dry_mass`` [kg] (the low end of its mass
    range) and ``refill_liquid`` [L] (a full tank: the rest of its range)."""
    from ..model.vehicle import LIQUID_DENSITY

    dry, full = vehicle.mass_range
    app = Application(
        rate=mission.rate,
        swath=mission.spacing,
        max_flow=vehicle.spray.flow_rate,
        density=LIQUID_DENSITY,
    )
    return dict(app=app, dry_mass=dry, refill_liquid=(full - dry) / LIQUID_DENSITY)


def _liquid(vehicle, fill: float) -> float:
    """The liquid [L] in ``vehicle``'s tank at ``fill`` of its capacity."""
    from ..model.vehicle import LIQUID_DENSITY

    dry, full = vehicle.mass_range
    return fill * (full - dry) / LIQUID_DENSITY


def sortie_with_fill(vehicle, mission: FieldMission, plan: SprayPlan, fill: float) -> Sortie:
    """The sortie of ``plan`` (planned for ``mission`` on ``vehicle``, without refills) with
    the tank at ``fill`` (0, 1] of its capacity at take-off: the same route and flow, its
    own mass history and end (:func:`~agriuav_jax.mission.drain`); what :func:`plan_field`
    would give with ``mission.fill = fill``, without planning the route again."""
    tank = _tank(vehicle, mission)
    return drain(
        plan.ref, plan.on, tank["app"], liquid=_liquid(vehicle, fill),
        dry_mass=tank["dry_mass"],
    )  # fmt: skip


#: The shortest a plan's sprayed legs may be over the ground, all together [m].
MIN_SPRAYED = 1.0

#: The most tank fills one mission may need with ``refill``.
MAX_SORTIES = 100


def _with_refills(waypoints, spray, speeds, limits, tank, liquid, transit, refill, holds=None):
    """The waypoints (W', 3), spray flags (W' - 1,), leg speeds (W' - 1,) [m/s], dwell (W',)
    [s] and which dwells are refills (W',) of a mission that flies home to land and refill
    each time the tank runs dry, then back to where it ran dry: each sortie is planned on its own
    (:func:`~agriuav_jax.mission.fly`, :func:`~agriuav_jax.mission.drain` with the tank it
    starts with), cut where it runs dry (on a sprayed leg, a straight line, which keeps its
    speed), and joined by the trip home (at the spraying height over home, down to 0 m,
    the refill, up again) and back, the spray off, at the ``transit = (height, speed)``;
    ``holds`` (W,) [s] the plan's own time at rest at each waypoint, kept (``None``: none)."""
    height, v = transit
    home_air, home_ground = np.array([0.0, 0.0, height]), np.zeros(3)
    pts, on = np.asarray(waypoints, float), np.asarray(spray, bool)
    legs = np.asarray(speeds, float)
    hold = None if holds is None else np.asarray(holds, float)
    out_pts, out_on, out_v, out_dwell, refill_at = [pts[:1]], [], [], [0.0], [False]
    fill = liquid
    for _ in range(MAX_SORTIES):
        ref = fly(pts, legs, spray=on, dwell=hold, **limits)
        flags = spray_pieces(pts, on, legs, dwell=hold, **limits)
        sortie = drain(ref, flags, tank["app"], liquid=fill, dry_mass=tank["dry_mass"])
        here = [0.0] * (len(pts) - 1) if hold is None else list(hold[1:])
        if not sortie.dry:
            out_pts.append(pts[1:])
            out_on.append(on)
            out_v.append(legs)
            out_dwell += here
            refill_at += [False] * len(here)
            whole = (np.concatenate(x) for x in (out_pts, out_on, out_v))
            return (*whole, np.asarray(out_dwell), np.asarray(refill_at))
        p_dry = np.asarray(ref(sortie.end)[0], float)
        k = _leg_of(pts, on, p_dry)
        trip = [p_dry, home_air, home_ground, home_air, p_dry]
        out_pts += [pts[1 : k + 1], np.asarray(trip)]
        out_on += [on[:k], [on[k], False, False, False, False]]
        out_v += [legs[:k], [legs[k], v, v, v, v]]
        out_dwell += here[:k] + [0.0, 0.0, float(refill), 0.0, 0.0]
        refill_at += [False] * k + [False, False, True, False, False]
        pts = np.concatenate([[p_dry], pts[k + 1 :]])
        on, legs = on[k:], legs[k:]
        hold = None if hold is None else np.concatenate([[0.0], hold[k + 1 :]])
        fill = tank["refill_liquid"]
    raise ValueError(f"FieldMission.refill: the field needs more than {MAX_SORTIES} tank fills")


def _leg_of(pts, on, p) -> int:
    """The sprayed leg (index of the waypoint it leaves) that holds the point ``p``."""
    best, k_best = math.inf, -1
    for k in np.flatnonzero(on):
        a, b = pts[k], pts[k + 1]
        d = b - a
        u = np.clip((p - a) @ d / max(d @ d, 1e-300), 0.0, 1.0)
        dist = float(np.linalg.norm(a + u * d - p))
        if dist < best:
            best, k_best = dist, int(k)
    return k_best


def _refill_times(ref, waypoints, dwell) -> tuple[float, ...]:
    """When each refill starts: the hold pieces of ``ref`` at the waypoints with a
    dwell."""
    t0, p0 = np.asarray(ref.t0), np.asarray(ref.p0)
    times = []
    for w in np.flatnonzero(np.asarray(dwell) > 0.0):
        gap = np.diff(t0)
        hold = (np.linalg.norm(p0[:-1] - waypoints[w], axis=1) < 1e-9) & (
            np.abs(gap - dwell[w]) < 1e-9
        )
        times += [float(t) for t in t0[:-1][hold]]
    return tuple(sorted(set(times)))


def mission_of_plan(path, headland: float = 0.0, rate: float = 20.0, fill: float = 1.0,
                    height: float | None = None, terrain: str | None = None):  # fmt: skip
    """A QGroundControl ``.plan`` file as a :class:`FieldMission`: its waypoints in flight
    order with the pump's state on the way to each (:attr:`~agriuav_jax.mission.plan.Plan.
    spray_mode`: its sprayer commands, else its survey's camera triggering, else along its
    survey's transects; the mission's ``switching``), the field its survey's polygon (the
    first survey's), the swath its transect spacing and the dose grid along its transect
    angle; its surveys flown at ``height`` [m] above home where given, its heights above the
    ``terrain`` (``"flat"``: :func:`~agriuav_jax.mission.plan.read_plan`). Without a survey, the
    field is the sprayed legs widened by half the spacing default (9 m) and that the swath.
    **Raises:** ``ValueError`` naming the plan's item and field, or a plan that never
    sprays."""
    from shapely.geometry import LineString, MultiLineString

    from .plan import read_plan

    plan = read_plan(path, survey_height=height, terrain=terrain)
    released = [e[2] for w in plan.waypoints for e in w.payload]
    if released:
        raise ValueError(
            f"{path}: mission.items[{released[0]}] releases or takes on a payload (DO_GRIPPER, "
            "DO_WINCH): a sprayer's mass is its tank's; fly it with 'agriuav simulate --plan'"
        )
    pts = plan.positions()
    spray = np.array([w.spray for w in plan.waypoints[1:]], bool)
    if not spray.any():
        raise ValueError(
            f"{path}: the plan never turns the sprayer on (no DO_SPRAYER or DO_SET_SERVO, no "
            "camera triggering and no survey)"
        )
    sprayed = float(sum(np.linalg.norm(pts[k + 1, :2] - pts[k, :2]) for k in np.flatnonzero(spray)))
    if sprayed < MIN_SPRAYED:
        raise ValueError(
            f"{path}: the plan's sprayed legs have no length ({sprayed:.3g} m over the ground in "
            f"all, under {MIN_SPRAYED:g} m: its waypoints lie at one point): nothing to spray"
        )
    first = int(np.flatnonzero(spray)[0])  # the first sprayed leg's direction, compass
    d = pts[first + 1] - pts[first]
    angle = float(np.degrees(np.arctan2(-d[1], d[0])))  # north-west to degrees towards east
    if plan.surveys:
        polygon, spacing = plan.surveys[0].polygon, plan.surveys[0].spacing
        angle = plan.surveys[0].angle  # QGroundControl's transect angle: compass degrees
    else:
        spacing = FieldMission.spacing
        legs = MultiLineString([LineString(pts[k : k + 2, :2]) for k in np.flatnonzero(spray)])
        hull = legs.buffer(spacing / 2.0, cap_style="flat", join_style="mitre").convex_hull
        polygon = np.asarray(hull.exterior.coords)[:-1]
    # the speed in force on the way to each waypoint (DO_CHANGE_SPEED); NaN: the default
    speeds = np.array([np.nan if w.speed is None else w.speed for w in plan.waypoints[1:]])
    return FieldMission(
        polygon=np.asarray(polygon, float), angle=angle, spacing=float(spacing), headland=headland,
        rate=rate, fill=fill, waypoints=pts, spray=spray, speeds=speeds,
        holds=np.array([w.hold for w in plan.waypoints], float), switching=plan.spray_mode,
        home=plan.home,
    )  # fmt: skip


def _grid(plan: SprayPlan, mission: FieldMission, pattern: Pattern, wind, cell: float) -> Grid:
    """A grid in the rows' frame over the field, with a margin for the footprint's tails
    (5 σ at 1.5 × the spraying height: room for the flown height's excursions) and the
    drift."""
    angle = -math.radians(mission.angle)  # compass degrees (towards east = -west) to NWU
    c, s = math.cos(angle), math.sin(angle)
    poly = np.concatenate(rings(mission.shape()))
    gx = c * poly[:, 0] + s * poly[:, 1]
    gy = -s * poly[:, 0] + c * poly[:, 1]
    drift = float(np.hypot(wind[0], wind[1])) * plan.height * 1.5 / pattern.settling
    margin = 5.0 * max(pattern.spread * plan.height * 1.5, pattern.along) + drift + cell
    lo = np.array([gx.min() - margin, gy.min() - margin])
    nx = math.ceil((gx.max() + margin - lo[0]) / cell)
    ny = math.ceil((gy.max() + margin - lo[1]) / cell)
    origin = (c * lo[0] - s * lo[1], s * lo[0] + c * lo[1])
    return Grid(origin=origin, angle=angle, cell=cell, shape=(ny, nx))


def _masks(grid: Grid, poly, headland: float) -> tuple[np.ndarray, np.ndarray]:
    """The cells (ny, nx) whose centres lie in the field ``poly`` (a shapely geometry, holes
    and parts included), and in its interior (less the headland)."""
    import shapely

    inner = poly.buffer(-headland, join_style="mitre") if headland > 0.0 else poly
    xy = grid.centres()
    field = shapely.contains_xy(poly, xy[..., 0], xy[..., 1])
    interior = shapely.contains_xy(inner, xy[..., 0], xy[..., 1])
    return np.asarray(field), np.asarray(interior)


def release_volumes(sol) -> jax.Array:
    """The liquid [L] released over each saved interval of a rollout ``sol`` (S,): what
    its mass lost to the next sample (``LIQUID_DENSITY``; a refill's gain is no release),
    0 for the last."""
    from ..model.vehicle import LIQUID_DENSITY

    mass = jnp.asarray(sol.mass)
    lost = jnp.maximum(mass[:-1] - mass[1:], 0.0)
    return jnp.concatenate([lost / LIQUID_DENSITY, jnp.zeros(1, mass.dtype)])


def lay(sol, grid: Grid, pattern: Pattern, wind) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The liquid of rollout ``sol`` on ``grid``: each saved interval's release laid at the
    flown position and velocity of its start, in the mean ``wind`` (3,) [m/s].
    **Returns:** ``(dose (ny, nx) [L/ha], beyond [L], released (S,) [L])``; traceable."""
    volume = release_volumes(sol)
    cells, beyond = deposit(
        grid, pattern, sol.state[:, 0:3], sol.state[:, 3:6], volume, jnp.asarray(wind)
    )
    return cells / grid.cell**2 * 1e4, beyond, volume


def prepare(vehicle, mission: FieldMission, conditions, pattern: Pattern, cell: float,
            dt: float, save_every: int, budget: Budget | None = None,
            guidance=None) -> SortieSetup:  # fmt: skip
    """What a flight of ``mission`` needs before it flies (:class:`SortieSetup`), under
    ``conditions``, with ``pattern`` on a ``cell`` [m] grid, ``dt`` [s] steps and a release
    every ``save_every`` steps, the flight software's ``guidance`` (``SimConfig.guidance``:
    ``None``, or drift compensation); its size checked first against ``budget``
    (:func:`~agriuav_jax.mission.budget.sized`)."""
    sized(vehicle, mission, conditions, pattern, cell, dt, save_every, budget=budget)
    plan = plan_field(vehicle, mission)
    period = save_every * dt
    T = math.ceil((plan.sortie.end + 2.0) / period) * period
    config = SimConfig(T=T, dt=dt, save_every=save_every, guidance=guidance)
    wind = np.asarray(conditions.wind.mean, float) if conditions.wind.on else np.zeros(3)
    grid = _grid(plan, mission, pattern, wind, cell)
    field, interior = _masks(grid, mission.shape(), mission.headland)
    if int(interior.sum()) < MIN_CELLS:  # the dose's mean and CV would be NaN
        raise ValueError(
            f"fly_field.cell {cell:g} m: the field less its headland covers "
            f"{int(interior.sum())} cells of the dose grid, and a dose map needs at least "
            f"{MIN_CELLS} (finer cells, a narrower headland or a larger field)"
        )
    rows = _rows_flown(plan, config)
    return SortieSetup(
        plan=plan, config=config, wind=wind, grid=grid, field=field, interior=interior, rows=rows
    )


def fly_field(
    vehicle,
    gains,
    mission: FieldMission,
    *,
    conditions=None,
    key=None,
    pattern: Pattern | None = None,
    cell: float = 1.0,
    dt: float | None = None,
    save_every: int | None = None,
    budget: Budget | None = None,
    drift_compensation: bool = False,
) -> SprayedField:
    """Fly ``mission`` with ``gains`` on ``vehicle`` under ``conditions`` (default ideal)
    and lay its liquid with ``pattern`` (default the vehicle's, :func:`pattern_of`) on a
    ``cell`` [m] grid (``save_every · dt`` [s] between releases; default steps of
    :func:`sortie_step` and a release every :data:`RELEASE_S`), within ``budget``
    (:func:`~agriuav_jax.mission.budget.sized`: refused before anything is planned when it
    is over). ``drift_compensation``: the flight software moves the route upwind by the
    drift its own wind estimate predicts (:func:`drift_guidance`; default off).

    **Returns:** the :class:`SprayedField`: the plan, the rollout, the dose map and its
    metrics."""
    from ..field.conditions import IDEAL

    conditions = IDEAL if conditions is None else conditions
    pattern = pattern_of(vehicle) if pattern is None else pattern
    dt = sortie_step(conditions) if dt is None else dt
    save_every = release_every(dt) if save_every is None else save_every
    guidance = drift_guidance(pattern) if drift_compensation else None
    setup = prepare(vehicle, mission, conditions, pattern, cell, dt, save_every, budget, guidance)
    plan = setup.plan
    sol = simulate(
        vehicle.params, gains, plan.sortie.profile, plan.ref, config=setup.config,
        conditions=conditions, key=key,
    )  # fmt: skip
    dose, m = outcome(sol, setup, mission.rate, pattern, setup.wind)
    m = {k: float(v) for k, v in m.items()}
    m["diverged"] = bool(m["diverged"])
    m.update(sortie_metrics(plan, pattern))
    return SprayedField(
        plan=plan, solution=sol, grid=setup.grid, dose=dose, field=setup.field,
        interior=setup.interior, metrics=m,
    )  # fmt: skip


def sortie_metrics(plan: SprayPlan, pattern: Pattern) -> dict:
    """What the plan alone sets (JSON-ready): the effective swath [m] of ``pattern`` at
    the plan's height, the sortie's time [s] and liquid [L], the tank at take-off [L],
    whether it ran dry, the sorties, the area sprayed and left [m²] and the share flown
    faster than the pump follows."""
    return dict(
        effective_swath_m=effective_swath(pattern, plan.height),
        time_s=plan.sortie.end,
        liquid_l=plan.sortie.volume,
        tank_l=plan.liquid,
        dry=plan.sortie.dry,
        sorties=plan.sortie.sorties,
        sprayed_area_m2=plan.sortie.sprayed_area,
        remaining_area_m2=plan.sortie.remaining_area,
        capped_share=plan.sortie.capped,
    )


def outcome(sol, setup: SortieSetup, rate: float, pattern: Pattern, wind) -> tuple[jax.Array, dict]:
    """Where a flown sortie's liquid landed and how well it tracked its rows; traceable
    (under ``vmap`` over rollouts and ``grad``).

    ``sol`` a :class:`~agriuav_jax.sim.rollout.Solution` of ``setup``'s plan (:func:`prepare`:
    its ``plan``, ``config``, ``grid`` and masks), ``rate`` [L/ha] the target, ``wind`` (3,)
    [m/s] the mean wind the droplets drift in. **Returns:** ``(dose (ny, nx) [L/ha],
    metrics)``, the metrics JAX scalars: :func:`~agriuav_jax.mission.dose_metrics`'s over
    the interior, and ``field_cv``, ``field_mean_vs_target``, ``field_under`` and
    ``field_over`` over the whole field (its headland included), ``released_l``,
    ``on_grid_l``, ``beyond_grid_l``, ``outside_field_l`` [L] and ``drift_share`` [-],
    ``max_ez_rows_m`` and ``cross_track_rmse_m`` [m] over the samples flown with the spray
    on, the whole sortie's height RMSE ``rmse_z_m`` [m], and ``diverged``."""
    grid, field = setup.grid, jnp.asarray(setup.field)
    dose, beyond, volume = lay(sol, grid, pattern, wind)
    cells = dose * grid.cell**2 / 1e4
    m = dose_metrics(dose, setup.interior, setup.field, rate)
    whole = dose_metrics(dose, setup.field, setup.field, rate)  # the headland included
    m.update({f"field_{k}": whole[k] for k in ("cv", "mean_vs_target", "under", "over")})
    released = jnp.sum(volume)
    outside = released - jnp.sum(jnp.where(field, cells, 0.0))
    m.update(_tracking(sol.state, setup.rows))
    m.update(
        released_l=released,
        on_grid_l=jnp.sum(cells),
        beyond_grid_l=beyond,
        outside_field_l=outside,
        drift_share=jnp.where(released > 0, outside / jnp.maximum(released, 1e-30), 0.0),
        rmse_z_m=sol.metrics.rmse[2],
        diverged=sol.metrics.diverged,
    )
    return dose, m


def spray_state(plan: SprayPlan, t) -> np.ndarray:
    """Whether the spray is on at times ``t`` (S,) [s] of the plan: its piece's flag."""
    t0 = np.asarray(plan.ref.t0)
    piece = np.clip(np.searchsorted(t0, np.asarray(t), side="right") - 1, 0, len(t0) - 1)
    return plan.on[piece]


def _rows_flown(plan: SprayPlan, config) -> dict:
    """The samples of a rollout of ``config`` that the plan flies with the spray on and
    moving (``sel`` (S,) bool), the reference positions there (``p`` (S, 3) [m]) and the
    horizontal unit vector across the track (``across`` (S, 2)): NumPy, computed once,
    before any tracing."""
    t = _saved_times(config)
    p, v, _ = (np.asarray(x, float) for x in jax.vmap(plan.ref)(jnp.asarray(t)))
    speed = np.linalg.norm(v[:, :2], axis=1)
    across = np.stack([-v[:, 1], v[:, 0]], 1) / np.maximum(speed, 1e-9)[:, None]
    return {"sel": spray_state(plan, t) & (speed > 1e-6), "p": p, "across": across}


def _tracking(state, rows: dict) -> dict:
    """The largest height error and the cross-track RMSE [m] of the flown ``state`` (S, 12)
    over the ``rows`` samples (:func:`_rows_flown`; 0 where there is none); traceable."""
    sel = rows["sel"]
    err = state[:, 0:3] - jnp.asarray(rows["p"], state.dtype)
    cross = jnp.sum(err[:, :2] * jnp.asarray(rows["across"], state.dtype), axis=1)
    n = max(int(sel.sum()), 1)
    return {
        "max_ez_rows_m": jnp.max(jnp.where(sel, jnp.abs(err[:, 2]), 0.0)),
        "cross_track_rmse_m": jnp.sqrt(jnp.sum(jnp.where(sel, cross**2, 0.0)) / n),
    }


def _saved_times(config) -> np.ndarray:
    """The sample times (S,) [s] of a rollout of ``config``, as the rollout computes its
    ``Solution.t`` (in the default float)."""
    dtype = jnp.result_type(float)
    return np.asarray(jnp.arange(config.n_saved, dtype=dtype) * (config.save_every * config.dt))


def weather_draws(seed: int, lo: int, hi: int, wind_max: float, fill_min: float) -> dict:
    """Draws ``[lo, hi)`` of a sortie's weather and tank: ``wind_speed`` uniform in
    [0, ``wind_max``] [m/s], ``wind_towards_deg`` uniform in [0, 360) (compass: 0 north, 90
    east) and ``fill`` uniform in [``fill_min``, 1] [-], each (hi − lo,); draw i from
    ``(seed, i)`` alone (so a draw does not depend on how the draws are chunked)."""
    out = {"wind_speed": [], "wind_towards_deg": [], "fill": []}
    for i in range(lo, hi):
        u = np.random.default_rng([seed, i]).random(3)
        out["wind_speed"].append(wind_max * u[0])
        out["wind_towards_deg"].append(360.0 * u[1])
        out["fill"].append(fill_min + (1.0 - fill_min) * u[2])
    return {k: np.asarray(v, float) for k, v in out.items()}


def sortie_draws(vehicle, mission: FieldMission, plan: SprayPlan, seed: int, lo: int, hi: int,
                 wind_max: float, fill_min: float, knots: int = 0):  # fmt: skip
    """Draws ``[lo, hi)`` of ``seed`` flown on ``plan``'s route: their weather and fill
    (:func:`weather_draws`), each fill's :class:`Sortie` (:func:`sortie_with_fill`) and
    their mass histories padded to one number of knots (the most of them, at least
    ``knots``) and stacked: ``(draws, profiles (hi − lo, K), sorties)``. The one chain the
    spray campaign and the deposit tuner both draw through."""
    d = weather_draws(seed, lo, hi, wind_max, fill_min)
    sorties = [sortie_with_fill(vehicle, mission, plan, float(f)) for f in d["fill"]]
    profiles = [x.profile for x in sorties]
    k = max([knots] + [p.num_breakpoints for p in profiles])
    return d, stack_profiles([p.padded(k) for p in profiles]), sorties


def _heading(towards_deg):
    """Compass degrees (towards east from north) as the local frame's heading [rad] (from
    +x, north, counterclockwise towards +y, west)."""
    return -jnp.deg2rad(towards_deg)


def fly_draw(setup, params, gains, conditions, pattern: Pattern, rate: float,
             times, masses, speed, towards, key_data, reference=None,
             ) -> tuple[jax.Array, dict]:  # fmt: skip
    """One sortie of ``setup``'s plan (:func:`prepare`) in one draw's weather, and where its
    liquid landed (:func:`outcome`); traceable, and ``vmap``-able over the draws.

    The draw: its mass history ``times``, ``masses`` (K,) [s, kg] (the plan's route with its
    fill, :func:`sortie_with_fill`), the mean wind's ``speed`` [m/s] and compass heading
    ``towards`` [deg] (``conditions``' mean wind replaced; where they have turbulence, its
    ``w20`` is the drawn speed: light air, light turbulence), and the noise key's data
    ``key_data``; ``reference`` the route flown where it is not the plan's (``t -> (p, v,
    a)``: the plan moved by its parameters, :func:`~agriuav_jax.mission.plan_params.
    shifted`). **Returns:** ``(dose (ny, nx) [L/ha], metrics)`` as :func:`outcome`."""
    reference = setup.plan.ref if reference is None else reference
    x0 = initial_state(reference, jnp.result_type(float))
    cond = with_mean_wind(conditions, speed, _heading(towards))
    if conditions.wind.turbulence != "none":
        cond = dataclasses.replace(cond, wind=dataclasses.replace(cond.wind, w20=speed))
    key = jax.random.wrap_key_data(key_data)
    prof = MassProfile(times[None], masses[None])
    sol = batch_rollout(params, gains, prof, reference, x0, setup.config, cond, key[None])
    sol = jax.tree.map(lambda x: x[0], sol)
    mean = cond.wind.mean
    drift = jnp.stack([mean[0], mean[1], jnp.zeros_like(speed)])  # horizontal: the drift
    return outcome(sol, setup, rate, pattern, drift)


def fly_draws(setup, params, gains, conditions, pattern: Pattern, rate: float, draws,
              per_draw: Callable | None = None):  # fmt: skip
    """:func:`fly_draw` mapped (``vmap``) over ``draws`` = ``(times, masses)`` (n, K) [s, kg],
    ``speed``, ``towards`` (n,) [m/s, deg] and the noise keys' data (n, 2). ``per_draw(dose,
    metrics)`` is applied to each draw's outcome inside the map (default: both kept, dose
    (n, ny, nx) [L/ha] and metrics (n,))."""

    def one(times, masses, speed, towards, key_data):
        out = fly_draw(
            setup, params, gains, conditions, pattern, rate, times, masses, speed, towards,
            key_data,
        )  # fmt: skip
        return out if per_draw is None else per_draw(*out)

    return jax.vmap(one)(*draws)
