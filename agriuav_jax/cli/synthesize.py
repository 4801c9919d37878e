"""``agriuav synthesize``: the LMI gains (SPEC §6) and their certificates, written as a
controller's default parameters."""

from __future__ import annotations

from pathlib import Path

from ._common import add_controller, add_vehicle, nonneg_float, out_path, vehicle_of


def add_parser(sub) -> None:
    """The sub-command's arguments."""
    s = sub.add_parser(
        "synthesize",
        help="solve the LMIs (SPEC §6) and write a controller's seed gains as JSON (the "
        "paper's K_pid, K_ts with their certificates)",
        description="Solve the corrected eq. 30 with Clarabel for the 8 attitude vertices "
        "(K_ts, 8x3x9) of --vehicle's inertia and the translational error model (seed K_pid, "
        "3x9), check the certificate, and write {K_pid, K_ts, certificate, vehicle} as JSON "
        "(the vehicle's name and digest: other commands refuse the file for another vehicle).",
    )
    s.add_argument(
        "--eta",
        type=nonneg_float("--eta"),
        default=0.5,
        help="attitude decay rate eta [1/s] (default 0.5)",
    )
    s.add_argument(
        "--pid-eta",
        type=nonneg_float("--pid-eta"),
        default=0.3,
        help="position-loop decay rate [1/s] (default 0.3)",
    )
    s.add_argument(
        "--out",
        type=out_path,
        default=Path("gains.json"),
        help="output JSON file (default gains.json)",
    )
    s.add_argument("--force", action="store_true", help="replace an existing --out file")
    add_controller(s)
    add_vehicle(s, check_gains=False)


def run(args) -> int:
    from ..flight import get_controller
    from ..gains.files import save_gains
    from ..gains.synthesis import synthesize
    from ..io import check_output_file

    check_output_file(args.out, args.force)
    vehicle = vehicle_of(args)
    lmi, certs = synthesize(vehicle.params, eta=args.eta, pid_eta=args.pid_eta)
    gains = get_controller(args.controller or "paper").seed(lmi, vehicle.params)
    # the LMI's certificates belong to gains built on it (the paper's loops), not to the
    # defaults of a controller that does not use them (se3, lqr, px4)
    # the vehicle is recorded when it is not the paper's (a file without one is the paper's)
    made_for = None if vehicle.is_paper else vehicle
    save_gains(args.out, gains, certs if hasattr(gains, "K_ts") else None, made_for)
    for k, c in certs.items():
        print(
            f"{k}: status={c.status} mu={c.mu:.4f} min decay={min(c.vertex_decay_rates):.3f}/s "
            f"(eta={c.eta}) solve {c.solve_time_s * 1e3:.0f} ms"
        )
    print(f"wrote {args.out}")
    return 0
