"""``agriuav falsify``: gradient search for the worst payload history of a family."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ._common import (
    add_sim_args,
    conditions_of,
    gains_of,
    number,
    out_path,
    positive_int,
    sim_config_of,
    vehicle_of,
)


def add_parser(sub) -> None:
    """The sub-command's arguments."""
    s = sub.add_parser(
        "falsify",
        help="search a family's payload histories for the worst case (gradient ascent)",
        description="Multi-start projected gradient ascent over a mass-profile family's "
        "parameters (within the ranges Monte-Carlo draws them from) for the histories that "
        "maximise the z tracking error, or most violate an STL requirement "
        "(agriuav_jax.analysis.stl, "
        "e.g. 'always[2,T] |e_z| <= 0.5'). The budget counts rollouts (a value-and-gradient "
        "at its measured cost). Writes DIR/worst/00.json, 01.json ... (mass-file format, "
        "worst first: agriuav simulate --mass-file reproduces each), DIR/report.json "
        "(objective, value, values, robustness, rollouts_used, wall_s, parameters) and "
        "DIR/worst_cases.png. Under conditions with wind (field) the mean wind's speed and "
        "heading are searched too, and each worst case comes with DIR/worst/NN.conditions.json "
        "(simulate it with --conditions that file).",
    )
    s.add_argument(
        "--wind-max",
        type=float,
        default=None,
        metavar="M_PER_S",
        help="top of the searched mean wind speed [m/s], 0-30 (default 6; conditions with "
        "wind only)",
    )
    s.add_argument(
        "--airframe-min",
        type=float,
        default=None,
        metavar="KG",
        help="also search the airframe's mass in [KG, m_hat = 1.121 kg] (default: the "
        "airframe is m_hat, as in the Monte-Carlo families); the controller still believes "
        "m_hat. 1.0089 = 0.9 m_hat, the certificate's lower mass",
    )
    s.add_argument(
        "--family",
        required=True,
        choices=("step", "ramp", "spray", "drop"),
        help="the family whose parameters are searched (docs/falsification.md)",
    )
    what = s.add_mutually_exclusive_group(required=True)
    what.add_argument(
        "--objective", choices=("z_rmse", "max_abs_z"), help="maximise this z error [m]"
    )
    what.add_argument("--requirement", metavar="STL", help="minimise this requirement's robustness")
    s.add_argument(
        "--budget",
        type=positive_int("--budget"),
        required=True,
        help="rollouts to spend, >= --starts (a value-and-gradient costs its measured multiple)",
    )
    s.add_argument(
        "--starts", type=positive_int("--starts"), default=8, help="starts, vmapped (default 8)"
    )
    s.add_argument(
        "--seed",
        type=number("--seed", int, 0, strict=False),
        default=0,
        help="seed of the random starts (default 0)",
    )
    add_sim_args(s)
    s.add_argument(
        "--out",
        type=out_path,
        default=Path("out/falsify"),
        help="output directory (default out/falsify)",
    )


