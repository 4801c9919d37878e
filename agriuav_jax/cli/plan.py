"""``agriuav plan``: a field's spray plan optimised against the deposit through the
differentiable sortie, judged on held-out winds against the rule of thumb (issue 50;
docs/plan-optimisation.md)."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from ..mission.settings import WIND_MAX, FieldMission, defaults
from ._common import (
    add_conditions,
    add_controller,
    conditions_of,
    gains_of,
    nonneg_float,
    nonneg_int,
    out_path,
    positive_float,
    positive_int,
    vehicle_of,
)
from ._where import add_guidance, add_headland, add_where, mission_of

FIELD = defaults(FieldMission)
#: The held-out draws' seed is the training seed plus this (draws never shared).
HELDOUT_SEED = 1_000_003


def _wind(text: str) -> tuple[float, float]:
    """``SPEED@TOWARDS`` [m/s, deg compass] as (speed, towards); argparse's error otherwise."""
    import argparse
    import math

    try:
        speed, towards = (float(x) for x in text.split("@"))
    except ValueError:
        speed = towards = math.nan
    if not (math.isfinite(speed) and math.isfinite(towards)):
        raise argparse.ArgumentTypeError(
            f"--wind must be SPEED@TOWARDS [m/s, deg compass] (e.g. 4@90), got {text!r}"
        )
    return speed, towards


def _spread(text: str) -> tuple[float, float]:
    """``DSPEED,DDEG`` [m/s, deg] as a pair; argparse's error otherwise."""
    import argparse

    try:
        ds, dh = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--wind-spread must be DSPEED,DDEG [m/s, deg] (e.g. 1,20), got {text!r}"
        ) from None
    return ds, dh


def _numbers(flag: str, what: str, ok, example: str):
    """An argparse type: 1 to 10 comma-separated finite numbers each ``ok``."""
    import argparse
    import math

    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(x) for x in text.split(","))
        except ValueError:
            values = ()
        if not (0 < len(values) <= 10 and all(math.isfinite(v) and ok(v) for v in values)):
            raise argparse.ArgumentTypeError(
                f"{flag} must be 1 to 10 {what}, comma-separated (e.g. {example}), got {text!r}"
            )
        return values

    return parse


_speeds = _numbers("--speeds", "speeds > 0 m/s", lambda v: v > 0.0, "5,7")
_angles = _numbers("--angles", "angles in [-360, 360] deg", lambda a: abs(a) <= 360.0, "0,90")


def add_parser(sub) -> None:
    """The sub-command's arguments."""
    s = sub.add_parser(
        "plan",
        help="optimise a field's spray plan (row offsets, spacing, height) against the "
        "deposit through the differentiable sortie, judged on held-out winds",
        description="Optimise a field's spray plan against where the liquid lands "
        "(docs/plan-optimisation.md). The route starts as an operator draws it (the rows "
        "across the forecast wind, the spacing the pattern's effective swath, unless "
        "--angle or --spacing say otherwise); Adam then moves each row across the track "
        "(drift compensation), each headland lap's legs (with --headland-passes), the "
        "spacing and the height, within bounds, on --n wind "
        "draws per step (the same draws each step), differentiating the loss "
        "(--cv-weight · CV + --under-weight · soft under-dosed share + --drift-weight · "
        "drift share) through the deposit, the closed-loop rollout and the route, under "
        "--conditions (default field). --heldout other draws judge it against the rule of "
        "thumb (and with --grid a spacing × height grid search at the same cost). Writes "
        "DIR/plan.json (the parameters and the plan they give), DIR/report.json "
        "(held-out metrics, the history), DIR/history.csv, DIR/plan.png (dose maps "
        "before and after, the CV against the wind) and, where the field's place is "
        "known, DIR/mission.plan; with --rows-search, the number of rows is searched too "
        "(DIR/front.csv and DIR/front.png: each candidate's held-out CV against its time), "
        "within --time-max.",
    )
    add_where(s)
    s.add_argument("--angle", type=float, default=None,
                   help="row angle [deg from north towards east] (default: across the --wind, "
                   f"else {FIELD['angle']:g})")  # fmt: skip
    s.add_argument(
        "--spacing",
        type=positive_float("--spacing"),
        default=None,
        help="the starting row spacing [m] (default: the pattern's effective swath)",
    )
    add_headland(s, FIELD["headland"], "where the vehicle turns, outside the loss's interior")
    add_guidance(s)
    s.add_argument("--rate", type=positive_float("--rate"), default=None,
                   help="application rate [L/ha] (default the vehicle's [spray] rate, else "
                   f"{FIELD['rate']:g})")  # fmt: skip
    s.add_argument(
        "--height",
        type=positive_float("--height"),
        default=None,
        help="the starting spraying height [m] (default the vehicle's [spray])",
    )
    s.add_argument(
        "--terrain",
        choices=("flat",),
        default=None,
        help="with --plan: its heights above a flat terrain (frame 10)",
    )
    s.set_defaults(fill=1.0, turn="stop", refill=None, cell=1.0)
    _add_weather(s)
    _add_search(s)
    s.add_argument(
        "--gains",
        type=Path,
        default=None,
        help="gains JSON (default: the seed of --controller, default paper-adaptive)",
    )
    add_controller(s)
    add_conditions(s)
    s.set_defaults(conditions="field")
    s.add_argument(
        "--vehicle",
        default="heavy-sprayer",
        metavar="{heavy-sprayer,PATH.toml}",
        help="a vehicle with a [spray] (default heavy-sprayer)",
    )
    s.add_argument("--any-vehicle", action="store_true", help="fly gains made for another vehicle")
    s.add_argument("--out", type=out_path, default=Path("out/plan"), help="output directory")
    s.add_argument("--force", action="store_true", help="replace a non-empty output directory")


