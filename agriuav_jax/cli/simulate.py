"""``agriuav simulate``: one closed-loop rollout, its metrics, trajectory and figures."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ._common import (
    add_sim_args,
    conditions_of,
    gains_of,
    out_path,
    positive_float,
    sim_config_of,
    vehicle_of,
    write_case,
)


def add_parser(sub) -> None:
    """The sub-command's arguments."""
    from ..model.mass import SCENARIOS

    s = sub.add_parser(
        "simulate",
        help="one closed-loop rollout of a paper scenario: metrics.json, trajectory.npz, figures",
        description="Run one paper mass scenario (SPEC §4) on a reference trajectory and write "
        "DIR/metrics.json (SPEC §7), DIR/trajectory.npz (t (N,), state (N,12), ref (N,3), "
        "mass (N,), rotor_speeds (N,4)) and PNG figures.",
    )
    which = s.add_mutually_exclusive_group(required=True)
    which.add_argument("--scenario", choices=sorted(SCENARIOS), help="mass scenario (paper §4)")
    which.add_argument(
        "--mass-file",
        type=Path,
        metavar="FILE",
        help='JSON {"times": [s], "masses": [kg]}: a piecewise-linear mass '
        "profile (SPEC §4; equal times make a jump)",
    )
    which.add_argument(
        "--plan",
        type=Path,
        metavar="FILE",
        help="a QGroundControl .plan flown as it is (docs/missions.md, 'A plan flown'): its "
        "path, holds and speeds, the mass stepping at each DO_GRIPPER/DO_WINCH release; "
        "sets the horizon (--T and --trajectory are not used) and adds per-leg and "
        "per-waypoint tracking to metrics.json",
    )
    s.add_argument(
        "--payload",
        type=positive_float("--payload"),
        default=None,
        metavar="KG",
        help="with --plan: the mass of each payload its items release or take on [kg] "
        "(default the vehicle file's: its maximum take-off mass less the airframe's, shared "
        "among the most on board at once)",
    )
    s.add_argument(
        "--max-steps",
        type=positive_float("--max-steps"),
        default=2e8,
        help="with --plan: the most rollout steps its path may take, checked before anything "
        "is compiled (2e8: 55 h of flight at --dt 0.001)",
    )
    s.add_argument(
        "--terrain",
        choices=("flat",),
        default=None,
        help="with --plan: fly heights above the terrain (frame 10) over a flat ground at the "
        "home's altitude (default: such items are refused)",
    )
    add_sim_args(s)
    s.add_argument(
        "--out",
        type=out_path,
        default=None,
        help="output directory (default out/SCENARIO-TRAJECTORY)",
    )


def run(args) -> int:
    import jax

    from ..field.conditions import conditions_to_dict
    from ..io import check_output_dir, output_dir, write_json
    from ..mission.paper import run_scenarios
    from ..model.mass import load_mass_profile
    from ..model.reference import make_reference
    from ..sim.rollout import simulate

    if args.plan is not None:
        return _run_plan(args)
    if args.payload is not None or args.terrain is not None:
        raise ValueError("--payload and --terrain go with --plan")
    config = sim_config_of(args)
    cond = conditions_of(args, config.dt)
    name = args.scenario or args.mass_file.stem
    out = args.out or Path("out") / f"{name}-{args.trajectory}"
    check_output_dir(out, args.force)
    vehicle = vehicle_of(args)
    gains, _ = gains_of(args)
    profile = load_mass_profile(args.mass_file, vehicle.profile_range) if args.mass_file else None
    if profile is None and not vehicle.is_paper:
        raise ValueError(
            f"--scenario is the paper's airframe's (SPEC §4): for --vehicle {vehicle.name} give "
            "a --mass-file, or run 'agriuav reproduce --vehicle' (its scaled scenarios)"
        )
    t0 = time.perf_counter()
    if profile is None:
        sol = run_scenarios(
            gains, names=(name,), trajectory=args.trajectory, config=config, conditions=cond
        )[name]
    else:
        sol = simulate(
            vehicle.params,
            gains,
            profile,
            make_reference(args.trajectory),
            config=config,
            conditions=cond,
        )
    jax.block_until_ready(sol)
    wall = time.perf_counter() - t0
    with output_dir(out, args.force) as tmp:
        m = write_case(tmp, name, sol, f"{name} / {args.trajectory}")
        extra = {} if vehicle.is_paper else {"vehicle": vehicle.record()}
        write_json(tmp / "metrics.json", {**m, "conditions": conditions_to_dict(cond), **extra})
    print(
        f"{name}: RMSE xyz {m['rmse']['xyz']:.4f} m, z {m['rmse']['z']:.4f} m, "
        f"diverged={m['diverged']} ({wall:.1f} s incl. compile)"
    )
    print(f"wrote {out}/")
    return 0


def _run_plan(args) -> int:
    """``agriuav simulate --plan``: the plan flown (:func:`~agriuav_jax.mission.plan_flight.
    fly_plan`), DIR/metrics.json with its ``plan`` section, trajectory.npz and figures."""
    import jax

    from ..field.conditions import conditions_to_dict
    from ..io import check_output_dir, output_dir, write_json
    from ..mission.budget import Budget, speed_warning
    from ..mission.plan import read_plan
    from ..mission.plan_flight import check_steps, fly_plan, plan_path

    name = args.plan.stem
    out = args.out or Path("out") / f"{name}-plan"
    check_output_dir(out, args.force)
    plan = read_plan(args.plan, terrain=args.terrain)
    budget = Budget(max_steps=args.max_steps)
    vehicle = vehicle_of(args)
    path = check_steps(plan_path(plan, limits=vehicle.limits), args.dt, budget)  # before gains
    if path.capped:  # said, and written in metrics.json
        top = max(plan.waypoints[k + 1].speed or plan.hover_speed for k in path.capped)
        print(speed_warning(vehicle, len(path.capped), top), file=sys.stderr)
    gains, _ = gains_of(args)
    save_every = args.save_every or 10
    cond = conditions_of(args, args.dt)
    t0 = time.perf_counter()
    flight = fly_plan(vehicle, gains, plan, args.payload, conditions=cond, dt=args.dt,
                      save_every=save_every, budget=budget, path=path)  # fmt: skip
    jax.block_until_ready(flight.solution)
    wall = time.perf_counter() - t0
    record = {
        "file": str(args.plan),
        "waypoints": len(path.waypoints),
        "duration_s": path.end,
        "speed_capped_legs": list(path.capped),
        "speed_limit_m_s": vehicle.limits.speed,
        "payload_kg": flight.payload,
        "mass_breakpoints": {
            "times_s": flight.mass.times.tolist(),
            "masses_kg": flight.mass.masses.tolist(),
        },  # fmt: skip
        **flight.metrics,
    }
    with output_dir(out, args.force) as tmp:
        m = write_case(tmp, name, flight.solution, f"{name} (plan)")
        extra = {} if vehicle.is_paper else {"vehicle": vehicle.record()}
        write_json(
            tmp / "metrics.json",
            {**m, "plan": record, "conditions": conditions_to_dict(cond), **extra},
        )
    reached = flight.metrics["reached"]
    print(
        f"{name}: {len(path.waypoints)} waypoints in {path.end:.1f} s, {reached} reached within "
        f"their acceptance radius (closest approach at most "
        f"{flight.metrics['max_closest_m']:.3f} m), RMSE xyz {m['rmse']['xyz']:.4f} m, "
        f"diverged={m['diverged']} ({wall:.1f} s incl. compile)"
    )
    print(f"wrote {out}/")
    return 0
