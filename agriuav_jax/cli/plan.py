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
        "(drift compensation), the spacing and the height, within bounds, on --n wind "
        "draws per step (the same draws each step), differentiating the loss "
        "(--cv-weight · CV + --under-weight · soft under-dosed share + --drift-weight · "
        "drift share) through the deposit, the closed-loop rollout and the route, under "
        "--conditions (default field). --heldout other draws judge it against the rule of "
        "thumb (and with --grid a spacing × height grid search at the same cost). Writes "
        "DIR/plan.json (the parameters and the plan they give), DIR/report.json "
        "(held-out metrics, the history), DIR/history.csv, DIR/plan.png (dose maps "
        "before and after, the CV against the wind) and, where the field's place is "
        "known, DIR/mission.plan.",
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
        help="the farthest a row may move across the track [m] (5)",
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
    and the :class:`~agriuav_jax.tuning.plan_task.PlanProblem` (every input checked and the
    job sized before the gains are made or anything compiles)."""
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
    height = mission.height or vehicle.spray.height  # the bounds keep both above 0
    bounds = PlanBounds(
        offset=args.max_offset,
        spacing=(max(-3.0, -0.5 * mission.spacing), 3.0),
        height=(max(-1.0, -0.5 * height), 1.5),
    ).check(mission.spacing, height)
    if args.gains is None and args.controller is None:
        args.controller = "paper-adaptive"
    gains, _ = gains_of(args)
    problem = PlanProblem(vehicle, gains, mission, cond, forecast, loss, bounds,
                          drift_compensation=args.drift_compensation)  # fmt: skip
    return vehicle, cond, mission, where, record, problem


def _whole_field(before: dict, after: dict, mission) -> str:
    """With headland laps, the whole field's held-out CV and under-dosed share before and
    after (what the loss was taken over), for the summary line; else nothing."""
    if not mission.headland_passes:
        return ""
    return (
        f"; whole field CV {before['field_cv'].mean():.1%} -> {after['field_cv'].mean():.1%}, "
        f"under-dosed {before['field_under'].mean():.1%} -> {after['field_under'].mean():.1%}"
    )


def run(args) -> int:
    import jax
    from tqdm import tqdm

    from ..io import check_output_dir
    from ..tuning.plan_task import grid_search, optimise, warm_start

    check_output_dir(args.out, args.force)
    vehicle, cond, mission, where, record, problem = _problem(args)
    bar = tqdm(total=args.steps + 1, desc="plan", unit="step")
    try:  # an error on a line of its own, not on the end of the bar's
        bar.set_postfix_str("compiles the sortie and its gradient")
        train = problem.draws(args.seed, args.n)
        held = problem.draws(args.seed + HELDOUT_SEED, args.heldout)

        def progress(k, value):
            bar.update()
            bar.set_postfix_str(f"loss {value:.4f}")

        if args.warm_start > 1:
            bar.set_postfix_str(f"a {args.warm_start} × {args.warm_start} grid to start from")
        start = warm_start(problem, train, args.warm_start)
        best, history = optimise(problem, train, steps=args.steps, learning_rate=args.lr,
                                 progress=progress, start=start)  # fmt: skip
        plans = {"rule of thumb": problem.start, "optimised": best}
        points = None
        if args.grid:
            bar.set_postfix_str("grid search")
            cost = 3 * args.steps + args.warm_start**2  # the optimiser's, in loss evaluations
            plans["grid search"], points = grid_search(problem, train, cost)
        judged = {name: problem.evaluate(p, held) for name, p in plans.items()}
        losses = {name: problem.value(p, held) for name, p in plans.items()}
        jax.block_until_ready(best)
    except BaseException:
        bar.close()
        raise
    bar.close()
    _write(args, vehicle, cond, problem, mission, plans, judged, losses, history, points, held,
           record)  # fmt: skip
    before, after = judged["rule of thumb"], judged["optimised"]
    print(
        f"{vehicle.name} on {where}: held-out CV {before['cv'].mean():.1%} -> "
        f"{after['cv'].mean():.1%}, under-dosed {before['under'].mean():.1%} -> "
        f"{after['under'].mean():.1%}, drift {before['drift_share'].mean():.2%} -> "
        f"{after['drift_share'].mean():.2%}{_whole_field(before, after, mission)} (loss "
        f"{losses['rule of thumb']:.4f} -> "
        f"{losses['optimised']:.4f}); spacing {float(best.spacing):+.2f} m, height "
        f"{float(best.height):+.2f} m"
    )
    if losses["optimised"] >= losses["rule of thumb"]:
        print("warning: the optimised plan does not beat the rule of thumb on the held-out "
              "draws (more --steps or --n?)", file=sys.stderr)  # fmt: skip
    print(f"wrote {args.out}/")
    return 0


def _write(args, vehicle, cond, problem, mission, plans, judged, losses, history, points,
           held, record) -> None:  # fmt: skip
    """Everything ``run`` writes (the module's description), atomically."""
    import math

    import numpy as np

    from ..field.conditions import conditions_to_dict
    from ..io import output_dir, write_csv, write_json
    from ..mission.coverage import rings
    from ..mission.plan_params import moved_route
    from ..mission.plan_writer import job_plan
    from ..plots import dose_comparison_figure, save_figure

    bad = [n for n, v in losses.items() if not math.isfinite(v)]
    if bad:
        raise ValueError(f"the held-out loss of {bad[0]} came out non-finite: nothing is written")
    best, lanes = plans["optimised"], problem.lanes
    route = moved_route(problem.setup.plan, lanes, best)
    spacing = lanes.spacing + float(best.spacing)
    summary = {name: {k: {"mean": float(np.mean(v)), "p95": float(np.percentile(v, 95))}
                      for k, v in m.items() if k != "diverged"}
               for name, m in judged.items()}  # fmt: skip
    speed = np.asarray(held[2])
    order = np.argsort(speed)
    with output_dir(args.out, args.force) as tmp:
        write_json(tmp / "plan.json", {
            "offsets_m": np.asarray(best.offsets).tolist(),
            "spacing_change_m": float(best.spacing), "height_change_m": float(best.height),
            "spacing_m": spacing, "height_m": float(route.height), "angle_deg": mission.angle,
            "rows": route.rows.tolist(), "waypoints": route.waypoints.tolist(),
            "rate_l_ha": mission.rate,
            "vehicle": vehicle.record(), "conditions": conditions_to_dict(cond), **record,
        })  # fmt: skip
        write_json(tmp / "report.json", {
            "heldout": summary, "heldout_loss": losses,
            "heldout_draws": {"wind_speed": speed.tolist(),
                              "wind_towards_deg": np.asarray(held[3]).tolist(),
                              **{f"cv_{n.replace(' ', '_')}": m["cv"].tolist()
                                 for n, m in judged.items()}},
            "diverged": {n: int(np.sum(m["diverged"])) for n, m in judged.items()},
            "history": history, "grid": points, "forecast": dataclasses.asdict(problem.forecast),
            "loss": dataclasses.asdict(problem.loss_weights),
            "bounds": dataclasses.asdict(problem.bounds), "steps": args.steps, "n": args.n,
            "heldout_n": args.heldout, "seed": args.seed, "dt_s": problem.setup.config.dt,
            "drift_compensation": args.drift_compensation, "lead_in_s": mission.lead_in,
        })  # fmt: skip
        write_csv(tmp / "history.csv", ["step", "loss"], ([h["step"], h["loss"]] for h in history))
        centres = problem.setup.grid.centres()
        maps = {n: (problem.mean_dose(plans[n], held), centres) for n in plans}
        key = "field_cv" if mission.headland_passes else "cv"  # what the loss was over
        cv = {n: (speed[order], judged[n][key][order]) for n in plans}
        fig = dose_comparison_figure(maps, rings(mission.shape())[0], mission.rate, cv)
        save_figure(fig, tmp / "plan.png")
        if mission.home is not None:
            moved = dataclasses.replace(mission, spacing=spacing)
            write_json(tmp / "mission.plan", job_plan(mission.home, route, moved, route.speed))