def _add_weather(s) -> None:
    w = s.add_argument_group(
        "weather", "the winds the plan is flown in (the conditions' mean wind replaced; "
        "default --conditions field, whose turbulence follows each draw's speed)")  # fmt: skip
    w.add_argument("--wind", type=_wind, default=None, metavar="SPEED@TOWARDS",
                   help="a forecast: its mean speed [m/s] and the compass heading it blows "
                   "towards [deg], e.g. 4@90")  # fmt: skip
    w.add_argument(
        "--wind-spread",
        type=_spread,
        default=(1.0, 20.0),
        metavar="DSPEED,DDEG",
        help="with --wind: the draws within ± DSPEED [m/s] and ± DDEG [deg] (1,20)",
    )
    w.add_argument("--wind-max", type=nonneg_float("--wind-max"), default=6.0,
                   help=f"without --wind: speeds uniform in [0, WIND_MAX] m/s, any heading "
                   f"(6; at most {WIND_MAX:g})")  # fmt: skip


def _add_search(s) -> None:
    g = s.add_argument_group("search", "the loss, the optimiser and the held-out judgement")
    for flag, default, what in (("--cv-weight", 1.0, "the CV"),
                                ("--under-weight", 1.0, "the soft under-dosed share"),
                                ("--drift-weight", 1.0, "the drift share")):  # fmt: skip
        g.add_argument(flag, type=nonneg_float(flag), default=default,
                       help=f"the loss's weight on {what} ({default:g})")  # fmt: skip
    g.add_argument("--steps", type=positive_int("--steps"), default=20, help="Adam steps (20)")
    g.add_argument(
        "--n",
        type=positive_int("--n"),
        default=8,
        help="wind draws per step, the same every step (8)",
    )
    g.add_argument(
        "--heldout",
        type=positive_int("--heldout"),
        default=16,
        help="held-out draws that judge the plans (16)",
    )
    g.add_argument(
        "--lr",
        type=positive_float("--lr"),
        default=0.3,
        help="Adam's learning rate [m per step] at the start, decaying along a cosine "
        "to 5 %% of it (0.3)",
    )
    g.add_argument(
        "--max-offset",
        type=nonneg_float("--max-offset"),
        default=5.0,
        help="the farthest a row, or a headland lap's leg, may move across its track [m] (5)",
    )
    g.add_argument(
        "--accel-reserve",
        type=nonneg_float("--accel-reserve"),
        default=1.0,
        metavar="A",
        help="the share [m/s²] of the trajectory's acceleration limit (3 m/s², PX4's "
        "MPC_ACC_HOR) left to the plan's moves: the routes are planned at the limit less "
        "A, and no crossing or lap leg moved by the plan may add more than A, so the moved "
        "route never asks more tilt than the trajectory allows (1; 0: the route's own "
        "crossings only, neighbouring rows moved alike)",
    )
    g.add_argument(
        "--row-ends",
        type=nonneg_float("--row-ends"),
        default=0.0,
        metavar="M",
        help="also optimise where the spray turns on and off at each row's two ends, "
        "within M m of them (the route is flown as planned, the pump off on the cut "
        "lengths; DIR/plan.json's row_ends_m, and the sprayer's on and off points in "
        "DIR/mission.plan) (0: off, each row sprayed end to end; at most 100)",
    )
    g.add_argument(
        "--warm-start",
        type=nonneg_int("--warm-start"),
        default=3,
        metavar="N",
        help="start Adam from the best of an N × N spacing × height grid (N² loss "
        "evaluations; 0 or 1: from the rule of thumb) (3)",
    )
    g.add_argument(
        "--rows-search",
        type=nonneg_int("--rows-search"),
        default=0,
        metavar="R",
        help="also search the number of rows in an outer loop: K - R ... K + R rows (K "
        "what the starting spacing lays), each at the spacing that fills the field, "
        "optimised in turn; the lowest training loss wins, and the candidates' held-out "
        "CV against their time is the front (DIR/front.csv, DIR/front.png) (0: off; at "
        "most 10)",
    )
    g.add_argument(
        "--speeds",
        type=_speeds,
        default=None,
        metavar="V1,V2,...",
        help="also search the ground speed in the outer loop: each number of rows at each "
        "of these speeds [m/s] (a speed sets the sortie's length, so it is searched, not "
        "differentiated; one over the vehicle's limits.speed is refused unflown; default "
        "the vehicle's [spray] speed)",
    )
    g.add_argument(
        "--angles",
        type=_angles,
        default=None,
        metavar="A1,A2,...",
        help="also search the row angle in the outer loop [deg from north towards east]: "
        "each angle re-plans the rows, its own K - R ... K + R of them (default the "
        "starting angle: --angle, or across the --wind)",
    )
    g.add_argument(
        "--time-max",
        type=positive_float("--time-max"),
        default=None,
        metavar="F",
        help="the longest sortie a plan may take, as a factor of the rule of thumb's time: "
        "a row count over it (or whose tank runs dry) is refused unflown (the row offsets, "
        "the spacing's and the height's changes keep the route's time; default: no limit)",
    )
    g.add_argument(
        "--grid",
        action="store_true",
        help="also the grid search over spacing × height at the same cost",
    )
    g.add_argument(
        "--seed",
        type=nonneg_int("--seed"),
        default=0,
        help="the draws' seed (0); the held-out draws are another's",
    )


