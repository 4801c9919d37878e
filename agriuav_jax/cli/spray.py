"""``agriuav spray``: spray a field end to end: its rows, a trajectory the vehicle can fly,
the tank draining while it sprays, one closed-loop rollout and the dose on the ground."""

from __future__ import annotations

import dataclasses
import re
import sys
import time
from pathlib import Path

from ..mission.settings import FieldMission, SprayWeather, defaults
from ..mission.trajectory import TURNS
from ._common import (
    add_conditions,
    add_controller,
    add_distributed,
    conditions_of,
    gains_of,
    join_distributed,
    nonneg_float,
    nonneg_int,
    out_path,
    positive_float,
    positive_int,
    vehicle_of,
)

#: The field's and the weather's defaults, as the library writes them (mission.settings).
FIELD = defaults(FieldMission)
WEATHER = SprayWeather()


def _field_size(text: str) -> tuple[float, float]:
    """``WxL`` [m] as (width, length); argparse's error otherwise."""
    import argparse

    m = re.fullmatch(r"\s*([0-9.eE+]+)\s*[xX]\s*([0-9.eE+]+)\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(
            f"--field must be WxL in metres (e.g. 200x100), got {text!r}"
        )
    try:
        w, length = float(m.group(1)), float(m.group(2))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--field must be WxL in metres, got {text!r}") from None
    if not (w > 0 and length > 0 and w < 1e5 and length < 1e5):
        raise argparse.ArgumentTypeError(f"--field sides must be in (0, 1e5) m, got {text!r}")
    return w, length


def _add_monte_carlo(s) -> None:
    """``--n`` and the options of a Monte-Carlo over winds and fills."""
    mc = s.add_argument_group(
        "Monte-Carlo (--n)",
        "N sorties, draw i from (--seed, i): the mean wind's speed uniform in [0, --wind-max] "
        "and its heading in [0, 360) deg, the turbulence (its intensity set by the speed, "
        "where --conditions has turbulence) and the fill at take-off in [--fill-min, 1]; "
        "in chunks that --resume finishes. Writes DIR/summary.json (statistics of every "
        "metric), DIR/draws.csv (one row per sortie), DIR/mean_dose.npz, DIR/run.json and "
        "DIR/spray_montecarlo.png (docs/spraying.md). Needs --conditions with a [wind] "
        "(e.g. field); not with --refill.",
    )
    mc.add_argument("--n", type=positive_int("--n"), default=None, help="number of sorties, >= 1")
    mc.add_argument(
        "--wind-max",
        type=nonneg_float("--wind-max"),
        default=WEATHER.wind_max,
        help=f"largest mean wind drawn [m/s] ({WEATHER.wind_max:g})",
    )
    mc.add_argument(
        "--fill-min",
        type=positive_float("--fill-min"),
        default=WEATHER.fill_min,
        help="emptiest tank at take-off drawn, (0, 1] (default 1: every sortie takes off "
        "full, so the draws are the weather's; below 1 a tank may run dry before the field "
        "is done, and the area left counts as under-dosed)",
    )
    mc.add_argument(
        "--chunk",
        type=positive_int("--chunk"),
        default=16,
        help="sorties per compiled call, >= 1 (memory grows with it; 16)",
    )
    mc.add_argument(
        "--resume",
        action="store_true",
        help="finish an interrupted --n run in --out: same arguments required",
    )
    add_distributed(mc)


def _home(text: str) -> tuple[float, float, float]:
    """``LAT,LON[,ALT]`` [deg, deg, m AMSL] as (lat, lon, alt); argparse's error otherwise."""
    import argparse
    import math

    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) == 2:
        v.append(0.0)
    if not (len(v) == 3 and all(math.isfinite(x) for x in v)
            and -90 <= v[0] <= 90 and -180 <= v[1] <= 180):  # fmt: skip
        raise argparse.ArgumentTypeError(
            f"--home must be LAT,LON[,ALT] in [-90, 90] and [-180, 180] deg, got {text!r}"
        )
    return v[0], v[1], v[2]