def run(args) -> int:
    from tqdm import tqdm

    from .. import plots
    from ..analysis import stl
    from ..analysis.falsifier import falsify
    from ..field.conditions import conditions_to_dict
    from ..io import check_output_dir, output_dir, write_json
    from ..model.reference import make_reference

    config = sim_config_of(args)
    cond = conditions_of(args, config.dt)
    requirement = stl.parse(args.requirement) if args.requirement is not None else None
    if args.budget < args.starts:
        raise ValueError(
            f"--budget must be >= --starts ({args.starts}) rollouts, got {args.budget}"
        )
    if args.wind_max is not None:
        if not cond.wind.on:
            raise ValueError("--wind-max needs conditions with wind (e.g. --conditions field)")
        if not (math.isfinite(args.wind_max) and 0.0 <= args.wind_max <= 30.0):
            raise ValueError(f"--wind-max must lie in [0, 30] m/s, got {args.wind_max}")
    vehicle = vehicle_of(args)
    m_hat = vehicle.params.m_hat
    if args.airframe_min is not None and not (
        math.isfinite(args.airframe_min) and 0.0 < args.airframe_min <= m_hat
    ):
        raise ValueError(f"--airframe-min must lie in (0, {m_hat:g}] kg, got {args.airframe_min}")
    check_output_dir(args.out, args.force)
    gains, _ = gains_of(args)
    reference = make_reference(args.trajectory)
    bar = tqdm(desc=f"falsify ({args.family})", unit="iter")

    def progress(row):
        bar.set_postfix(worst=f"{row['best']:.4g}", rollouts=f"{row['rollouts']:.0f}")
        bar.update(1)

    r = falsify(
        gains,
        args.family,
        objective=args.objective,
        requirement=requirement,
        budget=args.budget,
        starts=args.starts,
        seed=args.seed,
        reference=reference,
        config=config,
        conditions=cond,
        params=vehicle.params,
        family_config=vehicle.family_config(),
        progress=progress,
        **({} if args.wind_max is None else {"wind_speed_max": args.wind_max}),
        airframe_min=args.airframe_min,
    )
    bar.close()
    t_s, z_err = _worst_z_errors(r, vehicle.params, gains, reference, config, cond)
    report = {
        "objective": r["objective"],
        "requirement": args.requirement,
        "family": args.family,
        "value": r["values"][0],
        "values": r["values"],
        "robustness": r.get("robustness"),
        "rollouts_used": r["rollouts_used"],
        "budget": args.budget,
        "grad_cost": r["grad_cost"],
        "wall_s": r["wall_s"],
        "starts": args.starts,
        "seed": args.seed,
        "T": config.T,
        "dt": config.dt,
        "trajectory": args.trajectory,
        "gains": str(args.gains) if args.gains else "LMI seed (synthesize)",
        "conditions": conditions_to_dict(cond),
        "wind_searched": "conditions" in r,
        "bounds": r["bounds"],
        "params": r["params"],
        "step_up": r["up"] if args.family == "step" else None,
        "trace": r["trace"],
    }
    with output_dir(args.out, args.force) as tmp:
        (tmp / "worst").mkdir()
        for i, (t, m) in enumerate(zip(r["times"], r["masses"], strict=True)):
            write_json(tmp / "worst" / f"{i:02d}.json", {"times": t, "masses": m})
            if "conditions" in r:  # its mean wind: simulate with --conditions this file
                write_json(
                    tmp / "worst" / f"{i:02d}.conditions.json",
                    conditions_to_dict(r["conditions"][i]),
                )
        write_json(tmp / "report.json", report)
        fig = plots.falsification_figure(r, t_s, z_err)
        plots.save_figure(fig, tmp / "worst_cases.png")
    what = args.requirement or args.objective
    print(
        f"worst {args.family} history for {what}: {r['values'][0]:.6g} "
        f"({r['rollouts_used']:.0f} rollouts, {r['wall_s']:.0f} s); wrote {args.out}/"
    )
    return 0


def _worst_z_errors(r: dict, params, gains, reference, config, cond):
    """The z error (k, S) [m] at the times (S,) [s] of the (at most) four worst histories of
    the search ``r``, each under its own mean wind when the wind was searched."""
    import jax.numpy as jnp

    from ..model.mass import MassProfile
    from ..sim.rollout import simulate_batch

    k = min(4, len(r["values"]))
    prof = MassProfile(jnp.asarray(r["times"][:k]), jnp.asarray(r["masses"][:k]))
    if "conditions" not in r:
        sols = simulate_batch(params, gains, prof, reference, config=config, conditions=cond)
        return np.asarray(sols.t)[0], np.asarray(sols.state)[..., 2] - np.asarray(sols.ref)[..., 2]
    sols = [
        simulate_batch(
            params,
            gains,
            MassProfile(prof.times[i : i + 1], prof.masses[i : i + 1]),
            reference,
            config=config,
            conditions=r["conditions"][i],
        )
        for i in range(k)
    ]
    z_err = np.concatenate([np.asarray(x.state)[..., 2] - np.asarray(x.ref)[..., 2] for x in sols])
    return np.asarray(sols[0].t)[0], z_err
