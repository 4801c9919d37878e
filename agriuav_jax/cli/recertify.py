"""``agriuav recertify``: make a tuned gains file's closed-loop certificate again, with the
requirements, conditions and mass grid of the recipe that tuned it, and write it into the
file in place (and into the tuner's ``report.json`` beside it, when that holds the same old
certificate). For a certificate made by an older version of the check (docs/certificate.md,
"Lightly damped modes"), without tuning the gains again."""

from __future__ import annotations

from pathlib import Path

from ._common import add_vehicle, recipe_conditions, recipe_constraints, vehicle_of


def add_parser(sub) -> None:
    """The sub-command's arguments."""
    s = sub.add_parser(
        "recertify",
        help="make a tuned gains file's closed-loop certificate again and write it in place",
        description="Re-check the gains of a tuned file against the [constraints] of the recipe "
        "it names (its tuning.recipe, or --recipe): the full closed-loop certificate "
        "(agriuav certify) on the recipe's mass grid under its conditions, with its "
        "decay, margin, Lyapunov and payload-damping requirements. The file's "
        "closed_loop_certificate is replaced (atomically; every other field as it was) and "
        "the one it replaces summarised under closed_loop_certificate.previous; so is the "
        "report.json beside it when it holds the same old certificate (the tuner's "
        "report). The gains are not changed. Exit status 0: certified; 3: checked, not "
        "certified (the file then says so); 2: bad input.",
    )
    s.add_argument("gains", type=Path, metavar="GAINS", help="a tuned gains JSON file")
    s.add_argument(
        "--recipe",
        type=Path,
        default=None,
        help="the tuning recipe (TOML) whose [constraints] and conditions to certify against "
        "(default: the file's tuning.recipe, relative to the current directory)",
    )
    s.add_argument(
        "--conditions",
        default=None,
        metavar="{ideal,field,PATH.toml}",
        help="conditions of the check, for a file tuned with agriuav tune --conditions "
        "(default: the recipe's)",
    )
    add_vehicle(s)
    s.add_argument(
        "--dry-run",
        action="store_true",
        help="print the new certificate's figures and leave the file as it is",
    )


def _previous(cert: dict | None) -> dict | None:
    """What a replaced certificate said: certified, and each requirement's value, with the
    frequencies its margins were evaluated on (``"grid"`` for one made on the grid alone)."""
    if not isinstance(cert, dict):
        return None
    reqs = cert.get("requirements", {})
    out = {"certified": cert.get("certified")}
    out.update({k: r.get("value") for k, r in reqs.items() if isinstance(r, dict)})
    margin = reqs.get("gain_margin_db", {})
    out["frequencies"] = margin.get("frequencies", "grid") if isinstance(margin, dict) else None
    return out


def _summary(cert: dict) -> str:
    reqs = cert["requirements"]
    parts = [f"{k} {r['value']:.4g}" for k, r in reqs.items() if isinstance(r.get("value"), float)]
    return f"certified {cert['certified']}; " + ", ".join(parts)


def run(args) -> int:
    import jax

    from ..gains.files import gains_vehicle, load_gains
    from ..io import read_json, write_json
    from ..tuning.recipe import load_recipe

    jax.config.update("jax_enable_x64", True)  # eigenvalues near 1 want float64 (certify)
    vehicle = vehicle_of(args)
    data = read_json(args.gains, "gains file")
    gains = load_gains(args.gains)
    made_for = gains_vehicle(args.gains)
    if made_for != vehicle.record() and not args.any_vehicle:
        raise ValueError(
            f"{args.gains} was made for vehicle {made_for['name']!r}, not "
            f"--vehicle {args.vehicle!r} (give its vehicle, or --any-vehicle)"
        )
    recipe_path = args.recipe or data.get("tuning", {}).get("recipe")
    if recipe_path is None:
        raise ValueError(f"{args.gains}: no tuning.recipe; give --recipe")
    recipe = load_recipe(recipe_path, m_hat=float(vehicle.params.m_hat))
    constraints = recipe_constraints(recipe, recipe_conditions(args, recipe), vehicle)
    if not constraints.active:
        raise ValueError(f"recipe {recipe_path}: [constraints] asks for nothing to certify")
    old = data.get("closed_loop_certificate")
    cert = constraints.certificate(gains)
    cert["previous"] = _previous(old)
    if old is not None:
        print(f"was: {_summary(old)}")
    print(f"now: {_summary(cert)}")
    if not args.dry_run:
        report = _tuning_report(args.gains, old)
        data["closed_loop_certificate"] = cert
        write_json(args.gains, data)
        print(f"wrote {args.gains}")
        if report is not None:  # the tuner's report beside it said the same: keep them one
            report["closed_loop_certificate"] = cert
            write_json(args.gains.parent / "report.json", report)
            print(f"wrote {args.gains.parent / 'report.json'}")
    return 0 if cert["certified"] else 3


def _tuning_report(gains_path: Path, old: dict | None) -> dict | None:
    """The ``report.json`` that ``agriuav tune`` wrote beside ``gains_path``, when it holds
    the very certificate being replaced (the same tuning run's); else None."""
    from ..io import read_json

    path = gains_path.parent / "report.json"
    if old is None or not path.is_file():
        return None
    report = read_json(path, "tuning report")
    return report if report.get("closed_loop_certificate") == old else None