def _add_where(s) -> None:
    """Where to spray: ``--field WxL``, ``--field-file F`` or ``--plan F.plan`` (one of
    them; a ``--plan`` may take its field from a ``--field-file``)."""
    where = s.add_mutually_exclusive_group()
    where.add_argument(
        "--field",
        type=_field_size,
        metavar="WxL",
        help="a W (east) by L (north) [m] rectangle from home, e.g. 200x100",
    )
    s.add_argument(
        "--field-file",
        type=Path,
        metavar="F",
        help="a field boundary from farm software: GeoJSON (fiboa too), Shapefile, "
        "GeoPackage, KML (GDAL); holes and multipolygons kept, the rows split around them; "
        "the local frame at --home, else at the boundary's first vertex; with --plan, the "
        "field the plan's flight is judged on (docs/missions.md)",
    )
    s.add_argument(
        "--feature",
        default=None,
        metavar="ID",
        help="with --field-file: the feature that is the field, by its id attribute (fiboa's "
        "id; a KML placemark's name), else its feature id (default: the file's only polygon)",
    )
    where.add_argument(
        "--plan",
        type=Path,
        metavar="F.plan",
        help="a QGroundControl plan: its waypoints flown with the sprayer's state it sets "
        "(DO_SPRAYER/DO_SET_SERVO; a survey without them: the pump on its camera triggering, "
        "or along its transects) and each leg at the speed it sets (DO_CHANGE_SPEED; "
        "the vehicle's [spray] speed before the first), the field and swath of its survey "
        "(docs/missions.md); --angle and --spacing are the survey's",
    )
    s.add_argument(
        "--home",
        type=_home,
        default=None,
        metavar="LAT,LON[,ALT]",
        help="where a --field's home is on the Earth [deg, deg, m AMSL] (a --field-file's "
        "local origin, default its first vertex): the job is then "
        "also written back as DIR/mission.plan (a --plan's home is its own)",
    )


def _add_limits(s) -> None:
    """The job's limits (:class:`~agriuav_jax.mission.budget.Budget`), checked before the
    work starts, and ``--yes`` for a long Monte-Carlo."""
    from ..mission.budget import Budget

    b = Budget()
    lim = s.add_argument_group(
        "limits",
        "what the job may cost, estimated from its inputs before anything is planned, "
        "compiled or flown (docs/spraying.md, 'Limits'); raise one to run a bigger job",
    )
    for flag, kind, default, what in (
        ("--max-cells", positive_float, b.max_cells, f"cells of the dose grid ({b.max_cells:.2g})"),
        ("--max-waypoints", positive_int, b.max_waypoints,
         f"waypoints of the route ({b.max_waypoints:,})"),
        ("--max-steps", positive_float, b.max_steps,
         f"rollout steps, every sortie together ({b.max_steps:.2g})"),
        ("--max-memory", positive_float, b.max_memory_gib,
         f"memory of the largest arrays [GiB] ({b.max_memory_gib:g})"),
    ):  # fmt: skip
        metavar = "GIB" if flag == "--max-memory" else None
        lim.add_argument(flag, type=kind(flag), default=default, metavar=metavar, help=what)
    lim.add_argument(
        "--yes",
        action="store_true",
        help=f"start a --n run estimated to take more than {LONG_RUN_H:g} h",
    )


def _add_step(s) -> None:
    """``--dt``: the sortie's physics step (:func:`~agriuav_jax.mission.spraying.sortie_step`)."""
    s.add_argument(
        "--dt",
        type=positive_float("--dt"),
        default=None,
        metavar="SECONDS",
        help="the physics step [s], at most 0.1 (default: 2 ms where the conditions set the "
        "loops' rates, as field does, else 1 ms; docs/performance.md, 'A spray sortie's "
        "time'); the liquid is laid every 0.1 s whatever the step",
    )


