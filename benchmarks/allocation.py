"""What each control allocation costs a rollout (issue 29 §2): ``indi``'s seed flying the
helix under ``field`` with each allocation (``clip``, ``px4``, ``wls``: the gains'
``allocation`` override), over a batch of step profiles up to the heavy end of the paper's
range (so that some rollouts saturate), in one process, the allocations interleaved
round by round so that the machine's noise hits them alike. Prints vehicle-steps/s, the
ratio to ``clip`` and the share of steps saturated; writes the ``allocation-throughput``
block of ``docs/performance.md``::

    python benchmarks/allocation.py --batch 1024 --T 10
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time
from pathlib import Path

import jax
import numpy as np
from _docblock import bench_parser, publish

import agriuav_jax as ag
from agriuav_jax.flight import CONTROLLERS

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("clip", "px4", "wls")


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--batch", type=int, default=1024, help="rollouts per call (default 1024)")
    ap.add_argument("--T", type=float, default=10.0, help="horizon [s] (default 10)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved timed rounds (best)")
    args = ap.parse_args()
    P = ag.UAVParams()
    seed = CONTROLLERS["indi"].seed(None, P)
    masses = np.linspace(P.m_hat, 3.0, args.batch)
    step = args.T / 2
    profiles = ag.mass.stack_profiles(
        [
            ag.MassProfile(np.array([0.0, step, step, args.T]), np.array([P.m_hat, P.m_hat, m, m]))
            for m in masses
        ]
    )
    cfg = ag.SimConfig(T=args.T, save_every=100)
    cond = ag.load_conditions("field")
    gains = {k: dataclasses.replace(seed, allocation=k) for k in KINDS}

    def run(kind):
        sol = ag.simulate_batch(P, gains[kind], profiles, ag.Helix(), config=cfg, conditions=cond)
        jax.block_until_ready(sol.state)
        return sol

    first, best, sat = {}, {}, {}
    for kind in KINDS:
        t = time.perf_counter()
        sol = run(kind)
        first[kind] = time.perf_counter() - t
        sat[kind] = float(np.mean(np.asarray(sol.metrics.saturation_fraction)))
    for _ in range(args.rounds):
        for kind in KINDS:
            t = time.perf_counter()
            run(kind)
            best[kind] = min(best.get(kind, np.inf), time.perf_counter() - t)
            print(kind, f"{best[kind]:.3f} s", flush=True)
    steps = args.batch * round(args.T / cfg.dt)
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {os.cpu_count()} CPU cores "
        f"({platform.machine()}), JAX {jax.__version__}, float32, `indi`'s seed on the helix "
        f"under `field`, batch {args.batch} (steps from m̂ to {masses[-1]:g} kg at "
        f"{step:g} s), T = {args.T:g} s; best of {args.rounds} interleaved rounds.",
        f"Command: `python benchmarks/allocation.py --batch {args.batch} --T {args.T:g}`",
        "",
        "| allocation | vehicle-steps/s | / clip | first call [s] | steps saturated |",
        "|---|---|---|---|---|",
    ]
    for kind in KINDS:
        lines.append(
            f"| {kind} | {steps / best[kind]:.4g} | {best['clip'] / best[kind]:.2f} | "
            f"{first[kind]:.1f} | {sat[kind]:.2%} |"
        )
    publish(
        args,
        lines,
        ROOT / "docs" / "performance.md",
        "allocation-throughput",
        "## Control allocation: what each costs",
    )


if __name__ == "__main__":
    main()
