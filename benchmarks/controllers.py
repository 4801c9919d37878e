"""The controllers side by side in one harness (issue 20 §6), under ``field``: every
registered controller at its default (seed) parameters, or at the gains files given.

Columns: held-out mean and p95 z-RMSE and xyz-RMSE on ``--n`` mixed histories (seed
``--seed``, helix, T = ``--T``), the diverged rate; the largest sink (max |e_z|) on the
paper's large step (1.121 → 2.5 kg at 10 s) and on a full-tank take-off (3.0 kg), hovering;
the worst z-RMSE ``agriuav falsify`` finds on the drop family (``--falsify-budget``
rollouts, T = ``--falsify-T``, seeds 0 … ``--falsify-seeds`` − 1, the same for every
controller; the mean wind searched); the certificate over [``--mass-lo``, ``--mass-hi``]
(``--masses`` points): certified, the slowest decay rate and the smallest disk gain margin;
the mean rotor effort of the Monte-Carlo; vehicle-steps/s of the field rollouts (best of 3,
one process).

Writes the ``controllers-seed`` block of ``docs/controllers.md`` (``--tuned`` files: the
``controllers-tuned`` block) and the same rows, with the decay rate and disk margin at every
certificate mass and each controller's worst drop, to ``tuning/results/controllers/seed.json``
(``tuned.json``), which ``notebooks/08_controllers.ipynb`` reads::

    python benchmarks/controllers.py --n 1024 --seed 1
"""

from __future__ import annotations

import json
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
from agriuav_jax.flight import CONTROLLERS, controller_of  # noqa: E402
from agriuav_jax.gains.files import load_gains  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docblock import bench_parser, write_block  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
P = ag.UAVParams()


def _sink(gains, prof, cond, T) -> float:
    sol = ag.simulate(P, gains, prof, ag.Hover(), config=ag.SimConfig(T=T), conditions=cond)
    return float(np.max(np.abs(np.asarray(sol.state[:, 2] - sol.ref[:, 2]))))


