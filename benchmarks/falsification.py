"""Gradient falsification against derivative-free search at equal budget (issue 10 §3).

For each family and seed, three searches for the worst payload history of the LMI seed
gains, each allowed the same number of rollouts:

- **gradient**: ``agriuav_jax.analysis.falsifier.falsify`` (multi-start projected ascent, a
  value-and-gradient charged at its measured cost in rollouts);
- **random**: profiles drawn as ``agriuav montecarlo`` draws them
  (``montecarlo.sample_profiles``, instantaneous events), the worst kept;
- **CMA-ES** (the ``cmaes`` library) over the same normalised parameter box as the gradient
  search, population 8, bounds enforced by the library.

Then, for a requirement that the seed gains can violate, the rollouts each of gradient and
random search spends until its first violation. Prints the figures and rewrites the
``falsification`` block of ``docs/falsification.md``::

    python benchmarks/falsification.py [--families ramp drop] [--seeds 5] [--budget 400]
        [--T 10] [--requirement "always[1,T] |e_z| <= 3.46"] [--no-doc]
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _docblock import bench_parser, publish  # noqa: E402

import agriuav_jax as ag  # noqa: E402
from agriuav_jax.analysis import stl  # noqa: E402
from agriuav_jax.analysis.falsifier import _objective_fn, breakpoints, falsify, family_box  # noqa: E402
from agriuav_jax.ensemble.montecarlo import sample_profiles  # noqa: E402
from agriuav_jax.model.mass import MassProfile  # noqa: E402
from agriuav_jax.model.params import UAVParams  # noqa: E402
from agriuav_jax.sim.rollout import batch_rollout, initial_state  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
CHUNK = 8  # rollouts per evaluation call (the gradient search's starts)


def make_evaluator(gains, config, objective, requirement, chunk_size=CHUNK):
    """``f(times, masses) -> exact values (B,)``: the objective (or −robustness) of each
    profile, rollouts in chunks of ``chunk_size`` under one compiled program."""
    reference = ag.Helix()
    x0 = initial_state(reference, jnp.float64)
    f_obj = _objective_fn(objective, requirement, 0.01, config.dt * config.save_every, UAVParams())
    data = jax.random.key_data(jax.random.key(0))  # the noise falsify uses, every rollout
    keys = jax.random.wrap_key_data(jnp.broadcast_to(data, (chunk_size, *data.shape)))

    @jax.jit
    def chunk(times, masses):
        sol = batch_rollout(
            UAVParams(), gains, MassProfile(times, masses), reference, x0, config, ag.IDEAL, keys
        )
        return f_obj(sol)[1]

    def f(times, masses):
        times, masses = np.asarray(times), np.asarray(masses)
        n = times.shape[0]
        pad = (-n) % chunk_size
        if pad:
            times = np.concatenate([times, np.repeat(times[-1:], pad, 0)])
            masses = np.concatenate([masses, np.repeat(masses[-1:], pad, 0)])
        out = [
            np.asarray(
                chunk(
                    jnp.asarray(times[i : i + chunk_size]), jnp.asarray(masses[i : i + chunk_size])
                )
            )
            for i in range(0, times.shape[0], chunk_size)
        ]
        return np.concatenate(out)[:n]

    return f


def random_search(f, family, budget, seed, T):
    """Values of ``budget`` profiles drawn as the Monte-Carlo sampler draws them."""
    prof, _ = sample_profiles(family, budget, seed, T=T)
    return f(prof.times, prof.masses)


def cmaes_search(f, family, budget, seed, T):
    """CMA-ES (population 8) in the family's normalised box; values in evaluation order."""
    from cmaes import CMA

    box = family_box(family, T)
    P = len(box.names)
    opt = CMA(
        mean=np.full(P, 0.5),
        sigma=0.3,
        bounds=np.tile([0.0, 1.0], (P, 1)),
        seed=seed,
        population_size=CHUNK,
    )
    values = []
    while len(values) + CHUNK <= budget:
        xs = np.array([opt.ask() for _ in range(CHUNK)])
        times, masses = breakpoints(box, box.to_params(jnp.asarray(xs)), jnp.ones(CHUNK, bool))
        v = f(times, masses)
        values.extend(v.tolist())
        opt.tell([(x, -float(y) if np.isfinite(y) else 1e9) for x, y in zip(xs, v, strict=True)])
    return np.asarray(values)


