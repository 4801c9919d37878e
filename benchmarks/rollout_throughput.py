"""Throughput of the batched closed-loop rollout: compile time and vehicle-steps per second.

Usage::

    python benchmarks/rollout_throughput.py [--batch 1024] [--T 50] [--dt 0.001] [--repeats 1]

Float32 (JAX's default), RK4, the full plant and both controllers, one mass profile per
rollout (random steps between 0.8 and 3 kg), metrics accumulated online, 51 saved samples
per rollout. Prints a table and writes it into ``docs/performance.md`` (between markers).
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import agriuav_jax as ag
from agriuav_jax.simulate import _simulate_batch

MARK_BEGIN = "<!-- rollout_throughput:begin -->"
MARK_END = "<!-- rollout_throughput:end -->"


def random_step_profiles(n: int, seed: int, T: float) -> ag.MassProfile:
    rng = np.random.default_rng(seed)
    t_step = rng.uniform(0.1 * T, 0.6 * T, n)
    m1 = rng.uniform(0.8, 3.0, n)
    times = np.stack([np.zeros(n), t_step, t_step], axis=1)
    masses = np.stack([np.full(n, 1.121), np.full(n, 1.121), m1], axis=1)
    return ag.MassProfile.from_breakpoints(times, masses)


def measure(batch: int, T: float, dt: float, repeats: int) -> dict:
    gains, _ = ag.synthesize()
    gains = ag.Gains(
        K_pid=jnp.asarray(gains.K_pid, jnp.float32), K_ts=jnp.asarray(gains.K_ts, jnp.float32)
    )
    n_steps = round(T / dt)
    cfg = ag.SimConfig(T=T, dt=dt, save_every=max(1, n_steps // 50))
    profiles = random_step_profiles(batch, 0, T)
    profiles = ag.MassProfile(
        jnp.asarray(profiles.times, jnp.float32), jnp.asarray(profiles.masses, jnp.float32)
    )
    ref = ag.Helix()
    x0 = ag.initial_state(ref, jnp.float32)
    params = ag.UAVParams()
    t0 = time.perf_counter()
    compiled = _simulate_batch.lower(params, gains, profiles, ref, x0, cfg).compile()
    compile_s = time.perf_counter() - t0
    walls = []
    for r in range(repeats):
        profiles = random_step_profiles(batch, r + 1, T)
        profiles = ag.MassProfile(
            jnp.asarray(profiles.times, jnp.float32), jnp.asarray(profiles.masses, jnp.float32)
        )
        t0 = time.perf_counter()
        sol = compiled(params, gains, profiles, ref, x0)
        jax.block_until_ready(sol)
        walls.append(time.perf_counter() - t0)
    wall = min(walls)
    return {
        "batch": batch,
        "T": T,
        "dt": dt,
        "n_steps": n_steps,
        "compile_s": compile_s,
        "wall_s": wall,
        "steps_per_s": batch * n_steps / wall,
        "diverged": int(np.sum(np.asarray(sol.metrics.diverged))),
        "mean_rmse_z": float(np.mean(np.asarray(sol.metrics.rmse[:, 2]))),
    }


def write_doc(text: str, path: Path) -> None:
    block = f"{MARK_BEGIN}\n{text}{MARK_END}"
    old = path.read_text() if path.exists() else "# Performance\n\n"
    if MARK_BEGIN in old:
        new = re.sub(
            re.escape(MARK_BEGIN) + ".*?" + re.escape(MARK_END), lambda _: block, old, flags=re.S
        )
    else:
        new = old.rstrip() + "\n\n" + block + "\n"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(new)
    os.replace(tmp, path)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--batch", type=int, nargs="+", default=[1024], help="batch sizes (rollouts)")
    ap.add_argument("--T", type=float, default=50.0, help="horizon [s]")
    ap.add_argument("--dt", type=float, default=0.001, help="step [s]")
    ap.add_argument("--repeats", type=int, default=1, help="timed runs per batch (best is kept)")
    ap.add_argument(
        "--doc", type=Path, default=Path(__file__).parents[1] / "docs" / "performance.md"
    )
    ap.add_argument("--no-doc", action="store_true", help="print only")
    args = ap.parse_args()

    rows = [measure(b, args.T, args.dt, args.repeats) for b in args.batch]
    cpu = platform.processor() or platform.machine()
    head = (
        f"Measured {time.strftime('%Y-%m-%d')} on {os.cpu_count()} CPU cores ({cpu}), "
        f"JAX {jax.__version__}, backend {jax.default_backend()}, float32, RK4, "
        f"T = {args.T:g} s, dt = {args.dt:g} s.\n"
        f"Command: `python benchmarks/rollout_throughput.py --batch "
        f"{' '.join(map(str, args.batch))} --T {args.T:g} --dt {args.dt:g}`\n\n"
    )
    table = (
        "| batch | steps/rollout | compile [s] | run [s] | vehicle-steps/s | diverged | "
        "mean z-RMSE [m] |\n|---|---|---|---|---|---|---|\n"
    )
    for r in rows:
        table += (
            f"| {r['batch']} | {r['n_steps']} | {r['compile_s']:.2f} | {r['wall_s']:.2f} | "
            f"{r['steps_per_s']:.3g} | {r['diverged']} | {r['mean_rmse_z']:.4f} |\n"
        )
    print(head + table)
    if not args.no_doc:
        write_doc(head + table, args.doc)
        print(f"wrote {args.doc}")


if __name__ == "__main__":
    main()
