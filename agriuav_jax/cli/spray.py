"""``agriuav spray``: spray a field end to end: its rows, a trajectory the vehicle can fly,
the tank draining while it sprays, one closed-loop rollout and the dose on the ground."""

from __future__ import annotations

import dataclasses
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
from ._where import add_guidance, add_headland, add_where, mission_of

#: The field's and the weather's defaults, as the library writes them (mission.settings).
FIELD = defaults(FieldMission)
WEATHER = SprayWeather()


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
    from ..mission.spraying import RELEASE_S, release_every, sortie_step

    dt = sortie_step(cond) if args.dt is None else args.dt
    if not dt <= RELEASE_S:
        raise ValueError(f"--dt must be in (0, {RELEASE_S:g}] s, got {dt!r}")
    schedule(cond, dt)
    return dt, release_every(dt)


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
    add_where(s)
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
    add_headland(s, FIELD["headland"], "excluded from the interior's metrics")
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
    add_guidance(s)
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
    mission, where, record = mission_of(args)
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
                      budget=_budget_of(args),
                      drift_compensation=args.drift_compensation)  # fmt: skip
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
        f"{m['over']:.1%}, drift {m['drift_share']:.2%}, "
        f"{_whole_field(m) if mission.headland_passes else ''}effective swath "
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


def _whole_field(m: dict) -> str:
    """The whole field's CV and under-dosed share (the headland laps' strip included), for
    the summary line."""
    return f"whole field CV {m['field_cv']:.1%}, under-dosed {m['field_under']:.1%}; "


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
        drift_compensation=args.drift_compensation,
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
