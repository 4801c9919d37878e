"""The plan optimised through the differentiable sortie against a user's two baselines
(issue 50 §1, §2, §4), judged on held-out winds.

The 200 × 100 m field on the heavy sprayer (``paper-adaptive``'s seed, ``field``
conditions, 2 ms), a forecast wind of ``--wind`` m/s towards ``--towards`` (compass; the
draws within ±1 m/s and ±20°). Three plans:

- the **rule of thumb**: the spacing the pattern's effective swath, the rows across the
  forecast wind, flown as planned;
- the **grid search** over the spacing's × the height's changes on that route, with as
  many loss evaluations as the gradient's cost (a reverse-mode step: three forwards);
- the **optimised** plan: Adam on the row offsets, the spacing and the height from the
  rule of thumb, ``--steps`` steps on ``--n`` draws (common random numbers).

Each is flown on ``--heldout`` held-out draws (another seed). Prints and writes the
``plan-optimisation`` block of ``docs/plan-optimisation.md`` and
``docs/results/plan_optimisation.json``::

    python benchmarks/plan_optimisation.py
    python benchmarks/plan_optimisation.py --steps 4 --n 2 --heldout 4 --no-doc   # a look
"""

from __future__ import annotations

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
from agriuav_jax.mission.settings import FieldMission
from agriuav_jax.model.vehicle import load_vehicle
from agriuav_jax.tuning.plan_task import (
    Forecast,
    PlanProblem,
    grid_search,
    optimise,
    rule_of_thumb,
    warm_start,
)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docblock import bench_parser, publish  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: (metric, label, format)
ROWS = (("cv", "CV", "{:.1%}"), ("under", "under-dosed", "{:.1%}"),
        ("over", "over-dosed", "{:.1%}"), ("drift_share", "drift", "{:.2%}"))  # fmt: skip


def _stats(m: dict) -> dict:
    return {k: {"mean": float(np.mean(m[k])), "p95": float(np.percentile(m[k], 95))}
            for k, *_ in ROWS}  # fmt: skip


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--wind", type=float, default=4.0, help="forecast wind speed [m/s]")
    ap.add_argument("--towards", type=float, default=90.0, help="its heading [deg, compass]")
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--n", type=int, default=8, help="draws per step")
    ap.add_argument("--heldout", type=int, default=16)
    ap.add_argument("--lr", type=float, default=0.3)
    ap.add_argument("--warm-start", type=int, default=3, help="N: Adam from an N × N grid's best")
    args = ap.parse_args()
    t_start = time.perf_counter()
    vehicle = load_vehicle("heavy-sprayer")
    gains = get_controller("paper-adaptive").seed(synthesize(vehicle.params)[0], vehicle.params)
    forecast = Forecast(speed=args.wind, towards=args.towards)
    field = FieldMission(polygon=rectangle_field(200.0, 100.0))
    mission = rule_of_thumb(vehicle, field, forecast)
    problem = PlanProblem(vehicle, gains, mission, load_conditions("field"), forecast)
    train, heldout = problem.draws(1, args.n), problem.draws(1000, args.heldout)
    t0 = time.perf_counter()
    start = warm_start(problem, train, args.warm_start)
    best, history = optimise(
        problem,
        train,
        steps=args.steps,
        learning_rate=args.lr,
        progress=lambda k, v: print(f"step {k}: loss {v:.4f}", flush=True),
        start=start,
    )
    t_opt = time.perf_counter() - t0
    t0 = time.perf_counter()
    grid, points = grid_search(problem, train, 3 * args.steps + args.warm_start**2)
    t_grid = time.perf_counter() - t0
    plans = {"rule of thumb": problem.start, "grid search": grid, "optimised": best}
    judged = {name: _stats(problem.evaluate(p, heldout)) for name, p in plans.items()}
    losses = {name: problem.value(p, heldout) for name, p in plans.items()}
    wall = time.perf_counter() - t_start
    lines = [
        f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()} "
        f"({jax.devices()[0].platform}), JAX {jax.__version__}, `python "
        f"benchmarks/plan_optimisation.py --wind {args.wind:g} --towards {args.towards:g} "
        f"--steps {args.steps} --n {args.n} --heldout {args.heldout} --warm-start "
        f"{args.warm_start}`: the heavy sprayer "
        f"over the 200 × 100 m field, `field` conditions, 2 ms; rows along "
        f"{mission.angle:g}° {mission.spacing:.2f} m apart (the rule of thumb: the effective "
        f"swath, across the wind), {problem.lanes.rows} rows. {args.steps} Adam steps on "
        f"{args.n} draws from the best of a {args.warm_start} × {args.warm_start} grid "
        f"(the grid search gets as many loss evaluations, a gradient counted as three) in "
        f"{t_opt:.0f} s; the grid of {len(points)} points in {t_grid:.0f} s; "
        f"all of it, with the held-out flights, {wall:.0f} s.",
        "",
        f"Held out: {args.heldout} draws of seed 1000 (loss = CV + soft under-dosed + drift).",
        "",
        "| plan | loss | " + " | ".join(f"{label} mean | p95" for _, label, _ in ROWS) + " |",
        "|---|---|" + "---|---|" * len(ROWS),
    ]
    for name in plans:
        s = judged[name]
        cells = " | ".join(f"{fmt.format(s[k]['mean'])} | {fmt.format(s[k]['p95'])}"
                           for k, _, fmt in ROWS)  # fmt: skip
        lines.append(f"| {name} | {losses[name]:.4f} | {cells} |")
    p = best
    lines += [
        "",
        f"The optimised plan: spacing {float(p.spacing):+.2f} m, height {float(p.height):+.2f} "
        f"m, row offsets across the track [m] "
        f"{', '.join(f'{x:+.2f}' for x in np.asarray(p.offsets))}; "
        f"the grid's best: spacing {float(grid.spacing):+.2f} m, height "
        f"{float(grid.height):+.2f} m.",
    ]
    publish(args, lines, ROOT / "docs" / "plan-optimisation.md", "plan-optimisation")
    if not args.no_doc:
        write_json(ROOT / "docs" / "results" / "plan_optimisation.json", {
            "args": vars(args), "history": history, "grid": points, "heldout": judged,
            "heldout_loss": losses, "optimised": {k: np.asarray(v).tolist() for k, v in
                                                  best._asdict().items()},
        })  # fmt: skip


if __name__ == "__main__":
    main()
