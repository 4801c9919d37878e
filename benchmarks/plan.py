"""Issue 50 §6: the plan's targets on the heavy sprayer, under winds whose heading the plan
cannot know, with and without drift compensation in flight.

The 200 × 100 m field under ``field`` (``paper-adaptive``'s seed, 2 ms), the Monte-Carlo's
winds: uniform in [0, ``--wind-max``] m/s at any heading. For each of drift compensation
off and on (:mod:`agriuav_jax.flight.drift_guidance`, with its 30 s lead-in), the rule of
thumb (the effective swath, rows along 0°) and the plan optimised by gradient through the
sortie (the 3 × 3 warm start, ``--steps`` Adam steps on ``--n`` draws), and a third
optimisation, compensated, whose loss weighs the drift ``--drift-weight`` times; all judged
on the same ``--heldout`` draws of a seed the optimiser never saw (1000), against §6's
targets: mean CV ≤ 15 %, p95 ≤ 22 %, under-dosed ≤ 10 %, drift ≤ 1 %, time ≤ 1.3 × the
default plan's. Prints and writes the ``plan-targets`` block of ``docs/spraying.md`` and
``docs/results/plan_targets.json`` (``--field notched``: the 200 × 100 m field less its
notch, ``benchmarks/spray_field.py``'s, block ``plan-targets-notched``; ``--field FILE``: a
field boundary file, block ``plan-targets-`` its name)::

    python benchmarks/plan.py
    python benchmarks/plan.py --field notched
    python benchmarks/plan.py --field tests/data/field_with_pond.geojson
    python benchmarks/plan.py --steps 2 --n 2 --heldout 2 --no-doc   # a look

``--row-ends M`` lets every optimisation cut each row's sprayed line by up to M m at either
end (``PlanParams.ends``; the rule of thumb sprays end to end), ``--headland-passes N``
flies N headland laps (their legs' shifts optimised; the targets then judged on the whole
field, the headland included), and ``--only weighted`` flies only the compensated,
drift-weighted optimisation (its rule of thumb beside it): the docs block is then
``plan-targets`` + the field's suffix + ``-laps-N`` and ``-row-ends``. The time is always
against the rule of thumb without laps or a lead-in.
"""

from __future__ import annotations

import dataclasses
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np