def first_at_least(values, level=0.0):
    """1-based index of the first value > ``level`` (None when none is)."""
    hit = np.flatnonzero(np.asarray(values) > level)
    return int(hit[0]) + 1 if hit.size else None


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--families", nargs="+", default=["ramp", "drop"])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--budget", type=int, default=400, help="rollouts per search (400)")
    ap.add_argument("--T", type=float, default=10.0, help="horizon [s] (10)")
    ap.add_argument("--objective", default="z_rmse", choices=["z_rmse", "max_abs_z"])
    ap.add_argument(
        "--requirement", default="always[1,T] |e_z| <= 3.46", help="for the first-violation test"
    )
    ap.add_argument("--req-family", default="ramp", help="family of the first-violation test")
    ap.add_argument(
        "--req-budget", type=int, default=4000, help="random draws allowed to find a violation"
    )
    ap.add_argument(
        "--req-grad-budget", type=int, default=400, help="the gradient search's budget there"
    )
    args = ap.parse_args()

    gains, _ = ag.synthesize()
    config = ag.SimConfig(T=args.T, dt=1e-3, save_every=10)
    f = make_evaluator(gains, config, args.objective, None)
    rows, wins = [], {}
    for fam in args.families:
        for s in range(args.seeds):
            t0 = time.perf_counter()
            g = falsify(
                gains,
                fam,
                objective=args.objective,
                budget=args.budget,
                starts=CHUNK,
                seed=s,
                config=config,
            )
            t1 = time.perf_counter()
            r = random_search(f, fam, args.budget, s, args.T)
            t2 = time.perf_counter()
            c = cmaes_search(f, fam, args.budget, s, args.T)
            t3 = time.perf_counter()
            row = {
                "family": fam,
                "seed": s,
                "gradient": g["values"][0],
                "gradient_rollouts": g["rollouts_used"],
                "grad_cost": g["grad_cost"],
                "random": float(np.nanmax(r)),
                "cmaes": float(np.nanmax(c)),
                "cmaes_rollouts": len(c),
                "wall": (t1 - t0, t2 - t1, t3 - t2),
            }
            rows.append(row)
            print(row, flush=True)
        fam_rows = [x for x in rows if x["family"] == fam]
        wins[fam] = (
            sum(x["gradient"] >= x["random"] for x in fam_rows),
            sum(x["gradient"] > x["random"] * (1 + 1e-6) for x in fam_rows),
            sum(x["gradient"] >= x["cmaes"] for x in fam_rows),
        )

    # budget to the first violation of the requirement
    req = stl.parse(args.requirement)
    f_req = make_evaluator(gains, config, None, req, chunk_size=250)
    viol = []
    for s in range(args.seeds):
        g = falsify(
            gains,
            args.req_family,
            objective=None,
            requirement=req,
            budget=args.budget,
            starts=CHUNK,
            seed=s,
            config=config,
        )
        g_first = next((t["rollouts"] for t in g["trace"] if t["best"] > 0), None)
        r = random_search(f_req, args.req_family, args.req_budget, 1000 + s, args.T)
        viol.append(
            {
                "seed": s,
                "gradient": g_first,
                "random": first_at_least(r),
                "random_rate": float(np.mean(r > 0)),
                "worst_gradient": g["values"][0],
                "worst_random": float(np.nanmax(r)),
            }
        )
        print(viol[-1], flush=True)

    def fmt(x, p=4):
        return "–" if x is None else f"{x:.{p}g}"

    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {jax.device_count()} CPU device(s), "
        f"JAX {jax.__version__}, float64. Command: `python benchmarks/falsification.py "
        f"--families {' '.join(args.families)} --seeds {args.seeds} --budget {args.budget} "
        f"--T {args.T:g}`.",
        "",
        f"LMI seed gains, ideal plant, helix, T = {args.T:g} s; objective `{args.objective}` "
        f"[m], maximised; {args.budget} rollouts per search (the gradient search's "
        "value-and-gradient charged at its measured cost).",
        "",
        "| family | seed | gradient | random | CMA-ES | gradient's cost of a value-and-gradient "
        "[rollouts] | wall gradient / random / CMA-ES [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for x in rows:
        lines.append(
            f"| {x['family']} | {x['seed']} | {x['gradient']:.4f} | {x['random']:.4f} | "
            f"{x['cmaes']:.4f} | {x['grad_cost']:.1f} | "
            + " / ".join(f"{w:.0f}" for w in x["wall"])
            + " |"
        )
    lines.append("")
    for fam, (ge, gt, gc) in wins.items():
        lines.append(
            f"- {fam}: gradient ≥ random in {ge}/{args.seeds} seeds, > random in {gt}/"
            f"{args.seeds}; ≥ CMA-ES in {gc}/{args.seeds}."
        )
    lines += [
        "",
        f"Requirement `{args.requirement}` on the `{args.req_family}` family: rollouts until "
        f"the first violation (gradient: budget {args.req_grad_budget}; random: up to "
        f"{args.req_budget} draws, another seed).",
        "",
        "| seed | gradient [rollouts] | random [rollouts] | random's violation rate | "
        "worst −robustness gradient / random [m] |",
        "|---|---|---|---|---|",
    ]
    for v in viol:
        lines.append(
            f"| {v['seed']} | {fmt(v['gradient'])} | {fmt(v['random'])} | "
            f"{v['random_rate']:.2%} | {v['worst_gradient']:.4f} / {v['worst_random']:.4f} |"
        )
    g_med = np.median([v["gradient"] if v["gradient"] is not None else math.inf for v in viol])
    rate = np.mean([v["random_rate"] for v in viol])
    expected = (1.0 / rate) if rate > 0 else math.inf
    lines += [
        "",
        f"- Median rollouts to a violation: gradient {fmt(g_med)}; random search's expected "
        f"1 / rate = {fmt(expected)} (rate {rate:.3%} over {args.seeds} × {args.req_budget} "
        "draws).",
        "",
    ]
    publish(
        args,
        lines,
        ROOT / "docs" / "falsification.md",
        "falsification",
        "## Against derivative-free search at equal budget (`benchmarks/falsification.py`)",
    )


if __name__ == "__main__":
    main()
