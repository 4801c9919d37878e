"""Command-line interface: ``agriuav synthesize | simulate | reproduce``.

Every command validates its input before any work and exits with status 2 and a message
naming the field on bad input; outputs are written to a temporary directory and renamed
into place when complete.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["main", "build_parser"]


def _number(name: str, kind: type, minimum: float, strict: bool):
    """An argparse type: a finite ``kind`` (int or float) above ``minimum`` (``>`` if strict)."""
    op = ">" if strict else ">="

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"{name} must be {what}, got {text!r}") from None
        if not (math.isfinite(v) and (v > minimum if strict else v >= minimum)):
            prefix = "finite and " if kind is float else ""
            raise argparse.ArgumentTypeError(
                f"{name} must be {prefix}{op} {minimum:g}, got {text!r}"
            )
        return v

    return parse


def _positive_float(name: str):
    return _number(name, float, 0.0, strict=True)


def _nonneg_float(name: str):
    return _number(name, float, 0.0, strict=False)


def _positive_int(name: str):
    return _number(name, int, 1, strict=False)


def _nonneg_int(name: str):
    return _number(name, int, 0, strict=False)


def build_parser() -> argparse.ArgumentParser:
    """The ``agriuav`` argument parser (one sub-command per task)."""
    from .mass import SCENARIOS
    from .reference import TRAJECTORIES

    p = argparse.ArgumentParser(
        prog="agriuav",
        description="Differentiable simulator of a load-carrying agricultural UAV: T-S fuzzy "
        "PDC attitude control with LMI gains and a PID position loop (SI units throughout).",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    def add_controller(q):
        from .flight import CONTROLLERS

        q.add_argument(
            "--controller",
            choices=sorted(CONTROLLERS),
            default=None,
            help="the flight software (docs/controllers.md): its default (seed) parameters "
            "when no --gains is given, built on the LMI gains; with --gains, the file must "
            "name it (default: the file's, else paper)",
        )

    s = sub.add_parser(
        "synthesize",
        help="solve the LMIs (SPEC §6) and write K_pid, K_ts and their certificates as JSON",
        description="Solve the corrected eq. 30 with Clarabel for the 8 attitude vertices "
        "(K_ts, 8x3x9) and the translational error model (seed K_pid, 3x9), check the "
        "certificate, and write {K_pid, K_ts, certificate} as JSON.",
    )
    s.add_argument(
        "--eta",
        type=_nonneg_float("--eta"),
        default=0.5,
        help="attitude decay rate eta [1/s] (default 0.5)",
    )
    s.add_argument(
        "--pid-eta",
        type=_nonneg_float("--pid-eta"),
        default=0.3,
        help="position-loop decay rate [1/s] (default 0.3)",
    )
    s.add_argument(
        "--out", type=Path, default=Path("gains.json"), help="output JSON file (default gains.json)"
    )
    add_controller(s)

    def add_conditions(q):
        q.add_argument(
            "--conditions",
            default="ideal",
            metavar="{ideal,field,PATH.toml}",
            help="field conditions: motor lag, loop rates, GNSS/IMU sensing, estimator, wind "
            "(a preset or a TOML file naming what differs; docs/field-conditions.md; "
            "default ideal, the paper's plant)",
        )

    def add_sim_args(q):
        q.add_argument(
            "--trajectory",
            choices=sorted(TRAJECTORIES),
            default="helix",
            help="reference trajectory (SPEC §5; default helix)",
        )
        q.add_argument(
            "--T",
            type=_positive_float("--T"),
            default=50.0,
            help="horizon [s], a positive multiple of --dt (default 50)",
        )
        q.add_argument(
            "--dt",
            type=_positive_float("--dt"),
            default=0.001,
            help="integration step [s] (default 0.001)",
        )
        q.add_argument(
            "--save-every",
            type=_positive_int("--save-every"),
            default=None,
            help="keep every N-th step in trajectory.npz (default: 10, or a divisor of T/dt)",
        )
        q.add_argument(
            "--gains",
            type=Path,
            default=None,
            help="gains JSON from 'agriuav synthesize' (default: synthesize now)",
        )
        add_controller(q)
        q.add_argument("--force", action="store_true", help="replace a non-empty output directory")
        add_conditions(q)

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
    add_sim_args(s)
    s.add_argument(
        "--out", type=Path, default=None, help="output directory (default out/SCENARIO-TRAJECTORY)"
    )

    s = sub.add_parser(
        "reproduce",
        help="the paper's four scenarios: figures, metrics and the table",
        description="Run the four paper scenarios with the LMI gains, and again without "
        "integral action (the paper's lasting offset, SPEC §9.12); write per-case figures, "
        "metrics.json and trajectory.npz, and table.md / table.csv / metrics.json.",
    )
    add_sim_args(s)
    s.add_argument(
        "--out",
        type=Path,
        default=Path("out/reproduce"),
        help="output directory (default out/reproduce)",
    )

    from .montecarlo import BLOCK, FAMILIES

    s = sub.add_parser(
        "montecarlo",
        help="thousands of random payload histories: statistics, per-profile CSV, plots",
        description="Sample N mass profiles of a family (SPEC §4) from a seed, simulate them in "
        "chunks sharded across all JAX devices, and write DIR/summary.json (mean, std, median, "
        "p95, p99, max of every SPEC §7 metric; diverged count and rate), DIR/profiles.csv (one "
        "row per profile: family, parameters, metrics), DIR/run.json (timings, devices), "
        "DIR/z_error_percentiles.npz and plots. On a CPU every core becomes a JAX device "
        "unless XLA_FLAGS already sets --xla_force_host_platform_device_count.",
    )
    s.add_argument(
        "--n",
        type=_positive_int("--n"),
        required=True,
        help="number of mass profiles (rollouts), >= 1",
    )
    s.add_argument(
        "--family", choices=FAMILIES, default="mixed", help="mass-profile family (default mixed)"
    )
    s.add_argument(
        "--seed", type=_nonneg_int("--seed"), default=0, help="sampling seed, >= 0 (default 0)"
    )
    add_sim_args(s)
    s.add_argument(
        "--chunk",
        type=_positive_int("--chunk"),
        default=1024,
        help="rollouts per call, >= 1 (memory grows with it; default 1024)",
    )
    s.add_argument(
        "--block",
        type=_positive_int("--block"),
        default=BLOCK,
        help=f"rollouts vectorised together on a device (default {BLOCK})",
    )
    s.add_argument("--x64", action="store_true", help="float64 (to check float32 results)")
    s.add_argument(
        "--distributed",
        action="store_true",
        help="join JAX's multi-process runtime, with the coordinator, process count and id "
        "detected from a cluster launcher (SLURM, Open MPI, Kubernetes; docs/monte-carlo.md)",
    )
    s.add_argument(
        "--coordinator",
        metavar="HOST:PORT",
        default=None,
        help="several processes: address of process 0's coordinator (with --num-processes "
        "and --process-id); every process runs the same command, process 0 writes",
    )
    s.add_argument(
        "--num-processes",
        type=_positive_int("--num-processes"),
        default=None,
        help="several processes: how many take part, >= 1",
    )
    s.add_argument(
        "--process-id",
        type=_nonneg_int("--process-id"),
        default=None,
        help="several processes: this one's id in [0, --num-processes)",
    )
    s.add_argument(
        "--out",
        type=Path,
        default=Path("out/montecarlo"),
        help="output directory (default out/montecarlo); finished chunks are kept in "
        "DIR/chunks until the run completes",
    )
    s.add_argument(
        "--resume",
        action="store_true",
        help="finish an interrupted run in --out (killed, or stopped with Ctrl-C): same "
        "arguments required; the result equals an uninterrupted run's",
    )

    s = sub.add_parser(
        "certify",
        help="certificate of the whole closed loop over a mass range: decay, Lyapunov, margins",
        description="Linearise the simulator's exact discrete-time closed loop (plant, motor "
        "lag, controllers, estimator, delays, multi-rate holds; noise and turbulence off) over "
        "one hyperperiod at its hover trim for N masses of the range, and report spectral radii, "
        "decay rates, a common Lyapunov matrix (LMI) and the margins at the plant input. "
        "Writes DIR/report.json and figures. Exit status 0: certified; 3: analysed, not "
        "certified; 2: bad input.",
    )
    s.add_argument("--gains", type=Path, default=None, help="gains JSON (default: the LMI seed)")
    add_controller(s)
    add_conditions(s)
    s.add_argument(
        "--mass-range",
        nargs=2,
        type=_positive_float("--mass-range"),
        metavar=("LO", "HI"),
        default=None,
        help="masses [kg] to certify, LO < HI (default: the Monte-Carlo families' [m_hat, 3])",
    )
    s.add_argument(
        "--masses",
        type=_number("--masses", int, 2, strict=False),
        default=9,
        help="grid points over the range, both ends included, >= 2 (default 9)",
    )
    s.add_argument(
        "--trajectory", choices=("hover",), default="hover", help="trim: hover (the only one)"
    )
    s.add_argument(
        "--out",
        type=Path,
        default=Path("out/certify"),
        help="output directory (default out/certify)",
    )
    s.add_argument("--force", action="store_true", help="replace a non-empty output directory")

    s = sub.add_parser(
        "falsify",
        help="search a family's payload histories for the worst case (gradient ascent)",
        description="Multi-start projected gradient ascent over a mass-profile family's "
        "parameters (within the ranges Monte-Carlo draws them from) for the histories that "
        "maximise the z tracking error, or most violate an STL requirement (agriuav_jax.stl, "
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
        type=_positive_int("--budget"),
        required=True,
        help="rollouts to spend, >= --starts (a value-and-gradient costs its measured multiple)",
    )
    s.add_argument(
        "--starts", type=_positive_int("--starts"), default=8, help="starts, vmapped (default 8)"
    )
    s.add_argument(
        "--seed",
        type=_number("--seed", int, 0, strict=False),
        default=0,
        help="seed of the random starts (default 0)",
    )
    add_sim_args(s)
    s.add_argument(
        "--out",
        type=Path,
        default=Path("out/falsify"),
        help="output directory (default out/falsify)",
    )

    s = sub.add_parser(
        "tune",
        help="tune the PID gains from the LMI seed on random payload histories (a recipe)",
        description="Gradient-based (optax Adam) tuning of K_pid from the LMI seed, robust across "
        "mass-profile families, judged on held-out profiles; or the CMA-ES / random-search "
        "baselines at the same budget. Writes DIR/gains.json (the synthesize format), "
        "DIR/history.csv, DIR/report.json, plots, and DIR/checkpoint.npz every K steps. "
        "A recipe's [constraints] (decay floor [1/s], gain margin [dB], mass range [kg]) hold "
        "at every accepted step; if the seed violates them, phase 1 first climbs into the "
        "feasible set along their gradients. Exit 3 when they cannot be met (nothing "
        "written), 2 for bad input.",
    )
    s.add_argument("--config", type=Path, required=True, help="recipe TOML (tuning/*.toml)")
    s.add_argument(
        "--conditions",
        default=None,
        metavar="{ideal,field,PATH.toml}",
        help="field conditions for training and evaluation (default: the recipe's "
        "[conditions], else ideal; docs/field-conditions.md)",
    )
    s.add_argument(
        "--method",
        choices=("adam", "cmaes", "random"),
        default="adam",
        help="optimiser (default adam); the baselines spend the same rollout budget",
    )
    s.add_argument(
        "--steps",
        type=_positive_int("--steps"),
        default=None,
        help="training steps (default: the recipe's train.steps)",
    )
    s.add_argument(
        "--batch",
        type=_positive_int("--batch"),
        default=None,
        help="profiles per minibatch (default: the recipe's train.batch)",
    )
    s.add_argument(
        "--gains",
        type=Path,
        default=None,
        help="seed gains JSON (default: synthesize the LMI gains now)",
    )
    add_controller(s)
    s.add_argument(
        "--out", type=Path, default=Path("out/tune"), help="output directory (default out/tune)"
    )
    s.add_argument(
        "--no-adversary",
        action="store_true",
        help="ignore the recipe's [adversary] (tune on the mean alone: the comparison of a "
        "min-max recipe)",
    )
    s.add_argument(
        "--resume", action="store_true", help="continue from DIR/checkpoint.npz (same recipe)"
    )
    s.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    return p


def _sim_config(args):
    from .simulate import SimConfig

    n = round(args.T / args.dt)
    save_every = args.save_every if args.save_every is not None else math.gcd(n, 10)
    return SimConfig(T=args.T, dt=args.dt, save_every=save_every)


def _conditions(args, dt: float | None = None):
    """The ``--conditions`` of a command, checked against the step ``dt`` [s] when given."""
    from .conditions import load_conditions, schedule

    cond = load_conditions(args.conditions)
    if dt is not None:
        schedule(cond, dt)
    return cond


def _gains(args):
    """The parameters of ``--gains`` (their file names the controller), or the default (seed)
    parameters of ``--controller`` (default ``paper``) on the LMI gains synthesized now;
    with both, the file must be of that controller. **Returns:** ``(gains, certificates)``."""
    from .flight import controller_of, get_controller
    from .io import load_gains
    from .synthesis import synthesize

    wanted = getattr(args, "controller", None)
    if args.gains is not None:
        gains = load_gains(args.gains)
        name = controller_of(gains).name
        if wanted is not None and wanted != name:
            raise ValueError(
                f"--controller {wanted} but the gains file {args.gains} is of controller "
                f"{name!r} (its field 'controller'): drop one, or give a file of {wanted}"
            )
        return gains, None
    lmi, certs = synthesize()
    return get_controller(wanted or "paper").seed(lmi), certs


def _write_case(outdir: Path, name: str, sol, title: str) -> dict:
    from .io import write_json, write_npz
    from .paper import solution_metrics, trajectory_arrays
    from .plots import save_figure, scenario_figures

    outdir.mkdir(parents=True, exist_ok=True)
    metrics = solution_metrics(sol)
    write_json(outdir / "metrics.json", metrics)
    write_npz(outdir / "trajectory.npz", **trajectory_arrays(sol))
    for stem, fig in scenario_figures(sol, title).items():
        save_figure(fig, outdir / f"{stem}.png")
    return metrics


def cmd_synthesize(args) -> int:
    from .flight import get_controller
    from .io import check_output_file, save_gains
    from .synthesis import synthesize

    check_output_file(args.out)
    lmi, certs = synthesize(eta=args.eta, pid_eta=args.pid_eta)
    gains = get_controller(args.controller or "paper").seed(lmi)
    save_gains(args.out, gains, certs)
    for k, c in certs.items():
        print(
            f"{k}: status={c.status} mu={c.mu:.4f} min decay={min(c.vertex_decay_rates):.3f}/s "
            f"(eta={c.eta}) solve {c.solve_time_s * 1e3:.0f} ms"
        )
    print(f"wrote {args.out}")
    return 0


def cmd_simulate(args) -> int:
    import jax

    from .conditions import conditions_to_dict
    from .io import check_output_dir, load_mass_profile, output_dir, write_json
    from .paper import run_scenarios
    from .params import UAVParams
    from .reference import make_reference
    from .simulate import simulate

    config = _sim_config(args)
    cond = _conditions(args, config.dt)
    name = args.scenario or args.mass_file.stem
    out = args.out or Path("out") / f"{name}-{args.trajectory}"
    check_output_dir(out, args.force)
    profile = load_mass_profile(args.mass_file) if args.mass_file else None
    gains, _ = _gains(args)
    t0 = time.perf_counter()
    if profile is None:
        sol = run_scenarios(
            gains, names=(name,), trajectory=args.trajectory, config=config, conditions=cond
        )[name]
    else:
        sol = simulate(
            UAVParams(),
            gains,
            profile,
            make_reference(args.trajectory),
            config=config,
            conditions=cond,
        )
    jax.block_until_ready(sol)
    wall = time.perf_counter() - t0
    with output_dir(out, args.force) as tmp:
        m = _write_case(tmp, name, sol, f"{name} / {args.trajectory}")
        write_json(tmp / "metrics.json", {**m, "conditions": conditions_to_dict(cond)})
    print(
        f"{name}: RMSE xyz {m['rmse']['xyz']:.4f} m, z {m['rmse']['z']:.4f} m, "
        f"diverged={m['diverged']} ({wall:.1f} s incl. compile)"
    )
    print(f"wrote {out}/")
    return 0


def cmd_reproduce(args) -> int:
    from tqdm import tqdm

    from .conditions import conditions_to_dict
    from .io import check_output_dir, output_dir, save_gains, write_json
    from .mass import SCENARIOS
    from .paper import metrics_table, run_scenarios, without_integral
    from .plots import save_figure, z_error_comparison

    config = _sim_config(args)
    cond = _conditions(args, config.dt)
    check_output_dir(args.out, args.force)
    gains, certs = _gains(args)
    names = tuple(SCENARIOS)
    with tqdm(total=3, desc="reproduce", unit="stage") as bar:
        bar.set_postfix_str("rollouts (LMI gains)")
        runs = run_scenarios(
            gains, names=names, trajectory=args.trajectory, config=config, conditions=cond
        )
        bar.update()
        bar.set_postfix_str("rollouts (no integral)")
        runs_ni = run_scenarios(
            without_integral(gains),
            names=names,
            trajectory=args.trajectory,
            config=config,
            conditions=cond,
        )
        bar.update()
        bar.set_postfix_str("figures")
        results = {}
        with output_dir(args.out, args.force) as tmp:
            for n in names:
                results[n] = _write_case(tmp / n, n, runs[n], f"{n} (LMI gains)")
            for n in names:
                key = f"{n}-no-integral"
                results[key] = _write_case(tmp / key, key, runs_ni[n], f"{n}, k_i = 0 (paper §4.2)")
            save_figure(z_error_comparison(runs, "z error, LMI gains"), tmp / "z_error.png")
            save_figure(
                z_error_comparison(runs_ni, "z error, k_i = 0"), tmp / "z_error_no_integral.png"
            )
            md, csv = metrics_table(results)
            (tmp / "table.md").write_text(md)
            (tmp / "table.csv").write_text(csv)
            write_json(
                tmp / "metrics.json",
                {
                    "config": {"T": config.T, "dt": config.dt, "trajectory": args.trajectory},
                    "conditions": conditions_to_dict(cond),
                    "cases": results,
                },
            )
            save_gains(tmp / "gains.json", gains, certs)
        bar.update()
    print(md)
    print(f"wrote {args.out}/")
    return 0


def cmd_montecarlo(args) -> int:
    import jax
    from tqdm import tqdm

    from . import montecarlo as mc
    from .campaign import Campaign, gains_digest, run_campaign
    from .conditions import conditions_to_dict
    from .reference import make_reference

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    if args.distributed or args.coordinator is not None:
        mc.init_distributed(args.coordinator, args.num_processes, args.process_id)
    n_steps = round(args.T / args.dt)
    cond = _conditions(args, _sim_config(args).dt)
    gains, _ = _gains(args)
    campaign = Campaign(
        family=args.family,
        n=args.n,
        seed=args.seed,
        T=args.T,
        dt=args.dt,
        save_every=args.save_every or math.gcd(n_steps, 100),
        trajectory=args.trajectory,
        chunk=args.chunk,
        block=args.block,
        x64=bool(args.x64),
        gains=gains_digest(gains),
        conditions=conditions_to_dict(cond),
    )
    profiles, records = mc.sample_profiles(args.family, args.n, args.seed, T=args.T)
    bars = []  # the progress bar, opened once the output directory is accepted

    def on_start(done: int, total: int) -> None:
        bars.append(
            tqdm(
                total=total,
                initial=done,
                unit="rollout",
                desc="montecarlo",
                smoothing=0.3,
                disable=jax.process_index() != 0,
            )
        )
        if done:
            bars[0].write(f"resuming: {done} of {total} rollouts already done")

    try:
        summary, run = run_campaign(
            args.out,
            campaign,
            gains,
            profiles,
            records,
            make_reference(args.trajectory),
            resume=args.resume,
            force=args.force,
            progress=lambda k: bars[0].update(k),
            on_start=on_start,
            conditions=cond,
        )
    finally:
        for bar in bars:
            bar.close()
    if summary is None:  # several processes: the first one writes the results
        return 0
    d = summary["diverged"]
    m = summary["metrics"]
    print(
        f"{run['rollouts_this_session']} rollouts in {run['wall_s']:.1f} s "
        f"({run['rollouts_per_s']:.0f} rollouts/s, {run['vehicle_steps_per_s']:.3g} "
        f"vehicle-steps/s on {run['devices']} device(s), {run['processes']} process(es))"
    )
    print(
        f"z-RMSE mean {m['rmse_z']['mean']:.4f} m, p95 {m['rmse_z']['p95']:.4f} m; "
        f"xyz-RMSE mean {m['rmse_xyz']['mean']:.4f} m; diverged {d['count']} ({d['rate']:.2%})"
    )
    print(f"wrote {args.out}/")
    return 0


def cmd_tune(args) -> int:
    import jax
    from tqdm import tqdm

    from . import plots, tuning
    from .conditions import conditions_from_dict, conditions_to_dict, schedule
    from .io import check_output_dir, gains_to_dict, write_csv, write_json
    from .paper import run_scenarios
    from .recipe import load_recipe
    from .simulate import SimConfig

    recipe = load_recipe(args.config)
    cond = conditions_from_dict(recipe["conditions"])
    if args.conditions is not None:
        cond = _conditions(args)
    schedule(cond, recipe["sim"]["dt"])
    recipe["conditions"] = conditions_to_dict(cond)
    out = args.out
    ckpt = out / "checkpoint.npz"
    if args.resume:
        if not ckpt.exists():
            raise ValueError(f"--resume: no checkpoint at {ckpt}")
    else:
        check_output_dir(out, args.force)
    seed_gains, _ = _gains(args)
    param, loss_cfg, sim, tc, reference, opt = tuning.build(
        recipe, seed_gains, steps=args.steps, batch=args.batch
    )
    from .tuning.adversary import Adversary, AdversaryConfig

    if args.no_adversary:
        recipe["adversary"]["starts"] = 0
    adv_cfg = AdversaryConfig.from_recipe(recipe)
    adversary = Adversary(adv_cfg, reference, cond) if adv_cfg.active else None
    if adversary is not None and args.method != "adam":
        raise ValueError(
            "adversary.starts > 0 (min-max tuning) needs --method adam; use --no-adversary "
            "for a derivative-free baseline"
        )
    from .tuning.constraints import Constraints
    from .tuning.constraints import check as check_constraints

    rc = recipe["constraints"]
    constraints = Constraints.from_recipe(recipe, cond)
    theta0, phase1 = None, None
    if constraints.active:
        jax.config.update("jax_enable_x64", True)  # the linearisation wants float64
        ok, values = check_constraints(constraints, seed_gains)
        if not ok and rc["restore"]:
            from .tuning.constraints import restore

            print(
                "agriuav tune: the seed gains violate the constraints; phase 1 climbs into "
                "the feasible set",
                file=sys.stderr,
            )
            theta0, phase1 = restore(constraints, param, seed_gains, target=rc["restore_target"])
            ok, values = check_constraints(constraints, param.gains(seed_gains, theta0))
        if not ok:
            print(
                f"agriuav tune: the constraints cannot be met: the "
                f"{'phase-1 gains' if phase1 else 'seed gains'} violate them "
                f"({values}); nothing written",
                file=sys.stderr,
            )
            return 3
    digest_of = {k: v for k, v in recipe.items() if k != "adversary" or adv_cfg.active}
    rid = tuning.recipe_digest(
        {**digest_of, "method": args.method, "steps": tc.steps, "batch": tc.batch}
    )
    out.mkdir(parents=True, exist_ok=True)
    if not args.resume and args.force:
        for f in out.iterdir():
            if f.is_file():
                f.unlink()
    t0 = time.perf_counter()
    bar = tqdm(total=tc.steps, desc=f"tune ({args.method})", unit="step")
    held = {"loss": float("nan")}

    def progress(row):
        if row["heldout_loss"] == row["heldout_loss"]:
            held["loss"] = row["heldout_loss"]
        bar.set_postfix(loss=f"{row['train_loss']:.4f}", heldout=f"{held['loss']:.4f}")
        bar.update(1)

    if args.method == "adam":
        best, hist = tuning.train(
            seed_gains,
            param,
            loss_cfg,
            sim,
            tc,
            reference,
            optimizer=opt,
            grad_mode=recipe["run"]["grad_mode"],
            checkpoint=ckpt,
            resume=args.resume,
            recipe_id=rid,
            progress=progress,
            conditions=cond,
            constraints=constraints,
            theta0=theta0,
            adversary=adversary,
        )
    else:
        budget = (
            recipe["baseline"]["budget_multiple"]
            * tc.steps
            * tc.batch
            * tuning.gradient_cost(recipe["run"]["grad_mode"], param.size)
        )
        bar.total = max(1, int(budget // (recipe["baseline"]["popsize"] * tc.batch)))
        search = tuning.cmaes_search if args.method == "cmaes" else tuning.random_search
        best, hist = search(
            seed_gains,
            param,
            loss_cfg,
            sim,
            tc,
            reference,
            budget=budget,
            popsize=recipe["baseline"]["popsize"],
            sigma=recipe["baseline"]["sigma"],
            rng_seed=tc.seed,
            progress=progress,
            conditions=cond,
            constraints=constraints,
            theta0=theta0,
        )
    bar.close()
    wall = time.perf_counter() - t0
    tuned = param.gains(seed_gains, best)
    ev_seed = tuning.evaluate_gains(seed_gains, recipe, reference, cond)
    ev_tuned = tuning.evaluate_gains(tuned, recipe, reference, cond)
    paper_cfg = SimConfig(T=50.0, save_every=10)
    before = run_scenarios(seed_gains, config=paper_cfg, conditions=cond)
    after = run_scenarios(tuned, config=paper_cfg, conditions=cond)
    from .metrics import metrics_to_dict

    report = {
        "method": args.method,
        "grad_mode": (
            tuning.resolve_grad_mode(recipe["run"]["grad_mode"], param.size)
            if args.method == "adam"
            else None
        ),
        "recipe": str(args.config),
        "recipe_id": rid,
        "conditions": recipe["conditions"],
        "steps": tc.steps,
        "batch": tc.batch,
        "wall_s": wall,
        "rollouts_used": hist.rows[-1]["rollouts"],
        "theta": {k: float(v) for k, v in zip(param.names(), np.asarray(best), strict=True)},
        "heldout_seed_gains": ev_seed,
        "heldout_tuned_gains": ev_tuned,
        "rmse_z_reduction": 1.0 - ev_tuned["rmse_z_mean"] / ev_seed["rmse_z_mean"],
        "paper_scenarios": {
            n: {
                "seed": metrics_to_dict(before[n].metrics),
                "tuned": metrics_to_dict(after[n].metrics),
            }
            for n in before
        },
        "jax": jax.__version__,
    }
    if adversary is not None:
        report["adversary"] = {
            **dataclasses.asdict(adv_cfg),
            "grad_cost": adversary.grad_cost,
            "worst_z_rmse_last_step": hist.rows[-1]["adversary_worst"],
        }
    g = gains_to_dict(tuned)
    if constraints.active:  # verify the final gains with the full certificate
        from .certify import Requirements, certify

        cert = certify(
            tuned,
            conditions=cond,
            mass_range=constraints.mass_range,
            n_masses=constraints.n_masses,
            requirements=Requirements(
                min_decay_rate=constraints.min_decay_rate,
                min_gain_margin_db=constraints.min_gain_margin_db,
                lyapunov=constraints.lyapunov,
            ),
        )
        g["closed_loop_certificate"] = {
            "certified": cert["certified"],
            "requirements": cert["requirements"],
            "masses": cert["masses"],
            "decay_rate": cert["decay_rate"],
        }
        report["closed_loop_certificate"] = g["closed_loop_certificate"]
        if phase1 is not None:
            report["phase1"] = {
                "theta": {
                    k: float(v) for k, v in zip(param.names(), np.asarray(theta0), strict=True)
                },
                "iterations": phase1,
            }
    g["tuning"] = {
        "method": args.method,
        "recipe": str(args.config),
        "theta": report["theta"],
        "seed_K_pid": np.asarray(seed_gains.K_pid).tolist(),
    }
    write_json(out / "gains.json", g)
    write_json(out / "report.json", report)
    header = list(hist.rows[0])
    write_csv(out / "history.csv", header, ([r[k] for k in header] for r in hist.rows))
    plots.save_figure(plots.loss_curves(hist.rows), out / "loss_curves.png")
    plots.save_figure(plots.before_after(before, after), out / "paper_before_after.png")
    print(
        f"held-out mean z-RMSE: seed {ev_seed['rmse_z_mean']:.4f} m -> tuned "
        f"{ev_tuned['rmse_z_mean']:.4f} m ({report['rmse_z_reduction']:.1%} lower); diverged "
        f"{ev_seed['diverged_rate']:.2%} -> {ev_tuned['diverged_rate']:.2%}; "
        f"{report['rollouts_used']:.0f} rollouts, {wall:.0f} s"
    )
    print(f"wrote {out}/")
    return 0


def cmd_certify(args) -> int:
    import jax

    from . import plots
    from .certify import certify
    from .io import check_output_dir, output_dir, write_json
    from .montecarlo import FamilyConfig

    jax.config.update("jax_enable_x64", True)  # eigenvalues near 1 want float64
    cond = _conditions(args, 1e-3)
    lo, hi = args.mass_range or FamilyConfig().mass_range
    if not lo < hi:
        raise ValueError(f"--mass-range must satisfy LO < HI, got {lo} {hi}")
    check_output_dir(args.out, args.force)
    gains, _ = _gains(args)
    report = certify(gains, conditions=cond, mass_range=(lo, hi), n_masses=args.masses)
    report["gains"] = str(args.gains) if args.gains else "LMI seed (synthesize)"
    with output_dir(args.out, args.force) as tmp:
        write_json(tmp / "report.json", report)
        for stem, fig in plots.certificate_figures(report).items():
            plots.save_figure(fig, tmp / f"{stem}.png")
    for name, r in report["requirements"].items():
        print(f"{name}: {r['value']} (required {r['required']}) {'pass' if r['pass'] else 'FAIL'}")
    multi = [x for x in report["multi_loop_disk_gain_margin_db"] if x is not None]
    if multi:
        print(f"multi-loop disk gain margin (reported, not required): {min(multi):.2f} dB")
    print(f"certified: {report['certified']}; wrote {args.out}/")
    return 0 if report["certified"] else 3


def cmd_falsify(args) -> int:
    import jax.numpy as jnp
    import numpy as np
    from tqdm import tqdm

    from . import plots, stl
    from .conditions import conditions_to_dict
    from .falsify import falsify
    from .io import check_output_dir, output_dir, write_json
    from .mass import MassProfile
    from .montecarlo import FamilyConfig
    from .params import UAVParams
    from .reference import make_reference
    from .simulate import simulate_batch

    config = _sim_config(args)
    cond = _conditions(args, config.dt)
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
    m_hat = FamilyConfig().m_hat
    if args.airframe_min is not None and not (
        math.isfinite(args.airframe_min) and 0.0 < args.airframe_min <= m_hat
    ):
        raise ValueError(f"--airframe-min must lie in (0, {m_hat:g}] kg, got {args.airframe_min}")
    check_output_dir(args.out, args.force)
    gains, _ = _gains(args)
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
        progress=progress,
        **({} if args.wind_max is None else {"wind_speed_max": args.wind_max}),
        airframe_min=args.airframe_min,
    )
    bar.close()
    k = min(4, len(r["values"]))
    prof = MassProfile(jnp.asarray(r["times"][:k]), jnp.asarray(r["masses"][:k]))
    if "conditions" in r:  # each under its own mean wind
        sols = [
            simulate_batch(
                UAVParams(),
                gains,
                MassProfile(prof.times[i : i + 1], prof.masses[i : i + 1]),
                reference,
                config=config,
                conditions=r["conditions"][i],
            )
            for i in range(k)
        ]
        t_s = np.asarray(sols[0].t)[0]
        z_err = np.concatenate(
            [np.asarray(x.state)[..., 2] - np.asarray(x.ref)[..., 2] for x in sols]
        )
    else:
        sols = simulate_batch(UAVParams(), gains, prof, reference, config=config, conditions=cond)
        t_s = np.asarray(sols.t)[0]
        z_err = np.asarray(sols.state)[..., 2] - np.asarray(sols.ref)[..., 2]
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


COMMANDS = {
    "falsify": cmd_falsify,
    "certify": cmd_certify,
    "tune": cmd_tune,
    "synthesize": cmd_synthesize,
    "simulate": cmd_simulate,
    "reproduce": cmd_reproduce,
    "montecarlo": cmd_montecarlo,
}


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``agriuav`` console script. Returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command in ("montecarlo", "tune"):
        from .montecarlo import use_every_cpu_core

        use_every_cpu_core()
    import matplotlib

    matplotlib.use("Agg")  # files only: no display needed
    try:
        if hasattr(args, "T"):
            _sim_config(args)  # validate T, dt, save_every before any work
        return COMMANDS[args.command](args)
    except ValueError as exc:  # bad input, infeasible LMI, failed certificate
        print(f"agriuav {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file system failure that no check foresaw (disk full ...)
        where = f" ({exc.filename})" if exc.filename else ""
        print(f"agriuav {args.command}: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if args.command == "montecarlo":
            msg = f"interrupted; finished chunks are in {args.out}/chunks (--resume finishes)"
        else:
            msg = "interrupted; nothing was written"
        print(f"agriuav {args.command}: {msg}", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