from agriuav_jax.field.conditions import load_conditions
from agriuav_jax.flight import get_controller
from agriuav_jax.gains.synthesis import synthesize
from agriuav_jax.io import write_json
from agriuav_jax.mission import rectangle_field
from agriuav_jax.mission.settings import DRIFT_LEAD_IN, FieldMission
from agriuav_jax.mission.spraying import plan_field
from agriuav_jax.model.vehicle import load_vehicle
from agriuav_jax.tuning.plan_task import (
    Forecast,
    PlanBounds,
    PlanLoss,
    PlanProblem,
    optimise,
    rule_of_thumb,
    warm_start,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docblock import bench_parser, publish  # noqa: E402
from spray_field import notched  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: (metric, label, target on the mean, target on the p95)
TARGETS = (("cv", "CV", 0.15, 0.22), ("under", "under-dosed", 0.10, None),
           ("drift_share", "drift", 0.01, None))  # fmt: skip
TIME_MAX = 1.3


#: The same targets over the whole field, its headland included: with headland laps
#: (``--headland-passes``), which are there to dose the edges.
FIELD_TARGETS = (("field_cv", "whole-field CV", 0.15, 0.22),
                 ("field_under", "whole-field under-dosed", 0.10, None), TARGETS[2])  # fmt: skip


def _judge(problem: PlanProblem, params, heldout) -> dict:
    m = problem.evaluate(params, heldout)
    keys = {k for k, *_ in TARGETS + FIELD_TARGETS}
    out = {k: {"mean": float(np.mean(m[k])), "p95": float(np.percentile(m[k], 95))}
           for k in sorted(keys)}  # fmt: skip
    out["diverged"] = int(np.sum(m["diverged"]))
    out["time_s"] = float(problem.setup.plan.sortie.end)
    return out


def _field(which: str) -> tuple[FieldMission, str, str]:
    """The field ``--field`` names: its mission (no spacing yet), its words for the docs
    and the docs block's suffix."""
    if which == "rectangle":
        return FieldMission(polygon=rectangle_field(200.0, 100.0)), "the 200 × 100 m field", ""
    if which == "notched":
        m = FieldMission(polygon=notched(200.0, 100.0))
        return m, "the 200 × 100 m field less its 30 m notch", "-notched"
    from agriuav_jax.mission.boundary import read_field

    b = read_field(which)
    simple = len(b.parts) == 1 and len(b.parts[0]) == 1
    m = FieldMission(polygon=b.parts[0][0], parts=None if simple else b.parts, home=b.home)
    return m, f"the field of `{which}`", "-" + Path(which).stem.replace("_", "-")


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument(
        "--field", default="rectangle", help="rectangle (200 × 100 m), notched, or a field file"
    )
    ap.add_argument("--wind-max", type=float, default=6.0, help="the strongest wind [m/s]")
    ap.add_argument("--rate", type=float, default=None,
                    help="the application rate [L/ha] (default the mission's, 20): a field "
                    "larger than one tank needs a lower one")  # fmt: skip
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--n", type=int, default=4, help="draws per step")
    ap.add_argument("--heldout", type=int, default=16)
    ap.add_argument(
        "--drift-weight",
        type=float,
        default=5.0,
        help="the drift's weight in the loss of a third optimisation (compensated)",
    )
    ap.add_argument(
        "--row-ends",
        type=float,
        default=0.0,
        help="each row end's cut may reach M m (0: the rows sprayed end to end)",
    )
    ap.add_argument(
        "--headland-passes",
        type=int,
        default=0,
        help="headland laps around the field (each its legs' shifts), judged on the whole field",
    )
    ap.add_argument(
        "--rows-search",
        type=int,
        default=0,
        metavar="R",
        help="the drift-weighted optimisation searches K - R ... K + R rows (within 1.3 × "
        "the time), each optimised; the front of CV against time is written",
    )
    ap.add_argument(
        "--only",
        choices=("all", "weighted"),
        default="all",
        help="all three optimisations, or only the compensated drift-weighted one",
    )
    args = ap.parse_args()
    t_start = time.perf_counter()
    vehicle = load_vehicle("heavy-sprayer")
    gains = get_controller("paper-adaptive").seed(synthesize(vehicle.params)[0], vehicle.params)
    forecast = Forecast(wind_max=args.wind_max)
    base, words, suffix = _field(args.field)
    if args.rate is not None:
        base = dataclasses.replace(base, rate=args.rate)
    field = rule_of_thumb(vehicle, base, forecast)
    rows, walls, front = {}, {}, None
    default_time = float(plan_field(vehicle, field).sortie.end)  # no lead-in, no laps
    targets = TARGETS
    if args.headland_passes:
        base = dataclasses.replace(base, headland_passes=args.headland_passes)
        field = rule_of_thumb(vehicle, base, forecast)
        targets, suffix = FIELD_TARGETS, suffix + f"-laps-{args.headland_passes}"
    runs = ((False, 1.0), (True, 1.0), (True, args.drift_weight))
    if args.only == "weighted":
        runs = runs[2:]
    suffix += "-row-ends" if args.row_ends else ""
    suffix += f"-rows-{args.rows_search}" if args.rows_search else ""
    for comp, weight in runs:
        t0 = time.perf_counter()
        mission = dataclasses.replace(field, lead_in=DRIFT_LEAD_IN if comp else 0.0)

        def build(m, comp=comp, weight=weight):
            return PlanProblem(vehicle, gains, m, load_conditions("field"), forecast,
                               PlanLoss(drift=weight), PlanBounds(row_end=args.row_ends),
                               drift_compensation=comp,
                               row_ends=args.row_ends > 0)  # fmt: skip

        problem = build(mission)
        heldout = problem.draws(1000, args.heldout)
        tag = f"compensation {'on' if comp else 'off'}"
        rows.setdefault(f"rule of thumb, {tag}", _judge(problem, problem.start, heldout))
        if args.rows_search and weight != 1.0:  # the outer search: each candidate's front
            problem, best, front = _search(args, vehicle, mission, build, default_time)
            heldout = problem.draws(1000, args.heldout)
        else:
            train = problem.draws(1, args.n)
            best, _ = optimise(problem, train, steps=args.steps,
                               start=warm_start(problem, train, 3))  # fmt: skip
        name = f"optimised, {tag}" + (f", drift weight {weight:g}" if weight != 1.0 else "")
        rows[name] = _judge(problem, best, heldout)
        rows[name]["plan"] = {
            "spacing_change_m": float(best.spacing),
            "height_change_m": float(best.height),
            "row_ends_m": None if best.ends is None else np.asarray(best.ends).tolist(),
        }
        walls[name] = time.perf_counter() - t0
        print(f"{name}: {walls[name]:.0f} s", flush=True)
    wall = time.perf_counter() - t_start
    lines = [
        f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()} "
        f"({jax.devices()[0].platform}), JAX {jax.__version__}, `python benchmarks/plan.py "
        f"--wind-max {args.wind_max:g} --steps {args.steps} --n {args.n} --heldout "
        f"{args.heldout} --drift-weight {args.drift_weight:g}"
        + ("" if args.field == "rectangle" else f" --field {args.field}")
        + ("" if args.rate is None else f" --rate {args.rate:g}")
        + ("" if not args.row_ends else f" --row-ends {args.row_ends:g}")
        + ("" if not args.headland_passes else f" --headland-passes {args.headland_passes}")
        + ("" if not args.rows_search else f" --rows-search {args.rows_search}")
        + ("" if args.only == "all" else f" --only {args.only}")
        + f"`: the heavy sprayer over {words} under `field`, winds "
        f"uniform in [0, {args.wind_max:g}] m/s at any heading; rows along {field.angle:g}° "
        f"{field.spacing:.2f} m apart (the rule of thumb); each optimisation a 3 × 3 start "
        f"and {args.steps} Adam steps on {args.n} draws, its loss CV + soft under-dosed + "
        f"drift × a weight (1 unless said; "
        + ", ".join(f"{n}: {w:.0f} s" for n, w in walls.items())
        + f"); held out: {args.heldout} draws of seed 1000, the same for every plan; "
        f"{wall:.0f} s in all.",
        "",
        "| plan | "
        + " | ".join(f"{label} mean | p95" for _, label, *_ in targets)
        + " | time | diverged | meets §6 |",
        "|---|" + "---|---|" * len(targets) + "---|---|---|",
    ]
    for name, r in rows.items():
        ok = all(r[k]["mean"] <= mean and (p95 is None or r[k]["p95"] <= p95)
                 for k, _, mean, p95 in targets)  # fmt: skip
        ok = ok and r["time_s"] <= TIME_MAX * default_time and not r["diverged"]
        cells = " | ".join(f"{r[k]['mean']:.1%} | {r[k]['p95']:.1%}" for k, *_ in targets)
        ratio = r["time_s"] / default_time
        lines.append(f"| {name} | {cells} | {r['time_s']:.0f} s ({ratio:.2f} ×) | "
                     f"{r['diverged']} | {'yes' if ok else 'no'} |")  # fmt: skip
    lines += [
        "",
        "Targets (§6): CV mean ≤ 15 % and p95 ≤ 22 %, under-dosed ≤ 10 %, drift ≤ 1 %, time "
        f"≤ {TIME_MAX:g} × the default plan's ({default_time:.0f} s).",
    ]
    title = f"### The same on {words}" if suffix else "## The plan's targets (issue 50 §6)"
    extras = [w for w, on in (("headland laps", args.headland_passes),
                              ("the row ends' cuts", args.row_ends),
                              ("the number of rows searched", args.rows_search)) if on]  # fmt: skip
    if front is not None:
        lines += _front_lines(front, targets[0][0])
    if extras:
        title = f"### {words[0].upper()}{words[1:]}, with " + " and ".join(extras)
    publish(args, lines, ROOT / "docs" / "spraying.md", "plan-targets" + suffix, title)
    if not args.no_doc:
        name = "plan_targets" + suffix.replace("-", "_")
        write_json(ROOT / "docs" / "results" / f"{name}.json",
                   {"args": vars(args), "plans": rows, "front": front, "wall_s": wall})  # fmt: skip
        if front is not None:
            _front_figure(front, targets[0][0], default_time, rows, name)


