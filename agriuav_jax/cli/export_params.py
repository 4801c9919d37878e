"""``agriuav export-params``: a gains file as the parameter file a real autopilot loads."""

from __future__ import annotations

from pathlib import Path

from ._common import add_vehicle, gains_of, out_path, vehicle_of


def add_parser(sub) -> None:
    """The sub-command's arguments."""
    s = sub.add_parser(
        "export-params",
        help="write px4 gains as a QGroundControl parameter file (.params) PX4 loads",
        description="Write the parameters of a px4 gains file (docs/controllers.md, PX4's "
        "MPC_*/MC_* names and units, the hover thrust MPC_THR_HOVER resolved for this "
        "airframe) as a QGroundControl .params file (Parameters > Tools > Load from file). "
        "Every value must lie in PX4's documented range; reading the file back with "
        "--gains FILE.params gives the same numbers. The normalisation (thrust 1 = the "
        "four rotors' full thrust, torque 1 = the axis' full torque) and the hover thrust "
        "are --vehicle's, which must be the vehicle the gains were made for.",
    )
    s.add_argument("--gains", type=Path, required=True, help="px4 gains (JSON or .params)")
    s.add_argument("--format", choices=("px4",), default="px4", help="the autopilot (default px4)")
    s.add_argument("--out", type=out_path, required=True, help="output file, FILE.params")
    s.add_argument("--force", action="store_true", help="replace an existing --out file")
    add_vehicle(s)


def run(args) -> int:
    from ..flight import controller_of
    from ..gains.autopilot import write_px4_params
    from ..io import check_output_file

    if args.out.suffix != ".params":
        raise ValueError(f"--out must end in .params (QGroundControl's format), got {args.out}")
    check_output_file(args.out, args.force)
    gains, _ = gains_of(args)  # a file made for another vehicle exits 2 (--any-vehicle)
    name = controller_of(gains).name
    if name != "px4":
        raise ValueError(
            f"--format px4 writes the px4 controller's parameters; {args.gains} holds "
            f"controller {name!r} (make px4 gains with: agriuav synthesize --controller px4)"
        )
    write_px4_params(args.out, gains, vehicle_of(args).params)
    print(f"wrote {args.out}")
    return 0