def _step_of(args, cond) -> tuple[float, int]:
    """``(dt [s], save_every)``: ``--dt`` (or the conditions' :func:`sortie_step`) checked
    against the conditions' loop rates, and the steps between two releases."""
    from ..field.conditions import schedule
    from ..mission.spraying import RELEASE_S, sortie_step

    dt = sortie_step(cond) if args.dt is None else args.dt
    if not dt <= RELEASE_S:
        raise ValueError(f"--dt must be in (0, {RELEASE_S:g}] s, got {dt!r}")
    schedule(cond, dt)
    return dt, max(1, round(RELEASE_S / dt))


def _budget_of(args):
    from ..mission.budget import Budget

    return Budget(args.max_cells, args.max_waypoints, args.max_steps, args.max_memory).check()


def add_parser(sub) -> None:
    """The sub-command's arguments."""
    s = sub.add_parser(
        "spray",
        help="spray a field (WxL, a boundary file or a plan): the rows flown stop-and-turn "
        "or through their turns, the "
        "tank draining, the dose "
        "map [L/ha] and its CV, under/over-dosed area, drift and effective swath",
        description="Spray a field end to end (docs/spraying.md): rows along --angle, "
        "--spacing apart, inside a --headland; a jerk-limited trajectory at "
        "the vehicle's [spray] speed and height, stop-and-turn or --turn radius; the flow "
        "proportional to the planned ground speed at --rate L/ha, on along the rows only, "
        "up to the pump's flow; one rollout; "
        "the liquid laid on a --cell grid. Writes DIR/metrics.json, DIR/dose.npz (dose "
        "(ny, nx) [L/ha], field and interior masks, cell centres (ny, nx, 2) [m]), "
        "DIR/dose.png, DIR/trajectory.npz (t (N,), state (N, 12), ref (N, 3), mass (N,) [kg], "
        "spray (N,) bool); where the field's place is known, DIR/mission.plan, "
        "DIR/path.geojson, DIR/field.geojson and DIR/dose.tif (docs/missions.md).",
    )
    _add_where(s)
    s.add_argument(
        "--angle",
        type=float,
        default=FIELD["angle"],
        help=f"row angle [deg from north towards east] ({FIELD['angle']:g})",
    )
    s.add_argument(
        "--spacing",
        type=positive_float("--spacing"),
        default=None,
        help=f"row spacing [m] (default the vehicle's [spray] swath, else {FIELD['spacing']:g})",
    )
    s.add_argument(
        "--headland",
        type=nonneg_float("--headland"),
        default=FIELD["headland"],
        help=f"strip left along the boundary [m], excluded from the metrics "
        f"({FIELD['headland']:g})",
    )
    s.add_argument(
        "--rate",
        type=positive_float("--rate"),
        default=None,
        help=f"application rate [L/ha] (default the vehicle's [spray] rate, else "
        f"{FIELD['rate']:g})",
    )
    s.add_argument(
        "--fill",
        type=positive_float("--fill"),
        default=FIELD["fill"],
        help=f"tank fill at take-off (0, 1] ({FIELD['fill']:g})",
    )
    s.add_argument(
        "--height",
        type=positive_float("--height"),
        default=None,
        help="spraying height above home [m]: a --field's rows (default the vehicle's [spray] "
        "height), or a --plan's survey transects (default the plan's own heights: a camera "
        "survey flown as a spray job)",
    )
    s.add_argument(
        "--terrain",
        choices=("flat",),
        default=None,
        help="the ground under a --plan whose heights are above the terrain (frame 10): flat, "
        "at the home's altitude (without it such a plan is refused)",
    )
    s.add_argument(
        "--cell", type=positive_float("--cell"), default=1.0, help="dose grid cell [m] (1)"
    )
    s.add_argument(
        "--refill",
        type=positive_float("--refill"),
        nargs="?",
        const=120.0,
        default=None,
        metavar="SECONDS",
        help="when the tank runs dry: fly home, land, refill (full) for SECONDS (120 when "
        "given without a value) and fly on from where it ran dry; without it the sortie "
        "ends dry and the area left is reported",
    )
    s.add_argument(
        "--turn",
        choices=TURNS,
        default=FIELD["turn"],
        help="at the row ends: stop (stop-and-turn, default) or radius (through the turn at "
        "min(speed, sqrt(accel r)), r half the spacing, the acceleration within the "
        "trajectory's limit)",
    )
    s.add_argument(
        "--gains",
        type=Path,
        default=None,
        help="gains JSON (default: the seed of --controller, default paper-adaptive: the "
        "tank's mass changes by half the vehicle's)",
    )
    add_controller(s)
    add_conditions(s)
    s.add_argument(
        "--vehicle",
        default="heavy-sprayer",
        metavar="{heavy-sprayer,PATH.toml}",
        help="a vehicle with a [spray] (default heavy-sprayer)",
    )
    s.add_argument("--any-vehicle", action="store_true", help="fly gains made for another vehicle")
    s.add_argument(
        "--seed",
        type=nonneg_int("--seed"),
        default=0,
        help="PRNG seed of the noise and turbulence, and of the draws with --n (0)",
    )
    _add_monte_carlo(s)
    _add_step(s)
    _add_limits(s)
    s.add_argument("--out", type=out_path, default=Path("out/spray"), help="output directory")
    s.add_argument("--force", action="store_true", help="replace a non-empty output directory")