def _search(args, vehicle, mission, build, default_time):
    """The outer search over the number of rows (``tuning.plan_task.search_rows``) within
    1.3 × ``default_time``: the pick's problem and parameters, and each candidate judged on
    the held-out draws (its time, refusal, training loss and held-out metrics)."""
    from agriuav_jax.tuning.plan_task import pareto, row_candidates, search_rows

    def fly(pr):
        train = pr.draws(1, args.n)
        best, history = optimise(pr, train, steps=args.steps, start=warm_start(pr, train, 3))
        return best, min(h["loss"] for h in history), history

    cands = row_candidates(vehicle, mission, args.rows_search, TIME_MAX * default_time)
    pick, cands = search_rows(cands, build, fly)
    front = []
    for c in cands:
        r = {"rows": c.rows, "spacing_m": c.spacing, "time_s": c.time, "refused": c.refused,
             "train_loss": c.loss if c.problem is not None else None}  # fmt: skip
        if c.problem is not None:
            r.update(_judge(c.problem, c.params, c.problem.draws(1000, args.heldout)))
        r["chosen"] = c is pick
        front.append(r)
        print(f"{c.rows} rows: {c.refused or 'flown'}", flush=True)
    flown = [r for r in front if r["train_loss"] is not None]
    key = "field_cv" if mission.headland_passes else "cv"
    on = pareto([r["time_s"] for r in flown], [r[key]["mean"] for r in flown])
    for r, o in zip(flown, on, strict=True):
        r["on_front"] = bool(o)
    return pick.problem, pick.params, front