def _problem(args):
    """The vehicle, the conditions, the rule of thumb's mission, where it is, its record
    and ``build(mission)``, which gives a mission's
    :class:`~agriuav_jax.tuning.plan_task.PlanProblem` (every input checked and the job
    sized before the gains are made or anything compiles)."""
    from ..mission.budget import Budget, sized
    from ..mission.spraying import pattern_of, release_every, sortie_step
    from ..tuning.plan_task import Forecast, PlanBounds, PlanLoss, PlanProblem, rule_of_thumb

    vehicle = vehicle_of(args)
    if vehicle.spray is None:
        raise ValueError(f"--vehicle {vehicle.name} has no [spray]: it does not spray")
    cond = conditions_of(args)
    if not cond.wind.on:
        raise ValueError("a plan is optimised in winds: give --conditions with a [wind]")
    if args.wind is not None:
        ds, dh = args.wind_spread
        forecast = Forecast(args.wind[0], args.wind[1], ds, dh)
    else:
        forecast = Forecast(wind_max=args.wind_max)
    forecast.check()
    loss = PlanLoss(args.cv_weight, args.under_weight, args.drift_weight).check()
    if args.rows_search > 10:
        raise ValueError(f"--rows-search must be in [0, 10], got {args.rows_search}")
    if args.row_ends > 100.0:
        raise ValueError(f"--row-ends must be in [0, 100] m, got {args.row_ends:g}")
    if args.accel_reserve >= FIELD["accel"]:
        raise ValueError(
            f"--accel-reserve must be in [0, {FIELD['accel']:g}) m/s² (the trajectory's "
            f"acceleration limit), got {args.accel_reserve:g}"
        )
    if args.time_max is not None and args.time_max < 1.0 and not _searched(args):
        raise ValueError(
            f"--time-max {args.time_max:g} is under 1: without --rows-search, --speeds or "
            "--angles the plan flies the rule of thumb's route in its own time"
        )
    args.rate = args.rate or vehicle.spray.rate or FIELD["rate"]
    angle, spacing = args.angle, args.spacing
    args.angle, args.spacing = angle or 0.0, spacing or FIELD["spacing"]
    mission, where, record = mission_of(args)
    if mission.waypoints is not None:  # a plan's field, its rows planned again
        mission = dataclasses.replace(mission, waypoints=None, spray=None, speeds=None,
                                      holds=None, switching="rows")  # fmt: skip
    dt = sortie_step(cond)

    def sized_or_refused(m):  # the job's size and the vehicle's envelope, before the work
        sized(vehicle, m, cond, pattern_of(vehicle), 1.0, dt, release_every(dt), 1, Budget())

    sized_or_refused(mission)  # as asked, before the rule of thumb sizes the swath
    thumb = rule_of_thumb(vehicle, mission, forecast if angle is None else Forecast())
    moved = dict(spacing=thumb.spacing if spacing is None else spacing, angle=thumb.angle)
    if mission.headland_passes and args.headland is None:  # the laps' strip at that spacing
        moved["headland"] = mission.headland_passes * moved["spacing"]
    mission = dataclasses.replace(mission, **moved).check()
    record = {**record, "headland_m": mission.headland}
    sized_or_refused(mission)
    heights = _height_range(vehicle, mission.height or vehicle.spray.height)
    if args.gains is None and args.controller is None:
        args.controller = "paper-adaptive"
    gains, _ = gains_of(args)

    def build(m) -> PlanProblem:
        height = m.height or vehicle.spray.height  # the bounds keep both above 0
        bounds = PlanBounds(
            offset=args.max_offset,
            spacing=(max(-3.0, -0.5 * m.spacing), 3.0),
            height=(heights[0] - height, heights[1] - height),
            row_end=args.row_ends,
            accel_reserve=args.accel_reserve,
        ).check(m.spacing, height)
        return PlanProblem(vehicle, gains, m, cond, forecast, loss, bounds,
                           drift_compensation=args.drift_compensation,
                           row_ends=args.row_ends > 0)  # fmt: skip

    return vehicle, cond, mission, where, record, build


