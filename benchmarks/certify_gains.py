"""Re-judge gain sets with the closed-loop certificate under ideal and field conditions
(issue 9 §6): the LMI seed and the checked-in ``tuning/results/paper_robust`` (tuned on the
ideal plant) and ``tuning/results/field_robust`` (tuned under field with the constraints)
gains.

Runs ``agriuav_jax.certify`` for each gain set and preset over the mass range
(default: the Monte-Carlo families') and rewrites the ``certify`` block of
``docs/tuning.md``::

    python benchmarks/certify_gains.py --masses 9 [--mass-range 1.0089 3.0]
"""

from __future__ import annotations

import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from _docblock import bench_parser, publish  # noqa: E402

import agriuav_jax as ag  # noqa: E402
from agriuav_jax.analysis.certificate import certify  # noqa: E402
from agriuav_jax.ensemble.montecarlo import FamilyConfig  # noqa: E402
from agriuav_jax.gains.files import load_gains  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _worst(report: dict, key: str, fmt: str, scale: float = 1.0) -> str:
    """The smallest per-channel margin ``key`` over the masses where the loop is stable,
    with its channel and mass ("–" where it is unstable at every mass)."""
    rows = [
        (x[key] * scale, ch, r["mass"])
        for r in report["per_mass"]
        if "disk_margins" in r
        for ch, x in r["disk_margins"]["loops"].items()
        if x[key] is not None
    ]
    if not rows:
        return "–"
    v, ch, m = min(rows)
    return f"{v:{fmt}} ({ch}, {m:.2f})"


def _multi(report: dict) -> str:
    """The smallest multi-loop disk gain margin over the masses, with its mass (python-
    control's for a single-rate loop, the certified lower bound for a multi-rate one)."""
    rows = [
        (x, m)
        for x, m in zip(report["multi_loop_disk_gain_margin_db"], report["masses"], strict=True)
        if x is not None
    ]
    return "–" if not rows else "{:.2f} ({:.2f})".format(*min(rows))


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--masses", type=int, default=9, help="grid points (default 9)")
    ap.add_argument(
        "--mass-range", type=float, nargs=2, default=None, metavar=("LO", "HI"), help="[kg]"
    )
    args = ap.parse_args()
    seed, _ = ag.synthesize()
    results = ROOT / "tuning" / "results"
    sets = (
        ("LMI seed", seed),
        ("paper_robust (tuned, ideal)", load_gains(results / "paper_robust" / "gains.json")),
        (
            "field_robust (tuned, field, constrained)",
            load_gains(results / "field_robust" / "gains.json"),
        ),
    )
    lo, hi = args.mass_range or FamilyConfig().mass_range
    rng = "" if args.mass_range is None else f" --mass-range {lo:g} {hi:g}"
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')}, float64, masses {lo:g}–{hi:g} kg "
        f"({args.masses} points). Command: `python benchmarks/certify_gains.py --masses "
        f"{args.masses}{rng}` (each row is `agriuav certify --gains G --conditions C`).",
        "",
        "| gains | conditions | certified | decay rate min [1/s] (at kg) | unstable masses [kg] "
        "| disk gain margin min [dB] (channel, kg) | phase margin min [deg] | delay margin min "
        "[ms] | multi-loop disk gain margin min [dB] (kg) | Lyapunov | wall [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for gname, g in sets:
        for cname in ("ideal", "field"):
            t0 = time.perf_counter()
            r = certify(
                g, conditions=ag.load_conditions(cname), mass_range=(lo, hi), n_masses=args.masses
            )
            wall = time.perf_counter() - t0
            d = r["decay_rate"]
            i = min(range(len(d)), key=d.__getitem__)
            unstable = [f"{m:.2f}" for m, x in zip(r["masses"], d, strict=True) if x < 0]
            lines.append(
                f"| {gname} | {cname} | {r['certified']} | {d[i]:.3f} ({r['masses'][i]:.2f}) | "
                f"{', '.join(unstable) or 'none'} | {_worst(r, 'disk_gain_margin_db', '.2f')} | "
                f"{_worst(r, 'phase_margin_deg', '.1f')} | "
                f"{_worst(r, 'delay_margin_s', '.0f', 1e3)} | {_multi(r)} | "
                f"{r['requirements']['lyapunov']['value']} | {wall:.0f} |"
            )
            print(lines[-1], flush=True)
    lines.append("")
    publish(
        args,
        lines,
        ROOT / "docs" / "tuning.md",
        "certify",
        "## The closed-loop certificate of the gains (`benchmarks/certify_gains.py`)",
    )


if __name__ == "__main__":
    main()