def _front_lines(front, key: str) -> list[str]:
    """The search's candidates as a Markdown table."""
    lines = ["", "| rows | spacing | time | held-out CV mean / p95 | under-dosed | drift | "
             "on the front | picked |", "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    under = "field_under" if key == "field_cv" else "under"
    for r in front:
        if r["train_loss"] is None:
            lines.append(f"| {r['rows']} | {r['spacing_m']:.2f} m | {r['time_s']:.0f} s | "
                         f"refused: {r['refused']} | | | | |")  # fmt: skip
            continue
        lines.append(
            f"| {r['rows']} | {r['spacing_m']:.2f} m | {r['time_s']:.0f} s | "
            f"{r[key]['mean']:.1%} / {r[key]['p95']:.1%} | {r[under]['mean']:.1%} | "
            f"{r['drift_share']['mean']:.1%} | {'yes' if r['on_front'] else 'no'} | "
            f"{'yes' if r['chosen'] else ''} |"
        )
    return lines


def _front_figure(front, key: str, default_time: float, rows: dict, name: str) -> None:
    """docs/figures/NAME_front.png: the candidates' held-out CV against their time."""
    from agriuav_jax.plots import plan_front_figure, save_figure

    flown = [r for r in front if r["train_loss"] is not None]
    thumb = next(v for k, v in rows.items() if k.startswith("rule of thumb, compensation on"))
    time_s, cv = [r["time_s"] for r in flown], [r[key]["mean"] for r in flown]
    labels, on = [f"{r['rows']} rows" for r in flown], [r["on_front"] for r in flown]
    fig = plan_front_figure(time_s, cv, labels, on, TIME_MAX * default_time,
                            (thumb["time_s"], thumb[key]["mean"]))  # fmt: skip
    save_figure(fig, ROOT / "docs" / "figures" / f"{name}_front.png")


if __name__ == "__main__":
    main()
