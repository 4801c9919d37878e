"""Gradient tuning against CMA-ES and random search at equal budget, and the gradient's cost.

Usage::

    python benchmarks/tuning.py [--mode pid9|full] [--grad-mode auto|reverse|forward]
                                [--seeds 5] [--steps 30] [--batch 16] [--T 5] [--lr 0.2]
                                [--constrained] [--no-memory] [--no-doc]

First the cost of one value-and-gradient, in forward batches, in reverse and in forward mode,
on one training minibatch (``auto`` then trains Adam with the cheaper, at its measured cost).
For each seed: Adam (``agriuav_jax.tuning.train``), CMA-ES (the ``cmaes`` library) and
(1 + λ) random search, from the same LMI seed gains, same parametrisation and bounds, same
minibatch sequence; the baselines get 5× the gradient run's budget, counted in
rollout-equivalents (a value-and-gradient counts at the cost multiple measured here).
Reports held-out mean and p95 z-RMSE, diverged rate, rollouts used and wall time (median and
spread over seeds), whether Adam reaches CMA-ES's final held-out loss within 1/5 of CMA-ES's
budget, and the cost and peak memory of one value-and-gradient on 256 profiles of 50 s in both
modes (each in a fresh process). Writes ``docs/tuning.md``'s measured block (``tuning`` for
``--mode pid9``, ``tuning-full`` for ``full``) and ``docs/figures/tuning_heldout[_full].png``.

``--constrained`` (issue 9, item 7): the K_ts per-axis scales are tuned too, and every method
keeps the closed-loop constraints of ``tuning/field_robust.toml`` (decay ≥ 0.1 /s, a 6 dB
classical gain margin per wrench channel, over [0.9 m̂, 3 kg], 5 masses) at every accepted
step, on the ideal plant (a field constraint check costs ~10× more, for every candidate of
the baselines); all three start from the phase-1 point (:func:`tuning.constraints.restore`),
as ``agriuav tune`` does; float64 (the linearisation wants it). The table says whether each
final gain set is feasible; block ``tuning-constrained``, figure
``tuning_heldout_constrained.png``.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import agriuav_jax as ag
from agriuav_jax import plots
from agriuav_jax import tuning as tn
from agriuav_jax.ensemble import montecarlo as mc
from agriuav_jax.tuning.constraints import Constraints, check, restore

sys.path.insert(0, str(Path(__file__).parent))
from _docblock import bench_parser, write_block

mc.use_every_cpu_core()  # before JAX starts its backend

ROOT = Path(__file__).parents[1]
GRAD_MODES = ("reverse", "forward")


def cost_ratio(gains, batch: int, T: float, mode: str, grad_mode: str, axes: bool = False):
    """(value-and-grad time / value time, value time [s], vg time [s]) on one minibatch."""
    param, lc = tn.GainParametrization(mode=mode, ts_axis_scales=axes), tn.LossConfig()
    cfg = ag.SimConfig(T=T, save_every=tn._block_len(T, 1e-3))
    maker = tn.make_objective if grad_mode == "reverse" else tn.make_forward_objective
    value, vg = maker(gains, param, lc, cfg, ag.Helix())
    dtype = jnp.result_type(float)
    th = param.init().astype(dtype)
    times, masses = tn._profiles("mixed", batch, 1, T, dtype)
    jax.block_until_ready(value(th, times, masses))
    jax.block_until_ready(vg(th, times, masses))
    tv = min(_timed(value, th, times, masses) for _ in range(3))
    tg = min(_timed(vg, th, times, masses) for _ in range(3))
    return tg / tv, tv, tg


def _timed(f, *args) -> float:
    t0 = time.perf_counter()
    jax.block_until_ready(f(*args))
    return time.perf_counter() - t0


def memory_child(mode: str, grad_mode: str) -> None:
    """Run in a fresh process: one value-and-gradient, 256 profiles, 50 s; print peak RSS."""
    gains = ag.synthesize()[0]
    ratio, tv, tg = cost_ratio(gains, 256, 50.0, mode, grad_mode)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"{ratio} {tv} {tg} {peak_mb}")


def heldout(gains, theta, param, n=1024, T=50.0):
    prof, _ = mc.sample_profiles("mixed", n, 20_000, T=T)
    res = mc.run(
        param.gains(gains, theta), prof, ag.Helix(), config=ag.SimConfig(T=T, save_every=100)
    )
    z = np.asarray(res.metrics.rmse)[:, 2]
    return (
        float(z.mean()),
        float(np.percentile(z, 95)),
        float(np.asarray(res.metrics.diverged).mean()),
    )


def main() -> None:
    if "--memory-child" in sys.argv:
        memory_child(*sys.argv[sys.argv.index("--memory-child") + 1 :][:2])
        return
    ap = bench_parser(__doc__)
    ap.add_argument("--mode", choices=("pid9", "full"), default="pid9", help="what is tuned")
    ap.add_argument("--grad-mode", choices=("auto", "reverse", "forward"), default="auto")
    ap.add_argument("--lr", type=float, default=0.2, help="Adam's learning rate")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--T", type=float, default=5.0, help="training horizon [s]")
    ap.add_argument("--eval-n", type=int, default=1024)
    ap.add_argument("--constrained", action="store_true", help="see the module docstring")
    ap.add_argument("--no-memory", action="store_true", help="skip the 256 x 50 s memory runs")
    args = ap.parse_args()
    if args.constrained:
        jax.config.update("jax_enable_x64", True)

    gains = ag.synthesize()[0]
    costs = {
        gm: cost_ratio(gains, args.batch, args.T, args.mode, gm, args.constrained)
        for gm in GRAD_MODES
    }
    for gm, (r, a, b) in costs.items():
        print(f"{gm}: value-and-gradient = {r:.2f} forward batches ({a:.3f} s vs {b:.3f} s)")
    grad_mode = args.grad_mode
    if grad_mode == "auto":
        grad_mode = min(GRAD_MODES, key=lambda gm: costs[gm][0])
    ratio, tv, tg = costs[grad_mode]
    param = tn.GainParametrization(mode=args.mode, ts_axis_scales=args.constrained)
    lc = tn.LossConfig()
    sim = ag.SimConfig(T=args.T, save_every=tn._block_len(args.T, 1e-3))
    cons, theta0, feasible = None, None, {"adam": [], "cmaes": [], "random": []}
    if args.constrained:
        cons = Constraints(
            min_decay_rate=0.1, min_gain_margin_db=6.0, mass_range=(0.9 * 1.121, 3.0), n_masses=5
        )
        theta0, rows = restore(cons, param, gains)
        print(f"phase 1: {len(rows) - 1} iterations, smallest slack {rows[-1]['min_slack']:.4f}")
    results = {"adam": [], "cmaes": [], "random": []}
    curves = {"adam": [], "cmaes": [], "random": []}
    for seed in range(args.seeds):
        tc = tn.TrainConfig(
            batch=args.batch,
            steps=args.steps,
            seed=1000 * seed,
            heldout_n=128,
            heldout_seed=10_000,
            eval_every=3,
            heldout_T=50.0,
        )
        budget_adam = args.steps * args.batch * ratio
        for method in results:
            t0 = time.perf_counter()
            if method == "adam":
                theta, hist = tn.train(
                    gains,
                    param,
                    lc,
                    sim,
                    tc,
                    ag.Helix(),
                    optimizer=tn.default_optimizer(args.lr),
                    grad_mode=grad_mode,
                    grad_cost=ratio,
                    constraints=cons,
                    theta0=theta0,
                )
            else:
                search = tn.cmaes_search if method == "cmaes" else tn.random_search
                theta, hist = search(
                    gains,
                    param,
                    lc,
                    sim,
                    tc,
                    ag.Helix(),
                    budget=5 * budget_adam,
                    popsize=8,
                    sigma=0.3,
                    rng_seed=seed,
                    constraints=cons,
                    theta0=theta0,
                )
            wall = time.perf_counter() - t0
            mean, p95, div = heldout(gains, theta, param, n=args.eval_n)
            if cons is not None:
                feasible[method].append(check(cons, param.gains(gains, theta))[0])
            results[method].append(
                {
                    "mean": mean,
                    "p95": p95,
                    "div": div,
                    "wall": wall,
                    "rollouts": hist.rows[-1]["rollouts"],
                }
            )
            curves[method].append(
                [
                    (r["rollouts"], r["heldout_loss"])
                    for r in hist.rows
                    if np.isfinite(r["heldout_loss"])
                ]
            )
            print(seed, method, results[method][-1], flush=True)

    start = param.init() if theta0 is None else jnp.asarray(theta0)
    seed_mean, seed_p95, seed_div = heldout(gains, start, param, n=args.eval_n)
    # does Adam reach CMA-ES's final held-out (monitoring) loss within 1/5 of CMA-ES's budget?
    reach = []
    for a, c in zip(curves["adam"], curves["cmaes"], strict=True):
        # CMA-ES's best monitoring loss (its returned theta), not its last evaluation, which
        # can be of a mean that diverges on a held-out profile
        target, budget_c = min(loss for _, loss in c), c[-1][0]
        hit = [r for r, l in a if l <= target]
        reach.append(hit[0] / budget_c if hit else float("inf"))

    big = {}
    for gm in () if args.no_memory else GRAD_MODES:
        child = subprocess.run(
            [sys.executable, __file__, "--memory-child", args.mode, gm],
            capture_output=True,
            text=True,
            check=True,
        )
        big[gm] = tuple(float(x) for x in child.stdout.split()[-4:])

    fmt_reach = ["never" if not np.isfinite(x) else f"{x:.2f}" for x in reach]

    def med(xs):
        xs = np.asarray(xs, float)
        return f"{np.median(xs):.4g} [{xs.min():.4g}, {xs.max():.4g}]"

    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {os.cpu_count()} CPU cores, "
        f"{len(jax.devices())} JAX devices, JAX {jax.__version__}, "
        f"{'float64' if args.constrained else 'float32'}.",
        f"Command: `python benchmarks/tuning.py --mode {args.mode} --grad-mode "
        f"{args.grad_mode} --seeds {args.seeds} --steps {args.steps} --batch {args.batch} "
        f"--T {args.T:g} --lr {args.lr:g}"
        + (" --constrained" if args.constrained else "")
        + (" --no-memory" if args.no_memory else "")
        + "`",
        "",
        f"Tuned: `{args.mode}` ({param.size} parameters). Training: mixed profiles, "
        f"{args.batch} per minibatch, T = {args.T:g} s; Adam {args.steps} steps (lr "
        f"{args.lr:g}, clip 1, {grad_mode} mode); held-out monitoring on 128 profiles of 50 s; "
        "CMA-ES and random search (population 8, σ = 0.3) get 5× Adam's budget. One "
        "value-and-gradient on a training minibatch, measured here: "
        + "; ".join(
            f"{gm} mode {costs[gm][0]:.1f} forward batches ({costs[gm][1]:.3f} s vs "
            f"{costs[gm][2]:.3f} s)"
            for gm in GRAD_MODES
        )
        + f"; Adam's budget counts {ratio:.1f} per step and profile. Held-out: {args.eval_n} "
        f"mixed profiles of 50 s from another seed. Median [min, max] over {args.seeds} seeds.",
        "",
        *(
            [
                "Constraints at every evaluated step (all three methods), ideal plant: decay "
                f"≥ {cons.min_decay_rate:g} /s and a {cons.min_gain_margin_db:g} dB "
                "loop-at-a-time disk gain margin per wrench channel over "
                f"[{cons.mass_range[0]:.4g}, {cons.mass_range[1]:g}] kg ({cons.n_masses} "
                "masses); every method starts from the phase-1 point (the seed violates the "
                "disk margin at 3 kg), the first row; Adam's updates are projected along the "
                "constraints. 'feasible': final gains meeting the constraints, of the seeds."
            ]
            if cons is not None
            else []
        ),
        "",
        "| method | held-out mean z-RMSE [m] | p95 z-RMSE [m] | diverged rate | rollouts used "
        "| wall [s] |" + (" feasible |" if cons is not None else ""),
        "|---|---|---|---|---|---|" + ("---|" if cons is not None else ""),
        f"| {'phase-1 start' if cons is not None else 'LMI seed (no tuning)'} | {seed_mean:.4g} "
        f"| {seed_p95:.4g} | {seed_div:.3g} | 0 | 0 |" + (" – |" if cons is not None else ""),
    ]
    for method, rs in results.items():
        lines.append(
            f"| {method} | {med([r['mean'] for r in rs])} | {med([r['p95'] for r in rs])} "
            f"| {med([r['div'] for r in rs])} | {med([r['rollouts'] for r in rs])} "
            f"| {med([r['wall'] for r in rs])} |"
            + (f" {sum(feasible[method])}/{len(rs)} |" if cons is not None else "")
        )
    best_adam = np.median([r["mean"] for r in results["adam"]])
    lines += [
        "",
        f"- Mean z-RMSE reduction of Adam against the "
        f"{'phase-1 start' if cons is not None else 'seed'}: {1 - best_adam / seed_mean:.1%} "
        "(median over seeds).",
        f"- Budget Adam needs to reach CMA-ES's best monitoring loss, as a fraction of CMA-ES's "
        f"budget, per seed: {', '.join(fmt_reach)}.",
        *(
            f"- One value-and-gradient on 256 profiles of 50 s at 1 kHz, {gm} mode: "
            f"{big[gm][0]:.1f}× one forward batch ({big[gm][1]:.2f} s vs {big[gm][2]:.2f} s), "
            f"peak RSS {big[gm][3] / 1024:.2f} GB (fresh process)."
            for gm in big
        ),
        "",
    ]
    text = "\n".join(lines)
    print(text)
    suffix = ("" if args.mode == "pid9" else f"_{args.mode}") + (
        "_constrained" if args.constrained else ""
    )
    fig = plots.tuning_comparison(curves)
    plots.save_figure(fig, ROOT / "docs" / "figures" / f"tuning_heldout{suffix}.png")
    if not args.no_doc:
        block = ("tuning" if args.mode == "pid9" else f"tuning-{args.mode}") + (
            "-constrained" if args.constrained else ""
        )
        write_block(ROOT / "docs" / "tuning.md", block, text)
        print("wrote docs/tuning.md")


if __name__ == "__main__":
    main()
