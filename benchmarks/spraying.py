"""The heavy sprayer spraying a field (issue 21 §5), under ``field``, with and without the
tank's slosh, for every controller of the registry (``--controllers``) on its seed for this
airframe (``Controller.seed(lmi, uav)``: the paper's loops on the LMI gains synthesized for
it, lqr's and indi's defaults scaled to it, se3's and px4's as they are).

Mission: ``--rows`` m rows ``--spacing`` m apart at ``spray.speed`` (7 m/s) and
``spray.height`` (2.5 m), flown as a trajectory the vehicle can fly (issue 29 §3,
:func:`agriuav_jax.mission.fly`: jerk-limited within PX4's auto-mission 3 m/s² and 4 m/s³,
``--turn radius`` through the turns at √(a r), or ``stop``), the tank draining from full
(90 kg) at the pump's 24 L/min (empty at 100 s), T = ``--T``. Columns: z-RMSE, max |e_z|,
the cross-track RMSE (the horizontal error across the path's direction), the largest tilt,
the largest slosh displacement, the share of steps and the longest stretch with the
allocation saturated; the certificate (decay ≥ 0.1 /s of the modes but the slosh's, the slosh
modes at least half their own damping, 6 dB disk margin, ``--masses`` points over
[50, 90] kg) with and without the slosh mode in the loop; a Monte-Carlo over fill levels
and flow rates (``--n`` spray histories of the vehicle's family: fill 4.3–40 kg, flow
3–24 L/min, with refills).

Writes the ``spraying`` block of ``docs/vehicles.md`` and ``docs/results/spraying.json``
(what ``notebooks/09_spraying_drone.ipynb`` reads)::

    python benchmarks/spraying.py

With ``--tuned FILE...`` (issue 29 §6) the rows are those gains files' sets (each flown
with the three tanks, whatever vehicle its file names), then the seeds of ``--controllers``
(none unless given: a controller with no tuned set); they go to the ``spraying-tuned``
block and ``docs/results/spraying_tuned.json``, and the Monte-Carlo (of the seed) is
skipped::

    python benchmarks/spraying.py --tuned tuning/results/*_sprayer/gains.json --controllers lqr
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count()}")

import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)

import agriuav_jax as ag  # noqa: E402
from agriuav_jax.ensemble import montecarlo as mc  # noqa: E402
from agriuav_jax.flight import CONTROLLERS, controller_of, get_controller  # noqa: E402
from agriuav_jax.gains.files import load_gains  # noqa: E402
from agriuav_jax.gains.synthesis import synthesize  # noqa: E402
from agriuav_jax.io import write_json  # noqa: E402
from agriuav_jax.mission import fly  # noqa: E402
from agriuav_jax.mission.settings import PX4_ACCEL, PX4_JERK  # noqa: E402
from agriuav_jax.model.vehicle import load_vehicle, vehicle_from_dict  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docblock import bench_parser, write_block  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def cross_track(sol) -> np.ndarray:
    """(S,) the horizontal error across the reference's direction of travel [m]."""
    p = np.asarray(sol.state[:, 0:2])
    r = np.asarray(sol.ref[:, 0:2])
    d = np.gradient(r, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    e = p - r
    return e[:, 0] * -d[:, 1] + e[:, 1] * d[:, 0]


def _mission(rows: float, spacing: float, speed: float, height: float, turn: str):
    """The rows (eight of ``rows`` m, ``spacing`` m apart, from home along north, the next
    one west) flown by :func:`~agriuav_jax.mission.fly` at ``speed`` [m/s] and ``height``
    [m] with PX4's auto-mission acceleration and jerk, the ``turn`` style at the row ends."""
    pts = [[0.0, 0.0, height]]
    for i in range(8):
        ends = (0.0, rows) if i % 2 == 0 else (rows, 0.0)
        pts += [[x, i * spacing, height] for x in ends]
    pts = np.asarray(pts[1:])  # the first row starts at home
    on = np.arange(len(pts) - 1) % 2 == 0  # the rows; the crossings between them off
    return fly(pts, speed, PX4_ACCEL, PX4_JERK, spray=on, turn=turn)


def _turn_speed(args, spray) -> float:
    """The speed [m/s] the mission flies through its turns (0: stop-and-turn)."""
    if args.turn == "stop":
        return 0.0
    return min(spray.speed, float(np.sqrt(PX4_ACCEL * args.spacing / 2.0)))


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--T", type=float, default=100.0, help="mission horizon [s]")
    ap.add_argument("--rows", type=float, default=100.0, help="row length [m]")
    ap.add_argument("--spacing", type=float, default=18.0, help="row spacing [m]")
    ap.add_argument("--masses", type=int, default=5, help="certificate grid points")
    ap.add_argument(
        "--turn", choices=("radius", "stop"), default="radius", help="row-end turns (radius)"
    )
    ap.add_argument("--n", type=int, default=256, help="Monte-Carlo spray histories")
    ap.add_argument("--mc-T", type=float, default=60.0, help="Monte-Carlo horizon [s]")
    ap.add_argument(
        "--controllers",
        nargs="+",
        default=None,
        help="controllers to fly on their seeds (default all six; with --tuned, none)",
    )
    ap.add_argument(
        "--tuned", type=Path, nargs="*", default=None, help="gains files to fly (their sets)"
    )
    args = ap.parse_args()
    if args.controllers is None:
        args.controllers = [] if args.tuned else list(CONTROLLERS)

    from agriuav_jax.analysis.certificate import Requirements, certify

    t_start = time.perf_counter()
    dry = load_vehicle("heavy-sprayer")
    wet = vehicle_from_dict({"preset": "heavy-sprayer", "tank": {"slosh": True}})
    baffled = vehicle_from_dict(
        {"preset": "heavy-sprayer", "tank": {"slosh": True, "baffled": True}}
    )
    spray = dry.spray
    lmi, _ = synthesize(dry.params)
    tuned = [load_gains(p) for p in args.tuned or []]  # (a file may name another vehicle)
    sets = [(f"{controller_of(g).name} (tuned)", g) for g in tuned]
    sets += [(name, get_controller(name).seed(lmi, dry.params)) for name in args.controllers]
    seeds = ", ".join(args.controllers)
    what = (
        "the tuned sets " + ", ".join(f"`{p}`" for p in args.tuned)
        if args.tuned
        else "each controller's seed for the heavy sprayer (the paper's loops on the LMI "
        "gains synthesized for it)"
    ) + (f" and the seeds of {seeds}" if args.tuned and seeds else "")
    command = "python benchmarks/spraying.py" + (
        " --tuned "
        + " ".join(map(str, args.tuned))
        + (f" --controllers {' '.join(args.controllers)}" if seeds else "")
        if args.tuned
        else ""
    )
    field = ag.load_conditions("field")
    ref = _mission(args.rows, args.spacing, spray.speed, spray.height, args.turn)
    m_full, m_empty = dry.max_takeoff_mass, float(dry.params.m_hat)
    t_empty = (m_full - m_empty) / spray.drain_rate
    prof = ag.MassProfile(
        np.array([0.0, t_empty, max(args.T, t_empty + 1.0)]), np.array([m_full, m_empty, m_empty])
    )
    cfg = ag.SimConfig(T=args.T, save_every=10)
    fc = dry.family_config()
    cert_range = (m_empty + fc.min_payload, m_full)  # with liquid to slosh
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')}, {platform.machine()} CPU, JAX "
        f"{jax.__version__}, float64, under `field`. Command: `{command}`.\n",
        f"Mission: {args.rows:g} m rows {args.spacing:g} m apart at "
        f"{spray.speed:g} m/s and {spray.height:g} m, flown as a trajectory the vehicle can "
        f"fly (`mission.fly`, turns `{args.turn}`: jerk-limited within {PX4_ACCEL:g} m/s² "
        f"and {PX4_JERK:g} m/s³, {_turn_speed(args, spray):.1f} m/s through the turns), "
        f"the tank draining {m_full:g} → "
        f"{m_empty:g} kg at {spray.flow_rate:g} L/min (empty at {t_empty:.0f} s), T = "
        f"{args.T:g} s; {what}; slosh: the 0.45 × 0.35 m "
        "box tank's first modes, bare wall (ζ = 0.002) or baffled (ζ = 0.025). Certificate: "
        f"{args.masses} masses over [{cert_range[0]:.1f}, {cert_range[1]:g}] kg (the lightest "
        "with the family's smallest payload: liquid to slosh), decay ≥ 0.1 /s of all modes "
        "but the slosh's, each slosh mode stable and decaying at least half of the liquid's "
        "own ζω on a held vehicle (docs/certificate.md), 6 dB, no common Lyapunov matrix.\n",
        "| controller | tank | z-RMSE [m] | max abs e_z [m] | cross-track RMSE [m] "
        "| max tilt [deg] | rates in the premise box [%] | max slosh, ≥ 4.3 kg on board [mm] "
        "| allocation saturated [%] | longest saturated [s] "
        "| min decay [1/s] | min decay, all but the slosh [1/s] | slosh decay / its own "
        "| min disk margin [dB] | certified |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    rows = []
    for name, g in sets:
        for label, v in (("rigid", dry), ("slosh", wet), ("slosh, baffled", baffled)):
            sol = ag.simulate(v.params, g, prof, ref, config=cfg, conditions=field)
            ez = np.asarray(sol.state[:, 2] - sol.ref[:, 2])
            ct = cross_track(sol)
            tilt = np.degrees(
                np.arccos(np.cos(np.asarray(sol.state[:, 6])) * np.cos(np.asarray(sol.state[:, 7])))
            )
            # the slosh while there is liquid to slosh (the family's smallest payload or more;
            # a near-empty tank's film moves far with no mass)
            wet_now = np.asarray(sol.mass) - m_empty >= fc.min_payload
            slosh = 0.0
            if sol.payload is not None:
                slosh = float(np.abs(np.asarray(sol.payload[:, :2])[wet_now]).max())
            rep = certify(
                g,
                conditions=field,
                mass_range=cert_range,
                n_masses=args.masses,
                params=v.params,
                requirements=Requirements(lyapunov=False),
            )
            rq = rep["requirements"]
            slosh_ratio = rq.get("payload_damping", {}).get("value")
            disks = [d for d in rep["disk_gain_margin_db"] if d is not None]
            disk = min(disks) if len(disks) == len(rep["masses"]) else None
            row = {
                "controller": name,
                "tank": label,
                "diverged": bool(sol.metrics.diverged),
                "z_rmse": float(np.sqrt(np.mean(ez**2))),
                "max_abs_ez": float(np.abs(ez).max()),
                "cross_track_rmse": float(np.sqrt(np.mean(ct**2))),
                "max_tilt_deg": float(tilt.max()),
                "premise_in_box_fraction": float(
                    1.0 - float(sol.metrics.premise_out_of_bounds_fraction)
                ),
                "max_slosh_m": slosh,
                "saturation_fraction": float(sol.metrics.saturation_fraction),
                "saturation_longest_s": float(sol.metrics.saturation_longest),
                "masses": [float(m) for m in rep["masses"]],
                "decay_rate": [float(d) for d in rep["decay_rate"]],
                "disk_gain_margin_db": [
                    None if d is None else float(d) for d in rep["disk_gain_margin_db"]
                ],
                "certified": bool(rep["certified"]),
                "decay_rate_other_modes_min": float(rq["decay_rate"]["value"]),
                "slosh_decay_over_own_min": slosh_ratio,
                "payload_modes": [r.get("payload_modes") for r in rep["per_mass"]],
            }
            rows.append(row)
            flown = f"{name} (diverged)" if row["diverged"] else name
            line = (
                f"| {flown} | {label} | {row['z_rmse']:.4f} | {row['max_abs_ez']:.3f} | "
                f"{row['cross_track_rmse']:.4f} | {row['max_tilt_deg']:.1f} | "
                f"{100 * row['premise_in_box_fraction']:.1f} | "
                f"{1e3 * slosh:.1f} | {100 * row['saturation_fraction']:.1f} | "
                f"{row['saturation_longest_s']:.2f} | {min(row['decay_rate']):.3f} | "
                f"{row['decay_rate_other_modes_min']:.3f} | "
                f"{'–' if slosh_ratio is None else f'{slosh_ratio:.2f}'} | "
                f"{'unstable' if disk is None else f'{disk:.2f}'} | {row['certified']} |"
            )
            print(line, flush=True)
            lines.append(line)

    if args.tuned:  # the tuned sets' rows alone; the Monte-Carlo is the seed run's
        lines.append(f"\n({time.perf_counter() - t_start:.0f} s in all.)\n")
        _write(args, lines, rows, [], "spraying-tuned", "spraying_tuned.json")
        return
    # Monte-Carlo over fill levels and flow rates: the spray family in the vehicle's ranges
    profs, _ = mc.sample_profiles("spray", args.n, 0, T=args.mc_T, config=fc)
    mcfg = ag.SimConfig(T=args.mc_T, save_every=100)
    lines += [
        "",
        f"Monte-Carlo: {args.n} spray histories (seed 0) of the vehicle's family (fill "
        f"{fc.min_payload:.1f}–{fc.m_max - fc.m_hat:g} kg, flow {fc.spray_rate[0] * 60:.0f}–"
        f"{fc.spray_rate[1] * 60:.0f} L/min, refills), helix, T = {args.mc_T:g} s, "
        "`paper-adaptive`:\n",
        "| tank | mean z-RMSE [m] | p95 z-RMSE [m] | mean xyz-RMSE [m] | diverged |",
        "|---|---|---|---|---|",
    ]
    g = get_controller("paper-adaptive").seed(lmi, dry.params)
    mc_rows = []
    for label, v in (("rigid", dry), ("slosh", wet)):
        res = mc.run(g, profs, ag.Helix(), config=mcfg, conditions=field, params=v.params)
        z = np.asarray(res.metrics.rmse[:, 2])
        xyz = np.asarray(res.metrics.rmse_xyz)
        div = np.asarray(res.metrics.diverged)
        ok = ~div
        r = {
            "tank": label,
            "mean_z_rmse": float(z[ok].mean()),
            "p95_z_rmse": float(np.percentile(z[ok], 95)),
            "mean_xyz_rmse": float(xyz[ok].mean()),
            "diverged_rate": float(div.mean()),
        }
        mc_rows.append(r)
        line = (
            f"| {label} | {r['mean_z_rmse']:.4f} | {r['p95_z_rmse']:.4f} | "
            f"{r['mean_xyz_rmse']:.4f} | {r['diverged_rate']:.1%} |"
        )
        print(line, flush=True)
        lines.append(line)
    lines.append(f"\n({time.perf_counter() - t_start:.0f} s in all.)\n")
    _write(args, lines, rows, mc_rows, "spraying", "spraying.json")


def _write(args, lines: list, rows: list, mc_rows: list, block: str, name: str) -> None:
    """``docs/results/NAME`` (atomically, :func:`agriuav_jax.io.write_json`) and, unless
    ``--no-doc``, the ``block`` of docs/vehicles.md."""
    mission = {k: [str(p) for p in v] if k == "tuned" and v else v for k, v in vars(args).items()}
    data = {"header": lines[:2], "mission": mission, "rows": rows, "montecarlo": mc_rows}
    write_json(ROOT / "docs" / "results" / name, data)
    if not args.no_doc:
        title = "## Measured: the heavy sprayer spraying a field"
        write_block(ROOT / "docs" / "vehicles.md", block, "\n".join(lines) + "\n", title)
        print(f"wrote the {block} block of docs/vehicles.md and docs/results/{name}")


if __name__ == "__main__":
    main()
