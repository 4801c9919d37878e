"""``agriuav certify``: the closed loop linearised over a mass range: decay rates, a
common Lyapunov matrix and the margins at the plant input."""

from __future__ import annotations

from pathlib import Path

from ._common import (
    add_conditions,
    add_controller,
    add_vehicle,
    conditions_of,
    gains_of,
    number,
    out_path,
    positive_float,
    vehicle_of,
)


def add_parser(sub) -> None:
    """The sub-command's arguments."""
    s = sub.add_parser(
        "certify",
        help="certificate of the whole closed loop over a mass range: decay, Lyapunov, margins",
        description="Linearise the simulator's exact discrete-time closed loop (plant, motor "
        "lag, controllers, estimator, delays, multi-rate holds; noise and turbulence off) over "
        "one hyperperiod at its hover trim for N masses of the range, and report spectral radii, "
        "decay rates, a common Lyapunov matrix (LMI) and the margins at the plant input. "
        "A progress bar counts the masses' trims, their margins and the Lyapunov windows. "
        "Writes DIR/report.json and figures. Exit status 0: certified; 3: analysed, not "
        "certified; 2: bad input.",
    )
    s.add_argument("--gains", type=Path, default=None, help="gains JSON (default: the LMI seed)")
    add_controller(s)
    add_conditions(s)
    add_vehicle(s)
    s.add_argument(
        "--mass-range",
        nargs=2,
        type=positive_float("--mass-range"),
        metavar=("LO", "HI"),
        default=None,
        help="masses [kg] to certify, LO < HI (default: the vehicle's [airframe, maximum "
        "take-off mass], the paper's [m_hat, 3])",
    )
    s.add_argument(
        "--masses",
        type=number("--masses", int, 2, strict=False),
        default=9,
        help="grid points over the range, both ends included, >= 2 (default 9)",
    )
    s.add_argument(
        "--no-lyapunov",
        action="store_true",
        help="leave the common Lyapunov matrix out (no LMI solved; the report says it was "
        "not asked); the decay rates and margins are still required",
    )
    s.add_argument(
        "--min-payload-damping",
        type=number("--min-payload-damping", float, 0.0, strict=False),
        default=0.5,
        metavar="FRACTION",
        help="with a payload part that moves (a sloshing tank, a slung load): each payload "
        "mode stable and decaying at least FRACTION of the part's own damping on a held "
        "vehicle (default 0.5); the decay requirement then applies to the other modes "
        "(docs/certificate.md)",
    )
    s.add_argument(
        "--drain-rate",
        type=number("--drain-rate", float, 0.0, strict=False),
        default=None,
        metavar="KG_S",
        help="the fastest the mass falls [kg/s] (a draining tank). With a payload that "
        "moves: a Lyapunov matrix that follows the mass, each block of modes at its own rate "
        "(the rigid modes the decay requirement, the payload's its damping requirement), "
        "checked on the grid and at its midpoints; without: where no common matrix exists, "
        "P(m) = P0 + m P1 (default: a sprayer's pump flow x density; 0 or a vehicle without "
        "[spray]: arbitrary changes, a common matrix only; docs/certificate.md)",
    )
    s.add_argument(
        "--trajectory", choices=("hover",), default="hover", help="trim: hover (the only one)"
    )
    s.add_argument(
        "--out",
        type=out_path,
        default=Path("out/certify"),
        help="output directory (default out/certify)",
    )
    s.add_argument("--force", action="store_true", help="replace a non-empty output directory")


def run(args) -> int:
    import jax
    from tqdm import tqdm

    from .. import plots
    from ..analysis.certificate import Requirements, certify, certify_work
    from ..io import check_output_dir, output_dir, write_json

    jax.config.update("jax_enable_x64", True)  # eigenvalues near 1 want float64
    cond = conditions_of(args, 1e-3)
    vehicle = vehicle_of(args)
    lo, hi = args.mass_range or vehicle.mass_range
    if not lo < hi:
        raise ValueError(f"--mass-range must satisfy LO < HI, got {lo} {hi}")
    vehicle.check_masses(lo, hi, f"--mass-range {lo:g} {hi:g}", "default")
    check_output_dir(args.out, args.force)
    gains, _ = gains_of(args)
    drain = args.drain_rate
    if drain is None and vehicle.spray is not None:
        drain = vehicle.spray.drain_rate  # the pump's flow × the liquid's density
    req = Requirements(
        lyapunov=not args.no_lyapunov,
        min_payload_damping=args.min_payload_damping,
        drain_rate=drain or None,
    )
    with tqdm(total=certify_work(args.masses, req), desc="certify", unit="task") as bar:

        def progress(label):
            bar.set_postfix_str(label)
            bar.update(1)

        report = certify(
            gains,
            conditions=cond,
            mass_range=(lo, hi),
            n_masses=args.masses,
            params=vehicle.params,
            requirements=req,
            progress=progress,
        )
        bar.update(bar.total - bar.n)  # the Lyapunov windows after the first that holds
    report["gains"] = str(args.gains) if args.gains else "LMI seed (synthesize)"
    if not vehicle.is_paper:
        report["vehicle"] = vehicle.record()
    with output_dir(args.out, args.force) as tmp:
        write_json(tmp / "report.json", report)
        for stem, fig in plots.certificate_figures(report).items():
            plots.save_figure(fig, tmp / f"{stem}.png")
    for name, r in report["requirements"].items():
        print(f"{name}: {r['value']} (required {r['required']}) {'pass' if r['pass'] else 'FAIL'}")
    if args.no_lyapunov:
        print("lyapunov: not asked (--no-lyapunov)")
    multi = [x for x in report["multi_loop_disk_gain_margin_db"] if x is not None]
    if multi:
        print(f"multi-loop disk gain margin (reported, not required): {min(multi):.2f} dB")
    print(f"certified: {report['certified']}; wrote {args.out}/")
    return 0 if report["certified"] else 3
