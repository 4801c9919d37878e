"""A big job, stage by stage (issue 49 §1: "a big plan flies in minutes, not hours"): a
``--side`` × ``--side`` m field (740 m: 54.8 ha, the size of the public QGroundControl
survey in ``tests/data/``) sprayed by the heavy sprayer with refills, its stages timed on
their own (the route and its sorties planned with ruckig, the closed-loop rollout, the
liquid laid on the 1 m grid), and the public survey itself flown as a plan
(``agriuav simulate --plan``). Each stage runs once, its compilation included (seconds
against minutes of flight).

Writes the ``big-plan`` block of ``docs/performance.md``::

    python benchmarks/big_plan.py
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import jax

from agriuav_jax.field.conditions import IDEAL
from agriuav_jax.flight import get_controller
from agriuav_jax.gains.synthesis import synthesize
from agriuav_jax.mission import fly_plan, read_plan, rectangle_field
from agriuav_jax.mission.settings import FieldMission
from agriuav_jax.mission.spraying import outcome, pattern_of, prepare
from agriuav_jax.model.vehicle import load_vehicle
from agriuav_jax.sim.rollout import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docblock import bench_parser, publish  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _timed(f):
    t0 = time.perf_counter()
    out = jax.block_until_ready(f())
    return out, time.perf_counter() - t0


def field_job(side: float, cell: float) -> dict:
    """The stages of a ``side`` × ``side`` m field with refills on the heavy sprayer."""
    vehicle = load_vehicle("heavy-sprayer")
    lmi, _ = synthesize(vehicle.params)
    gains = get_controller("paper-adaptive").seed(lmi, vehicle.params)
    mission = FieldMission(
        polygon=rectangle_field(side, side), spacing=vehicle.spray.swath or 9.0,
        rate=vehicle.spray.rate or 20.0, refill=120.0,
    ).check()  # fmt: skip
    pattern = pattern_of(vehicle)
    setup, t_plan = _timed(lambda: prepare(vehicle, mission, IDEAL, pattern, cell, 1e-3, 100))
    plan = setup.plan
    sol, t_fly = _timed(lambda: simulate(
        vehicle.params, gains, plan.sortie.profile, plan.ref, config=setup.config))  # fmt: skip
    (dose, m), t_lay = _timed(lambda: outcome(sol, setup, mission.rate, pattern, setup.wind))
    out = {
        "plan_s": t_plan, "fly_s": t_fly, "lay_s": t_lay,
        "flight_s": float(plan.sortie.end), "sorties": int(plan.sortie.sorties),
        "waypoints": len(plan.waypoints), "steps": round(setup.config.T / 1e-3),
        "grid": tuple(setup.grid.shape), "cv": float(m["cv"]),
        "diverged": bool(m["diverged"]),
    }  # fmt: skip
    return out


def survey_flown() -> dict:
    """The public survey (``tests/data/qgc_survey.plan``) flown as a plan on the paper's
    airframe."""
    plan = read_plan(ROOT / "tests" / "data" / "qgc_survey.plan")
    lmi, _ = synthesize()
    flight, t = _timed(lambda: fly_plan(load_vehicle("paper"), lmi, plan))
    out = {
        "wall_s": t, "flight_s": flight.path.end, "waypoints": len(flight.path.waypoints),
        "reached": flight.metrics["reached"], "closest_max_m": flight.metrics["max_closest_m"],
    }  # fmt: skip
    return out


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--side", type=float, default=740.0, help="the field's side [m] (740)")
    ap.add_argument("--cell", type=float, default=1.0, help="the dose grid's cell [m] (1)")
    args = ap.parse_args()
    f = field_job(args.side, args.cell)
    s = survey_flown()
    ha = args.side**2 / 1e4
    lines = [
        f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()} "
        f"({jax.devices()[0].platform}, JAX {jax.__version__}), `python benchmarks/big_plan.py`; "
        "each stage once, its compilation included.",
        "",
        "| job | what it is | planned | flown | laid | total |",
        "|---|---|---|---|---|---|",
        f"| {args.side:g} × {args.side:g} m field ({ha:.1f} ha), heavy sprayer, "
        f"`--refill` (120 s) | "
        f"{f['waypoints']} waypoints, {f['sorties']} sorties, {f['flight_s']:.0f} s of flight "
        f"({f['steps']:,} steps), grid {f['grid'][0]} × {f['grid'][1]} | {f['plan_s']:.1f} s | "
        f"{f['fly_s']:.1f} s | {f['lay_s']:.1f} s | "
        f"{f['plan_s'] + f['fly_s'] + f['lay_s']:.1f} s |",
        f"| `tests/data/qgc_survey.plan` flown (`agriuav simulate --plan`), paper airframe | "
        f"{s['waypoints']} waypoints, {s['flight_s']:.0f} s of flight, {s['reached']} reached "
        f"(closest approach at most {s['closest_max_m']:.2f} m) | | {s['wall_s']:.1f} s | | "
        f"{s['wall_s']:.1f} s |",
        "",
        f"The field's CV {f['cv']:.1%}, diverged {f['diverged']}.",
    ]
    publish(args, lines, ROOT / "docs" / "performance.md", "big-plan",
            "## A big job, stage by stage (`benchmarks/big_plan.py`)")  # fmt: skip


if __name__ == "__main__":
    main()