def _height_range(vehicle, height: float) -> tuple[float, float]:
    """The spraying heights [m] the plan may move to from ``height`` [m]: the vehicle's
    ``[spray]`` ``height_min`` … ``height_max`` where it gives them (each end, else 1 m below
    or half the height, and 1.5 m above). **Raises:** ``ValueError`` naming ``--height``
    where the starting height is outside the vehicle's range."""
    spray = vehicle.spray
    lo = height - min(1.0, 0.5 * height) if spray.height_min is None else spray.height_min
    hi = height + 1.5 if spray.height_max is None else spray.height_max
    if not lo <= height <= hi:
        raise ValueError(
            f"--height {height:g} m is outside vehicle {vehicle.name}'s spraying heights "
            f"(spray.height_min ... spray.height_max: {lo:g} ... {hi:g} m)"
        )
    return lo, hi


def _whole_field(before: dict, after: dict, mission) -> str:
    """With headland laps, the whole field's held-out CV and under-dosed share before and
    after (what the loss was taken over), for the summary line; else nothing."""
    if not mission.headland_passes:
        return ""
    return (
        f"; whole field CV {before['field_cv'].mean():.1%} -> {after['field_cv'].mean():.1%}, "
        f"under-dosed {before['field_under'].mean():.1%} -> {after['field_under'].mean():.1%}"
    )


