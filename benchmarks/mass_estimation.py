"""The online mass estimator in the loop (issue 18 §5–6): ``paper`` against
``paper-adaptive`` on the same gains, under ``field`` (and ``ideal`` for the estimate at
constant mass), with our estimator, the PX4- and ArduPilot-style ones and the true mass.

- hover, T = 50 s: the paper's large step (1.121 → 2.5 kg at 10 s), a take-off with a full
  tank (3.0 kg from t = 0), the nominal mass: max |e_z|, the estimate's relative error 1, 3
  and 10 s after the change and its worst from 3 s after the change on, its noise (1σ) at
  constant mass;
- the paper's four scenarios on the helix: z-RMSE and max |e_z|;
- Monte-Carlo on held-out mixed histories (``--n``, seed ``--seed``): mean and p95 z-RMSE,
  diverged count;
- field throughput with and without the estimator (one process, interleaved, best of 3).

Writes the ``mass-estimation`` block of ``docs/controllers.md``::

    python benchmarks/mass_estimation.py --n 1024 --seed 1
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
from agriuav_jax.flight import AdaptiveGains, MassEstimatorParams, get_controller  # noqa: E402
from agriuav_jax.flight.hover_thrust import ArduPilotParams, Px4Params  # noqa: E402
from agriuav_jax.flight.oracle import OracleParams  # noqa: E402
from agriuav_jax.gains.files import load_gains  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docblock import bench_parser, write_block  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
P = ag.UAVParams()


def _cases(T: float) -> dict:
    return {
        "small step (1.121 → 1.5 kg at 10 s)": (
            ag.MassProfile(np.array([0.0, 10.0, 10.0, T]), np.array([P.m_hat, P.m_hat, 1.5, 1.5])),
            10.0,
        ),
        "large step (1.121 → 2.5 kg at 10 s)": (
            ag.MassProfile(np.array([0.0, 10.0, 10.0, T]), np.array([P.m_hat, P.m_hat, 2.5, 2.5])),
            10.0,
        ),
        "full-tank take-off (3.0 kg)": (
            ag.MassProfile(np.array([0.0, T]), np.array([3.0, 3.0])),
            0.0,
        ),
        "nominal mass (1.121 kg)": (
            ag.MassProfile(np.array([0.0, T]), np.array([P.m_hat, P.m_hat])),
            0.0,
        ),
    }


def _estimate_errors(sol, t_change: float) -> dict:
    t, m, mh = np.asarray(sol.t), np.asarray(sol.mass), np.asarray(sol.mass_estimate)
    rel = mh / m - 1.0
    out = {}
    for dt_ in (1.0, 3.0, 10.0):
        i = int(np.searchsorted(t, t_change + dt_))
        out[f"err_{dt_:g}s"] = float(abs(rel[i]))
    sel = t >= t_change + 3.0
    out["err_max_after_3s"] = float(np.max(np.abs(rel[sel])))
    out["noise"] = float(np.std(rel[sel]))
    return out


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--T", type=float, default=50.0, help="horizon of the cases [s]")
    ap.add_argument("--n", type=int, default=1024, help="held-out Monte-Carlo histories")
    ap.add_argument("--seed", type=int, default=1, help="their seed (the tuner's is 0)")
    ap.add_argument("--mc-T", type=float, default=50.0, help="Monte-Carlo horizon [s]")
    ap.add_argument("--batch", type=int, default=1024, help="throughput batch")
    ap.add_argument("--falsify-seeds", type=int, default=5, help="falsifier seeds (0: skip)")
    ap.add_argument("--falsify-budget", type=int, default=400, help="rollouts per search")
    ap.add_argument("--falsify-T", type=float, default=20.0, help="falsification horizon [s]")
    args = ap.parse_args()

    field = ag.load_conditions("field")
    lmi, _ = ag.synthesize()
    robust = load_gains(ROOT / "tuning/results/field_robust/gains.json")
    adapt = get_controller("paper-adaptive")
    sets = {
        "LMI seed, paper": lmi,
        "LMI seed, paper-adaptive": adapt.seed(lmi),
        "field_robust, paper": robust,
        "field_robust, paper-adaptive": adapt.seed(robust),
    }
    tuned_path = ROOT / "tuning/results/field_adaptive/gains.json"
    if tuned_path.exists():
        sets["field_adaptive (tuned), paper-adaptive"] = load_gains(tuned_path)
    #: what the scenarios, the Monte-Carlo, the falsifier and the throughput compare
    rival = list(sets)[-1]
    cfg = ag.SimConfig(T=args.T, save_every=10)
    lines = [
        f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()} "
        f"({os.cpu_count()} CPU cores), JAX {jax.__version__}, float64: "
        f"`python benchmarks/mass_estimation.py --n {args.n} --seed {args.seed}`. "
        "On the LMI seed's and field_robust's gains paper-adaptive runs each estimator's "
        "default parameters (not tuned) on the same K_pid, K_ts; field_adaptive (tuned) is "
        "`tuning/field_adaptive.toml`'s constrained tune (K_pid, K_ts and the estimator's "
        "noise moved together).\n",
        f"Hover, T = {args.T:g} s, under `field`; estimate errors |m̃/m − 1| 1, 3 and 10 s after "
        "the change, the worst from 3 s on, and the noise (1σ) from 3 s on:\n",
        "| gains | flight software | case | max \\|e_z\\| [m] | err 1 s | 3 s | 10 s "
        "| worst from 3 s | noise |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    print(lines[0])
    estimators = {
        "paper (m̂)": None,
        "paper-adaptive, ours (kalman)": MassEstimatorParams(),
        "paper-adaptive, PX4-style": Px4Params(),
        "paper-adaptive, ArduPilot-style": ArduPilotParams(),
        "paper-adaptive, true mass (oracle)": "oracle",
    }
    for gname, base in (("LMI seed", lmi), ("field_robust", robust)):
        for ename, est in estimators.items():
            if gname == "LMI seed" and ename not in ("paper (m̂)", "paper-adaptive, ours (kalman)"):
                continue
            for cname, (prof, t_c) in _cases(args.T).items():
                if est is None:
                    g = base
                elif est == "oracle":
                    g = AdaptiveGains(base.K_pid, base.K_ts, OracleParams(prof.times, prof.masses))
                else:
                    g = AdaptiveGains(base.K_pid, base.K_ts, est)
                sol = ag.simulate(P, g, prof, ag.Hover(), config=cfg, conditions=field)
                ez = float(np.max(np.abs(np.asarray(sol.state[:, 2] - sol.ref[:, 2]))))
                e = _estimate_errors(sol, t_c)
                row = (
                    f"| {gname} | {ename} | {cname} | {ez:.3f} | {e['err_1s']:.2%} | "
                    f"{e['err_3s']:.2%} | {e['err_10s']:.2%} | {e['err_max_after_3s']:.2%} | "
                    f"{e['noise']:.2%} |"
                )
                print(row)
                lines.append(row)
    if rival.startswith("field_adaptive"):
        for cname, (prof, t_c) in _cases(args.T).items():
            sol = ag.simulate(P, sets[rival], prof, ag.Hover(), config=cfg, conditions=field)
            ez = float(np.max(np.abs(np.asarray(sol.state[:, 2] - sol.ref[:, 2]))))
            e = _estimate_errors(sol, t_c)
            row = (
                f"| field_adaptive (tuned) | paper-adaptive, ours (kalman) | {cname} | {ez:.3f} | "
                f"{e['err_1s']:.2%} | {e['err_3s']:.2%} | {e['err_10s']:.2%} | "
                f"{e['err_max_after_3s']:.2%} | {e['noise']:.2%} |"
            )
            print(row)
            lines.append(row)
    prof = ag.MassProfile(np.array([0.0, args.T]), np.array([P.m_hat, P.m_hat]))
    sol = ag.simulate(P, sets[rival], prof, ag.Hover(), config=cfg)
    e = _estimate_errors(sol, 0.0)
    lines.append(
        f"\nUnder `ideal` (exact accelerometer) at the nominal mass our estimate's worst error "
        f"from 3 s on is {e['err_max_after_3s']:.1e} (relative).\n"
    )

    lines += [
        "The paper's scenarios on the helix, T = 50 s, under `field` (z-RMSE / max |e_z| [m]):\n",
        f"| scenario | field_robust, paper | {rival} | ratio (max) |",
        "|---|---|---|---|",
    ]
    for name in ag.SCENARIOS:
        vals = []
        for g in (robust, sets[rival]):
            s = ag.simulate(P, g, ag.scenario(name), ag.Helix(), config=cfg, conditions=field)
            ez = np.asarray(s.state[:, 2] - s.ref[:, 2])
            vals.append((float(s.metrics.rmse[2]), float(np.max(np.abs(ez)))))
        row = (
            f"| {name} | {vals[0][0]:.4f} / {vals[0][1]:.4f} | {vals[1][0]:.4f} / "
            f"{vals[1][1]:.4f} | {vals[0][1] / vals[1][1]:.2f}× |"
        )
        print(row)
        lines.append(row)

    profs, _ = mc.sample_profiles("mixed", args.n, args.seed, T=args.mc_T)
    mcfg = ag.SimConfig(T=args.mc_T, save_every=100)
    lines += [
        f"\nMonte-Carlo: {args.n} mixed histories (seed {args.seed}), T = {args.mc_T:g} s, "
        "helix, under `field`:\n",
        "| gains, controller | mean z-RMSE [m] | p95 [m] | diverged |",
        "|---|---|---|---|",
    ]
    for gname in ("field_robust, paper", rival):
        res = mc.run(sets[gname], profs, ag.Helix(), config=mcfg, conditions=field)
        z = np.asarray(res.metrics.rmse[:, 2])
        div = np.asarray(res.metrics.diverged)
        ok = z[~div]
        row = f"| {gname} | {ok.mean():.4f} | {np.percentile(ok, 95):.4f} | {int(div.sum())} |"
        print(row)
        lines.append(row)

    if args.falsify_seeds:
        from agriuav_jax.analysis.falsifier import falsify

        fcfg = ag.SimConfig(T=args.falsify_T, save_every=10)
        lines += [
            f"\nFalsification under `field` (`agriuav falsify`, objective z_rmse, budget "
            f"{args.falsify_budget}, T = {args.falsify_T:g} s, seeds 0–{args.falsify_seeds - 1}, "
            "mean wind searched): the worst z-RMSE found [m], over the seeds:\n",
            f"| family | field_robust, paper | {rival} | ratio |",
            "|---|---|---|---|",
        ]
        for fam in ("step", "drop"):
            worst = {}
            for gname in ("field_robust, paper", rival):
                vals = [
                    falsify(
                        sets[gname],
                        fam,
                        budget=args.falsify_budget,
                        seed=k,
                        config=fcfg,
                        conditions=field,
                    )["values"][0]
                    for k in range(args.falsify_seeds)
                ]
                worst[gname] = max(vals)
            a_, b_ = worst["field_robust, paper"], worst[rival]
            row = f"| {fam} | {a_:.4f} | {b_:.4f} | {a_ / b_:.1f}× |"
            print(row)
            lines.append(row)

    tprof, _ = mc.sample_profiles("mixed", args.batch, 0, T=10.0)
    tcfg = ag.SimConfig(T=10.0, save_every=100)
    best = {}
    for gname in ("field_robust, paper", rival) * 4:
        t0 = time.perf_counter()
        mc.run(sets[gname], tprof, ag.Helix(), config=tcfg, conditions=field, chunk=args.batch)
        w = time.perf_counter() - t0
        best[gname] = min(best.get(gname, float("inf")), w)  # the first of each compiles
    rate = {k: args.batch * 10_000 / v for k, v in best.items()}
    ratio = rate[rival] / rate["field_robust, paper"]
    line = (
        f"\nField throughput, batch {args.batch}, T = 10 s, best of 4 interleaved runs "
        f"(the first of each compiles): paper {rate['field_robust, paper']:.3g}, "
        f"{rival} {rate[rival]:.3g} vehicle-steps/s; "
        f"ratio {ratio:.2f}.\n"
    )
    print(line)
    lines.append(line)
    if not args.no_doc:
        write_block(
            ROOT / "docs" / "controllers.md",
            "mass-estimation",
            "\n".join(lines) + "\n",
            "## Measured: the estimator in the loop",
        )


if __name__ == "__main__":
    main()