def _mission_of(args):
    """The :class:`~agriuav_jax.mission.settings.FieldMission` the flags ask for, where it
    is in words (for the summary line) and what ``metrics.json`` says of a boundary file's
    field (its feature, geodesic area [m²], CRS, parts and holes; empty for the others)."""
    from ..mission import rectangle_field
    from ..mission.spraying import mission_of_plan

    if args.plan is not None and args.home is not None:
        raise ValueError("--home goes with --field or --field-file: a --plan has its own home")
    if args.feature is not None and args.field_file is None:
        raise ValueError("--feature goes with --field-file")
    if args.field is None and args.field_file is None and args.plan is None:
        raise ValueError("where to spray: give --field WxL, --field-file F or --plan F.plan")
    if args.field is not None and args.field_file is not None:
        raise ValueError("--field and --field-file are two fields: give one")
    if args.field_file is not None:
        return _mission_of_file(args)
    if args.plan is not None:
        mission = mission_of_plan(
            args.plan, args.headland, args.rate, args.fill, args.height, args.terrain
        )
        mission = dataclasses.replace(mission, turn=args.turn, refill=args.refill).check()
        where = f"plan {args.plan.name}"
    else:
        mission = _flagged(args, polygon=rectangle_field(*args.field), home=args.home)
        where = f"{args.field[0]:g} x {args.field[1]:g} m"
    return mission, where, {}


def _flagged(args, **field) -> FieldMission:
    """The :class:`~agriuav_jax.mission.settings.FieldMission` of ``field`` (its polygon,
    parts, home) with the rows, tank and limits the flags set, checked."""
    return FieldMission(
        **field, angle=args.angle, spacing=args.spacing, headland=args.headland,
        rate=args.rate, fill=args.fill, turn=args.turn, refill=args.refill, height=args.height,
    ).check()  # fmt: skip


def _mission_of_file(args):
    """``--field-file``: the field of a boundary file
    (:func:`~agriuav_jax.mission.boundary.read_field`) as a
    :class:`~agriuav_jax.mission.settings.FieldMission`, where it is in words and its
    record (:func:`_mission_of`)."""
    from ..mission.boundary import read_field
    from ..mission.spraying import mission_of_plan

    plan = None
    if args.plan is not None:  # the plan flown, judged on the file's field at its home
        plan = mission_of_plan(
            args.plan, args.headland, args.rate, args.fill, args.height, args.terrain
        )
    b = read_field(args.field_file, args.feature, args.home if plan is None else plan.home)
    simple = len(b.parts) == 1 and len(b.parts[0]) == 1
    field = dict(polygon=b.parts[0][0], parts=None if simple else b.parts, home=b.home)
    if plan is not None:
        mission = dataclasses.replace(plan, **field, turn=args.turn, refill=args.refill).check()
    else:
        mission = _flagged(args, **field)
    holes = sum(len(p) - 1 for p in b.parts)
    shape = f", {len(b.parts)} parts" if len(b.parts) > 1 else ""
    shape += f", {holes} hole{'s' * (holes > 1)}" if holes else ""
    record = {"feature": b.feature, "field_area_m2": b.area_m2, "field_crs": b.crs,
              "field_parts": len(b.parts), "field_holes": holes}  # fmt: skip
    where = f"{args.field_file.name} ({b.feature}: {b.area_m2 / 1e4:.2f} ha{shape})"
    if plan is not None:
        where = f"plan {args.plan.name} on {where}"
    return mission, where, record