def _searched(args) -> bool:
    """Whether the outer search runs (``--rows-search``, ``--speeds`` or ``--angles``)."""
    return bool(args.rows_search) or args.speeds is not None or args.angles is not None


def _candidates(args, vehicle, mission, base_time: float):
    """The outer search's candidates (``--rows-search``, ``--speeds``, ``--time-max``),
    their routes planned and the refused ones said, before anything compiles; None
    without a search."""
    import math

    from ..tuning.plan_task import row_candidates

    if not _searched(args):
        return None
    limit = math.inf if args.time_max is None else args.time_max * base_time
    candidates = row_candidates(vehicle, mission, args.rows_search, limit,
                                args.speeds or (None,), args.angles or (None,),
                                args.accel_reserve)  # fmt: skip
    if all(c.refused for c in candidates):
        why = "; ".join(f"{_label(c)}: {c.refused}" for c in candidates)
        limit = "" if args.time_max is None else f"--time-max {args.time_max:g} "
        raise ValueError(
            f"{limit}(the rule of thumb's {base_time:.0f} s): no candidate of the search can "
            f"be flown ({why})"
        )
    return candidates


def _label(c) -> str:
    """A candidate in words: its rows, speed and angle."""
    return f"{c.rows} rows at {c.speed:g} m/s along {c.mission.angle:g}°"


def run(args) -> int:
    import math

    import jax
    from tqdm import tqdm

    from ..io import check_output_dir
    from ..tuning.plan_task import grid_search, optimise, search_rows, warm_start

    check_output_dir(args.out, args.force)
    vehicle, cond, mission, where, record, build = _problem(args)
    problem = build(mission)
    base_time = float(problem.setup.plan.sortie.end)
    candidates = _candidates(args, vehicle, mission, base_time)
    flown = 1 if candidates is None else sum(c.refused is None for c in candidates)
    bar = tqdm(total=flown * (args.steps + 1), desc="plan", unit="step")
    try:  # an error on a line of its own, not on the end of the bar's
        bar.set_postfix_str("compiles the sortie and its gradient")

        def progress(k, value):
            bar.update()
            bar.set_postfix_str(f"loss {value:.4f}")

        def fly(pr):  # the warm start, then Adam on the problem's training draws
            train = pr.draws(args.seed, args.n)
            if args.warm_start > 1:
                bar.set_postfix_str(f"a {args.warm_start} × {args.warm_start} grid to start from")
            start = warm_start(pr, train, args.warm_start)
            best, history = optimise(pr, train, steps=args.steps, learning_rate=args.lr,
                                     progress=progress, start=start)  # fmt: skip
            finite = [h["loss"] for h in history if math.isfinite(h["loss"])]
            return best, min(finite, default=math.inf), history

        pick = None
        if candidates is None:
            best, _, history = fly(problem)
            chosen = problem
        else:
            pick, candidates = search_rows(candidates, build, fly)
            chosen, best, history = pick.problem, pick.params, list(pick.history)
        plans = {"rule of thumb": (problem, problem.start), "optimised": (chosen, best)}
        points = None
        if args.grid:
            bar.set_postfix_str("grid search")
            cost = 3 * args.steps + args.warm_start**2  # the optimiser's, in loss evaluations
            gs, points = grid_search(problem, problem.draws(args.seed, args.n), cost)
            plans["grid search"] = (problem, gs)
        held = {id(pr): pr.draws(args.seed + HELDOUT_SEED, args.heldout)
                for pr, _ in plans.values()}  # fmt: skip
        verdicts = {n: pr.judge(p, held[id(pr)]) for n, (pr, p) in plans.items()}
        losses = {n: v[0] for n, v in verdicts.items()}
        judged = {n: v[1] for n, v in verdicts.items()}
        doses = {n: v[2] for n, v in verdicts.items()}
        front = None if candidates is None else _front(args, candidates, plans, judged)
        jax.block_until_ready(best)
    except BaseException:
        bar.close()
        raise
    bar.close()
    _write(args, vehicle, cond, mission, plans, judged, losses, doses, history, points,
           held[id(problem)], record, front, base_time)  # fmt: skip
    before, after = judged["rule of thumb"], judged["optimised"]
    rows = "" if pick is None else f"; {_label(pick)} (the search's pick)"
    if best.ends is not None:  # what the row ends' cuts left unsprayed, all rows together
        from ..mission.plan_params import row_cuts

        cut = sum(float(x.sum()) for x in row_cuts(chosen.lanes, best.ends))
        rows += f"; the row ends cut by {cut:.1f} m in all"
    print(
        f"{vehicle.name} on {where}: held-out CV {before['cv'].mean():.1%} -> "
        f"{after['cv'].mean():.1%}, under-dosed {before['under'].mean():.1%} -> "
        f"{after['under'].mean():.1%}, drift {before['drift_share'].mean():.2%} -> "
        f"{after['drift_share'].mean():.2%}{_whole_field(before, after, mission)} (loss "
        f"{losses['rule of thumb']:.4f} -> "
        f"{losses['optimised']:.4f}); spacing {float(best.spacing):+.2f} m, height "
        f"{float(best.height):+.2f} m{rows}"
    )
    if losses["optimised"] >= losses["rule of thumb"]:
        print("warning: the optimised plan does not beat the rule of thumb on the held-out "
              "draws (more --steps or --n?)", file=sys.stderr)  # fmt: skip
    print(f"wrote {args.out}/")
    return 0


