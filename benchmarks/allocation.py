"""What each control allocation costs a rollout (issue 29 §2): ``indi``'s seed flying the
helix under ``field`` with each allocation (``clip``, ``px4``, ``wls``: the gains'
``allocation`` override), over a batch of step profiles up to the heavy end of the paper's
range (so that some rollouts saturate), in one process, the allocations interleaved
round by round so that the machine's noise hits them alike. Prints vehicle-steps/s, the
ratio to ``clip`` and the share of steps saturated; writes the ``allocation-throughput``
block of ``docs/performance.md``::

    python benchmarks/allocation.py --batch 1024 --T 10

``--sprayer``: instead, ``indi``'s seed flying the heavy sprayer's mission of
``benchmarks/spraying.py`` (its rows, turns and draining tank, under ``field``, float64)
with each allocation and each tank (rigid, sloshing, baffled): height and cross-track
errors, tilt and saturation; the ``allocation-sprayer`` block of ``docs/vehicles.md``::

    python benchmarks/allocation.py --sprayer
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


def sprayer(args) -> None:
    """``--sprayer``: the heavy sprayer's mission with each allocation (module docstring)."""
    jax.config.update("jax_enable_x64", True)
    import spraying as sp

    from agriuav_jax.model.vehicle import load_vehicle, vehicle_from_dict

    dry = load_vehicle("heavy-sprayer")
    tanks = {
        "rigid": dry,
        "slosh": vehicle_from_dict({"preset": "heavy-sprayer", "tank": {"slosh": True}}),
        "slosh, baffled": vehicle_from_dict(
            {"preset": "heavy-sprayer", "tank": {"slosh": True, "baffled": True}}
        ),
    }
    spray, T = dry.spray, 100.0
    ref = sp._mission(100.0, 18.0, spray.speed, spray.height, "radius")
    m_full, m_empty = dry.max_takeoff_mass, float(dry.params.m_hat)
    t_empty = (m_full - m_empty) / spray.drain_rate
    prof = ag.MassProfile(
        np.array([0.0, t_empty, max(T, t_empty + 1.0)]), np.array([m_full, m_empty, m_empty])
    )
    cfg = ag.SimConfig(T=T, save_every=10)
    field = ag.load_conditions("field")
    seed = CONTROLLERS["indi"].seed(ag.synthesize(dry.params)[0], dry.params)
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')}, {platform.machine()} CPU, JAX "
        f"{jax.__version__}, float64, under `field`: `indi`'s seed on `benchmarks/spraying.py`'s "
        f"mission (T = {T:g} s, the tank draining {m_full:g} → {m_empty:g} kg), each "
        'allocation by the gains\' `"allocation"`. Command: '
        "`python benchmarks/allocation.py --sprayer`",
        "",
        "| allocation | tank | diverged | z-RMSE [m] | cross-track RMSE [m] | max tilt [deg] "
        "| saturated [%] | longest saturated [s] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for kind in KINDS:
        g = dataclasses.replace(seed, allocation=kind)
        for label, v in tanks.items():
            sol = ag.simulate(v.params, g, prof, ref, config=cfg, conditions=field)
            ez = np.asarray(sol.state[:, 2] - sol.ref[:, 2])
            ct = sp.cross_track(sol)
            x = np.asarray(sol.state)
            tilt = np.degrees(np.arccos(np.cos(x[:, 6]) * np.cos(x[:, 7])))
            lines.append(
                f"| {kind} | {label} | {'yes' if bool(sol.metrics.diverged) else 'no'} | "
                f"{np.sqrt(np.mean(ez**2)):.4f} | {np.sqrt(np.mean(ct**2)):.3f} | "
                f"{tilt.max():.1f} | {100 * float(sol.metrics.saturation_fraction):.2f} | "
                f"{float(sol.metrics.saturation_longest):.2f} |"
            )
            print(lines[-1], flush=True)
    publish(args, lines, ROOT / "docs" / "vehicles.md", "allocation-sprayer")


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--batch", type=int, default=1024, help="rollouts per call (default 1024)")
    ap.add_argument("--T", type=float, default=10.0, help="horizon [s] (default 10)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved timed rounds (best)")
    ap.add_argument("--sprayer", action="store_true", help="indi on the sprayer's mission")
    args = ap.parse_args()
    if args.sprayer:
        return sprayer(args)
    P = ag.UAVParams()
    seed = CONTROLLERS["indi"].seed(None, P)
    masses = np.linspace(P.m_hat, 3.0, args.batch)
    step = args.T / 2
    profiles = ag.stack_profiles(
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