def _on_the_earth(out, vehicle, mission, r) -> None:
    """The job written back on the Earth into ``out`` (docs/missions.md, "The job written
    back"): ``mission.plan`` (the route without its refills), ``path.geojson`` and
    ``dose.tif``, for a mission whose home is known."""
    import numpy as np

    from ..io import write_json
    from ..mission.as_applied import field_geojson, path_geojson, write_dose_tif
    from ..mission.plan_writer import job_plan
    from ..mission.spraying import plan_field, spray_state

    plan, t = r.plan, np.asarray(r.solution.t)
    route = plan if mission.refill is None else plan_field(
        vehicle, dataclasses.replace(mission, refill=None))  # fmt: skip
    write_json(out / "mission.plan", job_plan(mission.home, route, mission, plan.speed))
    state = np.asarray(r.solution.state)[:, :3]
    write_json(out / "path.geojson", path_geojson(mission.home, t, state, spray_state(plan, t)))
    write_dose_tif(out / "dose.tif", mission.home, r.grid, r.dose, r.field)
    write_json(out / "field.geojson", field_geojson(mission.home, mission.shape()))


def run(args) -> int:
    import jax
    import numpy as np
    from tqdm import tqdm

    from ..field.conditions import conditions_to_dict
    from ..io import check_output_dir, output_dir, write_json, write_npz
    from ..mission.coverage import rings
    from ..mission.spraying import fly_field, spray_state
    from ..plots import dose_figure, save_figure

    if args.n is None and (args.resume or args.distributed or args.coordinator is not None):
        flag = "--resume" if args.resume else "--distributed/--coordinator"
        raise ValueError(f"{flag} is for a Monte-Carlo run: give --n")
    if args.n is None:
        check_output_dir(args.out, args.force)
    vehicle = vehicle_of(args)
    if vehicle.spray is None:
        raise ValueError(f"--vehicle {vehicle.name} has no [spray]: it does not spray")
    cond = conditions_of(args)
    args.dt, args.save_every = _step_of(args, cond)
    if args.rate is None:
        args.rate = vehicle.spray.rate or FIELD["rate"]
    if args.spacing is None:
        args.spacing = vehicle.spray.swath or FIELD["spacing"]
    mission, where, record = _mission_of(args)
    mission, record = _within_speed(vehicle, mission, record)
    _sized(args, vehicle, mission, cond)  # before any gains, planning or compilation
    if args.gains is None and args.controller is None:
        args.controller = "paper-adaptive"  # the payload changes: a controller that estimates it
    if args.n is not None:
        return _monte_carlo(args, vehicle, mission, cond, where)
    bar = tqdm(total=3, desc="spray", unit="stage")
    try:  # an error on a line of its own, not on the end of the bar's
        bar.set_postfix_str("gains")
        gains, _ = gains_of(args)
        bar.update()
        bar.set_postfix_str("fly (compiles first)")
        t0 = time.perf_counter()
        r = fly_field(vehicle, gains, mission, conditions=cond, key=jax.random.key(args.seed),
                      cell=args.cell, dt=args.dt, save_every=args.save_every,
                      budget=_budget_of(args))  # fmt: skip
        jax.block_until_ready(r.dose)
        wall = time.perf_counter() - t0
        _finite_or_refused(r.metrics)
    except BaseException:
        bar.close()
        raise
    bar.update()
    bar.set_postfix_str("write")
    sol, plan, m = r.solution, r.plan, r.metrics
    t = np.asarray(sol.t)
    with output_dir(args.out, args.force) as tmp:
        write_json(
            tmp / "metrics.json",
            {
                **m,
                "target_l_ha": args.rate,
                "spray_switching": mission.switching,
                "angle_deg": float(mission.angle % 360.0),
                "dt_s": args.dt,
                "field": list(args.field) if args.field else str(args.field_file or args.plan),
                **({"plan": str(args.plan)} if args.plan and args.field_file else {}),
                **record,
                "conditions": conditions_to_dict(cond),
                "vehicle": vehicle.record(),
            },
        )
        centres = r.grid.centres()
        write_npz(
            tmp / "dose.npz",
            dose=np.asarray(r.dose),
            field=r.field,
            interior=r.interior,
            centres=centres,
        )
        write_npz(
            tmp / "trajectory.npz",
            t=t,
            state=np.asarray(sol.state),
            ref=np.asarray(sol.ref),
            mass=np.asarray(sol.mass),
            spray=spray_state(plan, t),
        )
        title = (
            f"{vehicle.name}: CV {m['cv']:.1%}, mean {m['mean']:.1f} L/ha (target {args.rate:g})"
        )
        fig = dose_figure(
            r.dose, centres, rings(mission.shape()), np.asarray(sol.state)[:, :2], args.rate, title
        )
        save_figure(fig, tmp / "dose.png")
        if mission.home is not None:  # the job on the Earth: QGroundControl, QGIS
            _on_the_earth(tmp, vehicle, mission, r)
    bar.update()
    bar.close()
    sorties = f" in {m['sorties']} sorties" if m["sorties"] > 1 else ""
    print(
        f"{vehicle.name} on {where}: CV {m['cv']:.1%}, mean "
        f"{m['mean']:.2f} L/ha (target {args.rate:g}), under-dosed {m['under']:.1%}, over-dosed "
        f"{m['over']:.1%}, drift {m['drift_share']:.2%}, effective swath "
        f"{m['effective_swath_m']:.2f} m; {m['time_s']:.0f} s, {m['liquid_l']:.2f} L"
        f"{sorties}"
        f"{' (ran dry)' if m['dry'] else ''}, diverged={m['diverged']} ({wall:.1f} s)"
    )
    print(f"wrote {args.out}/")
    if m["capped_share"] > 0.01:  # the pump cannot keep up: said, not only in metrics.json
        print(
            f"warning: the pump's {vehicle.spray.flow_rate:g} L/min cannot deliver --rate "
            f"{args.rate:g} L/ha at the planned speed over {m['capped_share']:.0%} of the "
            "sprayed distance: that part is under-dosed (a lower speed or rate, or a wider pump)",
            file=sys.stderr,
        )
    if mission.home is None:  # nothing geographic without a place: none is invented
        print(
            "no mission.plan, path.geojson, field.geojson or dose.tif: --home LAT,LON gives the "
            "field's place"
        )
    return 0