def _front(args, candidates, plans, judged) -> list[dict]:
    """Each candidate of the row search as a row of DIR/front.csv: its rows, spacing,
    time, why it was refused, its training loss and its best plan's held-out metrics (the
    chosen one's are the "optimised" plan's), and whether it is on the front of the
    held-out CV (the whole field's, with laps) against the time."""
    import numpy as np

    from ..tuning.plan_task import pareto

    chosen = plans["optimised"][0]
    key = chosen.cv_key
    out = []
    for c in candidates:
        row = {"rows": c.rows, "speed_m_s": c.speed, "angle_deg": c.mission.angle,
               "spacing_m": c.spacing, "time_s": c.time,
               "refused": c.refused or "",
               "train_loss": c.loss if c.problem is not None else None}  # fmt: skip
        if c.problem is not None:
            held = c.problem.draws(args.seed + HELDOUT_SEED, args.heldout)
            m = judged["optimised"] if c.problem is chosen else c.problem.evaluate(c.params, held)
            for k in ("cv", "under", "field_cv", "field_under", "drift_share"):
                row[f"heldout_{k}_mean"] = float(np.mean(m[k]))
            for k in ("cv", "field_cv"):
                row[f"heldout_{k}_p95"] = float(np.percentile(m[k], 95))
        out.append(row)
    cv = [r.get(f"heldout_{key}_mean", float("nan")) for r in out]
    on = pareto([r["time_s"] for r in out], cv)
    for r, c, o in zip(out, candidates, on, strict=True):
        r["on_front"], r["chosen"] = bool(o), c.problem is chosen
    return out