def _throughput(gains, cond, batch=256, T=2.0) -> float:
    profs, _ = mc.sample_profiles("mixed", batch, 0, T=T)
    cfg = ag.SimConfig(T=T, save_every=100)
    best = np.inf
    for _ in range(4):  # the first compiles
        t0 = time.perf_counter()
        sol = ag.simulate_batch(P, gains, profs, ag.Helix(), config=cfg, conditions=cond)
        jax.block_until_ready(sol.metrics.rmse)
        best = min(best, time.perf_counter() - t0)
    return batch * cfg.n_steps / best


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--n", type=int, default=1024, help="held-out mixed histories")
    ap.add_argument("--seed", type=int, default=1, help="their seed")
    ap.add_argument("--T", type=float, default=50.0, help="horizon of every rollout [s]")
    ap.add_argument("--masses", type=int, default=9, help="certificate grid points")
    ap.add_argument("--mass-lo", type=float, default=1.0089, help="certificate range [kg]")
    ap.add_argument("--mass-hi", type=float, default=3.0, help="certificate range [kg]")
    ap.add_argument("--tuned", type=Path, nargs="*", default=None, help="gains files instead")
    ap.add_argument(
        "--lyapunov",
        action="store_true",
        help="also require the common Lyapunov matrix (minutes per window for the 80-130 "
        "state field loops of px4 and indi)",
    )
    ap.add_argument("--falsify-seeds", type=int, default=2, help="falsifier seeds (0: skip)")
    ap.add_argument("--falsify-budget", type=int, default=400, help="rollouts per search")
    ap.add_argument("--falsify-T", type=float, default=20.0, help="falsification horizon [s]")
    args = ap.parse_args()

    from agriuav_jax import synthesize
    from agriuav_jax.analysis.certificate import Requirements, certify
    from agriuav_jax.analysis.falsifier import falsify

    field = ag.load_conditions("field")
    lmi, _ = synthesize()
    if args.tuned:
        sets = {f"{controller_of(g).name} ({p})": g for p in args.tuned for g in [load_gains(p)]}
        block = "controllers-tuned"
    else:
        sets = {name: c.seed(lmi) for name, c in CONTROLLERS.items()}
        block = "controllers-seed"
    T = args.T
    large = ag.MassProfile(np.array([0.0, 10.0, 10.0, T]), np.array([P.m_hat, P.m_hat, 2.5, 2.5]))
    tank = ag.MassProfile(np.array([0.0, T]), np.array([3.0, 3.0]))
    profs, _ = mc.sample_profiles("mixed", args.n, args.seed, T=T)
    mcfg = ag.SimConfig(T=T, save_every=100)
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')}, {platform.machine()} CPU, JAX "
        f"{jax.__version__}, float64, under `field`. Command: `python benchmarks/controllers.py "
        f"--n {args.n} --seed {args.seed}"
        + (" --lyapunov" if args.lyapunov else "")
        + (" --tuned " + " ".join(str(p) for p in args.tuned) if args.tuned else "")
        + "`.\n",
        f"Monte-Carlo: {args.n} mixed histories (seed {args.seed}), helix, T = {T:g} s. Sinks: "
        f"hover, T = {T:g} s. Certificate: {args.masses} masses over [{args.mass_lo:g}, "
        f"{args.mass_hi:g}] kg, requirements decay ≥ 0.1 /s and a 6 dB disk gain margin"
        + (
            " and a common Lyapunov matrix"
            if args.lyapunov
            else " (the common Lyapunov matrix not required: `--lyapunov`)"
        )
        + f". Falsifier: drop family, objective z_rmse, budget {args.falsify_budget} "
        f"rollouts, 8 starts, T = {args.falsify_T:g} s, seeds 0–{args.falsify_seeds - 1} "
        "(the worst over them), mean wind searched.\n",
        "| controller | mean z-RMSE [m] | p95 z-RMSE [m] | mean xyz-RMSE [m] | diverged "
        "| large-step sink [m] | full-tank sink [m] | worst drop z-RMSE [m] | certified "
        "| min decay [1/s] | min disk margin [dB] | mean effort | vehicle-steps/s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    fcfg = ag.SimConfig(T=args.falsify_T, save_every=10)
    records = []
    print("\n".join(lines))
    for name, g in sets.items():
        t0 = time.perf_counter()
        res = mc.run(g, profs, ag.Helix(), config=mcfg, conditions=field)
        z = np.asarray(res.metrics.rmse[:, 2])
        xyz = np.asarray(res.metrics.rmse_xyz)
        div = np.asarray(res.metrics.diverged)
        eff = np.asarray(res.metrics.mean_control_effort)
        ok = ~div
        s_large, s_tank = _sink(g, large, field, T), _sink(g, tank, field, T)
        req = Requirements(lyapunov=args.lyapunov)
        rep = certify(g, conditions=field, mass_range=(args.mass_lo, args.mass_hi),
                      n_masses=args.masses, requirements=req)  # fmt: skip
        decay = float(np.min(rep["decay_rate"]))
        disks = [d for d in rep["disk_gain_margin_db"] if d is not None]
        disk = f"{min(disks):.2f}" if len(disks) == len(rep["masses"]) else "unstable"
        rate = _throughput(g, field)
        worst = None
        for k in range(args.falsify_seeds):
            f = falsify(g, "drop", budget=args.falsify_budget, seed=k, config=fcfg,
                        conditions=field)  # fmt: skip
            if worst is None or f["values"][0] > worst["value"]:
                worst = {
                    "value": float(f["values"][0]),
                    "seed": k,
                    "times": np.asarray(f["times"][0]).tolist(),
                    "masses": np.asarray(f["masses"][0]).tolist(),
                    "wind_mean": [float(w) for w in f["conditions"][0].wind.mean],
                }
        fz = f"{worst['value']:.4f}" if worst else "–"
        row = (
            f"| {name} | {z[ok].mean():.4f} | {np.percentile(z[ok], 95):.4f} | "
            f"{xyz[ok].mean():.4f} | {div.mean():.1%} | {s_large:.3f} | {s_tank:.3f} | {fz} | "
            f"{'yes' if rep['certified'] else 'no'} | {decay:.3f} | {disk} | "
            f"{eff[ok].mean():.4f} | {rate:.3g} |"
        )
        print(row, f"({time.perf_counter() - t0:.0f} s)", flush=True)
        lines.append(row)
        records.append(
            {
                "name": name,
                "controller": controller_of(g).name,
                "mean_z_rmse": float(z[ok].mean()),
                "p95_z_rmse": float(np.percentile(z[ok], 95)),
                "mean_xyz_rmse": float(xyz[ok].mean()),
                "diverged_rate": float(div.mean()),
                "large_step_sink": s_large,
                "full_tank_sink": s_tank,
                "worst_drop": worst,
                "certified": bool(rep["certified"]),
                "masses": [float(m) for m in rep["masses"]],
                "decay_rate": [float(d) for d in rep["decay_rate"]],
                "disk_gain_margin_db": [
                    None if d is None else float(d) for d in rep["disk_gain_margin_db"]
                ],
                "mean_effort": float(eff[ok].mean()),
                "vehicle_steps_per_s": rate,
            }
        )
    lines.append("")
    out = ROOT / "tuning" / "results" / "controllers" / f"{block.split('-')[1]}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(
        json.dumps({"header": lines[:2], "falsify_T": args.falsify_T, "rows": records}, indent=1)
        + "\n"
    )
    os.replace(tmp, out)
    print(f"wrote {out.relative_to(ROOT)}")
    if not args.no_doc:
        title = "## Measured: the controllers side by side"
        write_block(ROOT / "docs" / "controllers.md", block, "\n".join(lines) + "\n", title)
        print(f"wrote the {block} block of docs/controllers.md")


if __name__ == "__main__":
    main()