def _within_speed(vehicle, mission, record: dict):
    """``(mission, record)`` with a plan's legs capped at the vehicle's ``limits.speed``
    (:func:`~agriuav_jax.mission.budget.capped`), the warning said on stderr and the limit
    written into the record where any was."""
    from ..mission.budget import capped

    mission, warning = capped(vehicle, mission)
    if warning:
        print(warning, file=sys.stderr)
        record = {**record, "speed_limit_m_s": vehicle.limits.speed}
    return mission, record


def _finite_or_refused(metrics: dict) -> None:
    """``ValueError`` naming the metrics of a sortie that are not finite: a result is never
    NaN with exit 0 (issue 51 §3)."""
    import math

    bad = [k for k, v in metrics.items() if isinstance(v, float) and not math.isfinite(v)]
    if bad:
        raise ValueError(
            f"the sortie's {', '.join(sorted(bad))} came out non-finite: nothing is written "
            "(the field, --cell and --spacing leave it nothing to measure)"
        )


#: A ``--n`` run estimated longer than this [h] needs ``--yes``.
LONG_RUN_H = 1.0
#: This CPU's cost of one rollout step of the heavy sprayer [s] (docs/performance.md,
#: "A big job": 16.8 million steps in 95.7 s), what ``--n`` estimates its time from.
STEP_COST_S = 6e-6