def _write(args, vehicle, cond, mission, plans, judged, losses, doses, history, points, held,
           record, front, base_time) -> None:  # fmt: skip
    """Everything ``run`` writes (the module's description), atomically."""
    import math

    import numpy as np

    from ..field.conditions import conditions_to_dict
    from ..io import output_dir, write_csv, write_json
    from ..mission.coverage import rings
    from ..mission.plan_params import moved_route, row_cuts
    from ..mission.plan_writer import job_plan
    from ..plots import dose_comparison_figure, plan_front_figure, save_figure

    bad = [n for n, v in losses.items() if not math.isfinite(v)]
    if bad:
        raise ValueError(f"the held-out loss of {bad[0]} came out non-finite: nothing is written")
    problem, best = plans["optimised"]
    lanes = problem.lanes
    route = moved_route(problem.setup.plan, lanes, best)
    spacing = lanes.spacing + float(best.spacing)
    summary = {name: {k: {"mean": float(np.mean(v)), "p95": float(np.percentile(v, 95))}
                      for k, v in m.items() if k != "diverged"}
               for name, m in judged.items()}  # fmt: skip
    speed = np.asarray(held[2])
    order = np.argsort(speed)
    times = {n: float(pr.setup.plan.sortie.end) for n, (pr, _) in plans.items()}
    with output_dir(args.out, args.force) as tmp:
        write_json(tmp / "plan.json", {
            "offsets_m": np.asarray(best.offsets).tolist(),
            "lap_shifts_m": None if best.laps is None else np.asarray(best.laps).tolist(),
            "row_ends_m": None if best.ends is None else np.stack(
                row_cuts(lanes, best.ends), axis=1).tolist(),  # fmt: skip
            "spacing_change_m": float(best.spacing), "height_change_m": float(best.height),
            "spacing_m": spacing, "height_m": float(route.height),
            "angle_deg": problem.mission.angle, "speed_m_s": float(route.speed),
            "rows": route.rows.tolist(), "waypoints": route.waypoints.tolist(),
            "rate_l_ha": mission.rate, "time_s": times["optimised"],
            "vehicle": vehicle.record(), "conditions": conditions_to_dict(cond), **record,
        })  # fmt: skip
        write_json(tmp / "report.json", {
            "heldout": summary, "heldout_loss": losses,
            "heldout_draws": {"wind_speed": speed.tolist(),
                              "wind_towards_deg": np.asarray(held[3]).tolist(),
                              **{f"cv_{n.replace(' ', '_')}": m["cv"].tolist()
                                 for n, m in judged.items()}},
            "diverged": {n: int(np.sum(m["diverged"])) for n, m in judged.items()},
            "time_s": times, "time_max": args.time_max, "rows_search": front,
            "history": history, "grid": points, "forecast": dataclasses.asdict(problem.forecast),
            "loss": dataclasses.asdict(problem.loss_weights),
            "bounds": dataclasses.asdict(problem.bounds), "steps": args.steps, "n": args.n,
            "heldout_n": args.heldout, "seed": args.seed, "dt_s": problem.setup.config.dt,
            "drift_compensation": args.drift_compensation, "lead_in_s": mission.lead_in,
            "accel_limit_m_s2": problem.mission.accel,
            "accel_reserve_m_s2": problem.bounds.accel_reserve,
            "accel_peak_m_s2": problem.peak_accel(best),
        })  # fmt: skip
        write_csv(tmp / "history.csv", ["step", "loss"], ([h["step"], h["loss"]] for h in history))
        maps = {n: (doses[n], pr.setup.grid.centres()) for n, (pr, _) in plans.items()}
        key = problem.cv_key  # what the loss was over
        cv = {n: (speed[order], judged[n][key][order]) for n in plans}
        fig = dose_comparison_figure(maps, rings(mission.shape())[0], mission.rate, cv)
        save_figure(fig, tmp / "plan.png")
        if front is not None:
            write_csv(tmp / "front.csv", list(_FRONT), ([r.get(k, "") for k in _FRONT]
                                                          for r in front))  # fmt: skip
            flown = [r for r in front if "heldout_cv_mean" in r]
            cvk = f"heldout_{key}_mean"
            limit = None if args.time_max is None else args.time_max * base_time
            thumb = (base_time, float(np.mean(judged["rule of thumb"][key])))
            labels = [f"{r['rows']} rows, {r['speed_m_s']:g} m/s, {r['angle_deg']:g}°"
                      for r in flown]  # fmt: skip
            on = [r["on_front"] for r in flown]
            fig = plan_front_figure([r["time_s"] for r in flown], [r[cvk] for r in flown],
                                    labels, on, limit, thumb)  # fmt: skip
            save_figure(fig, tmp / "front.png")
        if mission.home is not None:
            moved = dataclasses.replace(problem.mission, spacing=spacing)
            write_json(tmp / "mission.plan", job_plan(mission.home, route, moved, route.speed))


#: DIR/front.csv's columns, in order.
_FRONT = ("rows", "speed_m_s", "angle_deg", "spacing_m", "time_s", "refused", "train_loss",
          "heldout_cv_mean", "heldout_cv_p95", "heldout_under_mean", "heldout_field_cv_mean",
          "heldout_field_cv_p95", "heldout_field_under_mean", "heldout_drift_share_mean",
          "on_front", "chosen")  # fmt: skip