def _sized(args, vehicle, mission, cond) -> None:
    """The job's size (:func:`~agriuav_jax.mission.budget.sized`) against the flags'
    limits, and for ``--n`` its estimated time, said up front and refused beyond
    :data:`LONG_RUN_H` without ``--yes``; before gains are synthesized."""
    from ..mission.budget import sized
    from ..mission.spraying import pattern_of

    n = args.n or 1
    e = sized(vehicle, mission, cond, pattern_of(vehicle), args.cell, args.dt, args.save_every, n,
              _budget_of(args))  # fmt: skip
    if args.n is None:
        return
    hours = e.steps * STEP_COST_S / 3600.0
    print(
        f"--n {n}: {n} sorties of about {e.flight_s:.0f} s of flight, {e.steps:.2g} steps: "
        f"about {hours * 60:.0f} min on this machine's CPU",
        file=sys.stderr,
    )
    if hours > LONG_RUN_H and not args.yes:
        raise ValueError(
            f"--n {n} is estimated to take {hours:.3g} h (over {LONG_RUN_H:g} h): give --yes "
            "to start it, or fewer sorties"
        )


def _advance(bar, k: int) -> None:
    """``k`` more sorties done: the bar moves, and no chunk is compiling any more."""
    bar.set_postfix_str("")
    bar.update(k)


def _monte_carlo(args, vehicle, mission, cond, where: str) -> int:
    """``--n``: the sorties of :mod:`agriuav_jax.mission.spray_campaign`, with a progress bar."""
    import jax
    from tqdm import tqdm

    from ..ensemble.campaign import gains_digest
    from ..field.conditions import conditions_to_dict
    from ..mission.spray_campaign import SprayCampaign, mission_record, run_spray_campaign

    if mission.refill is not None:  # before the gains: the library says the same, later
        raise ValueError("--n with --refill: each fill would fly another route; drop --refill")
    if not cond.wind.on:
        raise ValueError(
            "--n draws the mean wind: give --conditions with a [wind] (e.g. --conditions field)"
        )
    join_distributed(args)
    gains, _ = gains_of(args)
    campaign = SprayCampaign(
        n=args.n,
        seed=args.seed,
        wind_max=args.wind_max,
        fill_min=args.fill_min,
        chunk=args.chunk,
        mission=mission_record(mission),
        gains=gains_digest(gains),
        conditions=conditions_to_dict(cond),
        vehicle=vehicle.record(),
        cell=args.cell,
        dt=args.dt,
        save_every=args.save_every,
    ).check()
    bars = []

    def on_start(done: int, total: int) -> None:
        bars.append(
            tqdm(total=total, initial=done, unit="sortie", desc="spray --n",
                 disable=jax.process_index() != 0)
        )  # fmt: skip
        if done:
            bars[0].write(f"resuming: {done} of {total} sorties already done")
        bars[0].set_postfix_str("the first chunk compiles")

    try:
        summary, run = run_spray_campaign(
            args.out, campaign, vehicle, gains, mission, cond, resume=args.resume,
            force=args.force, progress=lambda k: _advance(bars[0], k), on_start=on_start,
            budget=_budget_of(args),
        )  # fmt: skip
    finally:
        for bar in bars:
            bar.close()
    if summary is None:  # several processes: the first one writes
        return 0
    m = summary["metrics"]
    print(
        f"{vehicle.name} on {where}, {args.n} sorties (winds 0-{args.wind_max:g} m/s, fill "
        f"{args.fill_min:g}-1): CV mean {m['cv']['mean']:.1%}, p95 {m['cv']['p95']:.1%}; "
        f"under-dosed mean {m['under']['mean']:.1%}, p95 {m['under']['p95']:.1%}; drift mean "
        f"{m['drift_share']['mean']:.2%}; diverged {summary['diverged']['count']} "
        f"({run['wall_s']:.1f} s, {run['draws_per_s']:.2f} sorties/s)"
    )
    print(f"wrote {args.out}/")
    return 0
