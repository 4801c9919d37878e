"""Throughput of the batched closed loop, side by side with its baselines, in one run.

Usage::

    python benchmarks/throughput.py [--batches 1 256 1024 4096] [--T 50] [--quick] [--no-doc]

Measures, on this machine and in this process (every CPU core is a JAX device, as in
``agriuav montecarlo``):

1. the project's sharded Monte-Carlo runner (float32, RK4, 1 kHz, full plant, both
   controllers, online metrics): compile time and vehicle-steps/s per batch size;
2. the same at 500 Hz with the Euler integrator (the like-for-like setting of crazyflow);
3. the NumPy reference closed loop of ``benchmarks/numpy_reference.py`` vectorised over the
   batch (shorter horizon: it is slow), and one ``scipy.integrate.solve_ivp`` rollout with the
   controller inside the right-hand side (what a user of the paper's method writes by hand);
4. a roofline: FLOPs per vehicle-step from XLA's cost analysis of one step, against the
   measured float32 peak of this machine (a GEMM and an element-wise FMA chain);
5. crazyflow's analytical quadrotor (Euler, 500 Hz, per-world mass) when it is installed
   (``pip install -e '.[bench]'``), else a message.

Prints a Markdown block and writes it into ``docs/performance.md`` between markers.
"""

from __future__ import annotations

import os

if "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "")
        + f" --xla_force_host_platform_device_count={os.cpu_count() or 1}"
    ).strip()

try:  # crazyflow must come before scipy (it sets SCIPY_ARRAY_API); optional
    import crazyflow  # noqa: F401
except ImportError:
    pass

import dataclasses  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import agriuav_jax as ag  # noqa: E402
from agriuav_jax.ensemble import montecarlo as mc  # noqa: E402

sys.path.insert(0, str(Path(__file__).parent))
from _docblock import bench_parser, write_block  # noqa: E402
from numpy_reference import NumpyClosedLoop, helix, mass_at  # noqa: E402


def f32(gains: ag.Gains) -> ag.Gains:
    return ag.Gains(jnp.asarray(gains.K_pid, jnp.float32), jnp.asarray(gains.K_ts, jnp.float32))


def jax_runner(gains, batch: int, T: float, dt: float, integrator: str) -> dict:
    n_dev = len(jax.devices())
    devices = jax.devices()[: max(1, min(n_dev, batch))]
    block = max(1, min(mc.BLOCK, batch // len(devices)))
    prof, _ = mc.sample_profiles("mixed", batch, 0, T=T)
    cfg = ag.SimConfig(T=T, dt=dt, save_every=round(T / dt), integrator=integrator)
    mesh = mc.make_mesh(devices)
    t0 = time.perf_counter()
    mc.run(gains, prof, ag.Helix(), config=cfg, chunk=batch, block=block, mesh=mesh)
    first = time.perf_counter() - t0
    res = mc.run(gains, prof, ag.Helix(), config=cfg, chunk=batch, block=block, mesh=mesh)
    n_steps = round(T / dt)
    return {
        "batch": batch,
        "devices": len(devices),
        "block": block,
        "n_steps": n_steps,
        "compile_s": max(first - res.wall_s, 0.0),
        "run_s": res.wall_s,
        "steps_per_s": batch * n_steps / res.wall_s,
        "diverged": int(np.sum(res.metrics.diverged)),
    }


def numpy_loop(gains, batch: int, T: float) -> dict:
    prof, _ = mc.sample_profiles("mixed", batch, 0, T=50.0)
    loop = NumpyClosedLoop(
        dataclasses.asdict(ag.UAVParams()), gains.K_pid, gains.K_ts, dtype=np.float32
    )
    t0 = time.perf_counter()
    loop.rollout(np.asarray(prof.times, np.float32), np.asarray(prof.masses, np.float32), T, 1e-3)
    wall = time.perf_counter() - t0
    return {"batch": batch, "T": T, "run_s": wall, "steps_per_s": batch * round(T / 1e-3) / wall}


def solve_ivp_rollout(gains, T: float) -> dict:
    """One rollout with scipy's RK45, the controller (with its integrals) inside the RHS."""
    from scipy.integrate import solve_ivp

    prof, _ = mc.sample_profiles("step", 1, 0, T=50.0)
    times, masses = np.asarray(prof.times), np.asarray(prof.masses)
    loop = NumpyClosedLoop(dataclasses.asdict(ag.UAVParams()), gains.K_pid, gains.K_ts)

    def rhs(t, y):
        x, ipos, iatt = y[:12, None], y[12:15, None], y[15:18, None]
        w2, e, err = loop.control(x, helix(t), ipos, iatt)
        dx = loop.deriv(x, w2, mass_at(times, masses, t))
        return np.concatenate([dx[:, 0], e[:, 0], err[:, 0]])

    y0 = np.zeros(18)
    y0[0:3] = helix(0.0)[0]
    t0 = time.perf_counter()
    sol = solve_ivp(rhs, (0.0, T), y0, method="RK45", rtol=1e-6, atol=1e-8, max_step=0.01)
    wall = time.perf_counter() - t0
    return {
        "T": T,
        "run_s": wall,
        "rhs_evals": int(sol.nfev),
        "steps_per_s": round(T / 1e-3) / wall,
        "status": int(sol.status),
    }


def flops_per_vehicle_step(gains, batch: int = 128) -> float:
    """XLA's FLOP count of one RK4 quaternion step (controllers + plant) per vehicle."""
    from agriuav_jax.flight.laws import ControllerConfig, attitude_control, position_control
    from agriuav_jax.model.dynamics import (
        allocate,
        mixer_inverse,
        normalize_quat_state,
        quat_attitude,
        rk4,
        state_derivative_quat,
    )

    params, ccfg = ag.UAVParams(), ControllerConfig()

    def step(x, mass, t):
        ref = tuple(r.reshape(3, 1) for r in ag.Helix()(t))
        ang, rate, _, rates = (*quat_attitude(x[6:10], x[10:13]), x[10:13])
        u1, ang_ref = position_control(params, ccfg, gains.K_pid, x[0:3], x[3:6], ref, x[0:3])
        tau, _, _ = attitude_control(ccfg, gains.K_ts, ang, rates, ang_ref, x[0:3], rate)
        speeds, _ = allocate(params, jnp.concatenate([u1[None], tau]), mixer_inverse(params))
        new = rk4(lambda y: state_derivative_quat(params, y, speeds, mass), 1e-3)(x)
        return normalize_quat_state(new)

    x = jnp.zeros((13, batch), jnp.float32).at[6].set(1.0)
    lowered = jax.jit(step).lower(x, jnp.ones(batch, jnp.float32), jnp.float32(0.3))
    cost = lowered.compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return float(cost["flops"]) / batch


def measured_peaks() -> dict:
    """Float32 peak of this machine: a 2048³ GEMM and an FMA chain over every device."""
    a = jnp.ones((2048, 2048), jnp.float32)
    mm = jax.jit(lambda a: a @ a)
    mm(a).block_until_ready()
    t0 = time.perf_counter()
    for _ in range(5):
        out = mm(a)
    out.block_until_ready()
    gemm = 5 * 2 * 2048**3 / (time.perf_counter() - t0)

    mesh = mc.make_mesh()
    n = 4096 * len(jax.devices())
    x = jax.device_put(
        jnp.linspace(0.0, 1.0, n, dtype=jnp.float32),
        jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch")),
    )
    reps = 20000

    @jax.jit
    def chain(x):
        def body(c, _):
            for _ in range(8):  # 8 independent-ish FMAs per iteration, 2 FLOPs each
                c = c * 0.999 + 0.001
            return c, None

        return jax.lax.scan(body, x, None, length=reps)[0]

    chain(x).block_until_ready()
    t0 = time.perf_counter()
    chain(x).block_until_ready()
    fma = n * reps * 8 * 2 / (time.perf_counter() - t0)
    return {"gemm_flops": gemm, "fma_flops": fma}


def crazyflow_run(batch: int, T: float) -> dict | str:
    """crazyflow's first-principles ("analytical") model: Euler at 500 Hz, its state
    controller at 500 Hz, one drone per world, a different mass per world, the worlds
    sharded over the same devices as ours."""
    try:
        import crazyflow  # noqa: F401
        from crazyflow.sim import Sim
    except (ImportError, RuntimeError) as exc:
        return f"not installed ({exc.__class__.__name__}): `pip install -e '.[bench]'`"
    try:
        from importlib.metadata import version

        sim = Sim(
            n_worlds=batch,
            n_drones=1,
            dynamics="first_principles",
            control="state",
            integrator="euler",
            freq=500,
            state_freq=500,
            attitude_freq=500,
            device="cpu",
            mesh=jax.sharding.Mesh(np.asarray(jax.devices()), ("worlds",)),
        )
        sim.reset()
        mass = sim.data.params.mass
        scale = jnp.linspace(0.8, 1.2, batch, dtype=mass.dtype).reshape(batch, 1, 1)
        sim.data = sim.data.replace(params=sim.data.params.replace(mass=mass * scale))
        cmd = np.zeros((batch, 1, 16), np.float32)
        cmd[..., 2], cmd[..., 12] = 1.0, 1.0  # hover at 1 m, identity attitude
        sim.state_control(cmd)
        n = round(T * 500)
        sim.step(n)  # compiles for this n
        jax.block_until_ready(sim.data)
        t0 = time.perf_counter()
        sim.step(n)
        jax.block_until_ready(sim.data)
        wall = time.perf_counter() - t0
        return {
            "batch": batch,
            "n_steps": n,
            "run_s": wall,
            "steps_per_s": batch * n / wall,
            "version": version("crazyflow"),
        }
    except Exception as exc:  # an API change in crazyflow must not break our benchmark
        return f"failed: {exc.__class__.__name__}: {exc}"


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 256, 1024, 4096])
    ap.add_argument("--T", type=float, default=50.0, help="horizon of the JAX runs [s]")
    ap.add_argument("--numpy-T", type=float, default=0.5, help="horizon of the NumPy runs [s]")
    ap.add_argument("--ivp-T", type=float, default=2.0, help="horizon of solve_ivp [s]")
    ap.add_argument("--quick", action="store_true", help="short horizons, for a smoke test")
    ap.add_argument(
        "--doc", type=Path, default=Path(__file__).parents[1] / "docs" / "performance.md"
    )
    args = ap.parse_args()
    if args.quick:
        args.T, args.numpy_T, args.ivp_T = 1.0, 0.05, 0.2

    gains = f32(ag.synthesize()[0])
    big = max(args.batches)
    rows = [jax_runner(gains, b, args.T, 1e-3, "rk4") for b in args.batches]
    euler500 = jax_runner(gains, big, args.T, 2e-3, "euler")
    np_rows = [numpy_loop(gains, b, args.numpy_T) for b in sorted({min(256, big), big})]
    ivp = solve_ivp_rollout(gains, args.ivp_T)
    flops = flops_per_vehicle_step(gains)
    peaks = measured_peaks()
    cf = crazyflow_run(big, args.T)

    by_batch = {r["batch"]: r for r in rows}
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {os.cpu_count()} CPU cores "
        f"({platform.machine()}), {len(jax.devices())} JAX devices, JAX {jax.__version__}, "
        f"float32.",
        f"Command: `python benchmarks/throughput.py --batches "
        f"{' '.join(map(str, args.batches))} --T {args.T:g}`" + (" --quick" if args.quick else ""),
        "",
        f"### Project rollout: RK4, 1 kHz, T = {args.T:g} s (full plant, both controllers, "
        "online metrics)",
        "",
        "| batch | devices × block | compile [s] | run [s] | vehicle-steps/s | diverged |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['batch']} | {r['devices']} × {r['block']} | {r['compile_s']:.2f} | "
            f"{r['run_s']:.2f} | {r['steps_per_s']:.3g} | {r['diverged']} |"
        )
    lines += [
        "",
        "### Baselines and peers (same run)",
        "",
        "| what | batch | vehicle-steps/s | project / it |",
        "|---|---|---|---|",
        f"| project, Euler, 500 Hz | {euler500['batch']} | {euler500['steps_per_s']:.3g} | "
        f"{by_batch[big]['steps_per_s'] / euler500['steps_per_s']:.2f} "
        "(RK4 1 kHz / Euler 500 Hz) |",
    ]
    for r in np_rows:
        ours = by_batch.get(r["batch"], by_batch[big])
        lines.append(
            f"| NumPy loop over the batch (T = {r['T']:g} s) | {r['batch']} | "
            f"{r['steps_per_s']:.3g} | {ours['steps_per_s'] / r['steps_per_s']:.0f}× |"
        )
    lines.append(
        f"| scipy solve_ivp RK45, one profile (T = {ivp['T']:g} s, {ivp['rhs_evals']} RHS "
        f"evaluations, 1 ms-step equivalents) | 1 | {ivp['steps_per_s']:.3g} | "
        f"{by_batch[big]['steps_per_s'] / ivp['steps_per_s']:.0f}× (at batch {big}) |"
    )
    if isinstance(cf, dict):
        lines.append(
            f"| crazyflow {cf['version']} analytical, Euler, 500 Hz | {cf['batch']} | "
            f"{cf['steps_per_s']:.3g} | {euler500['steps_per_s'] / cf['steps_per_s']:.2f} "
            f"(project Euler 500 Hz / crazyflow) |"
        )
    else:
        lines.append(f"| crazyflow: {cf} | – | – | – |")
    achieved = flops * by_batch[big]["steps_per_s"]
    lines += [
        "",
        "### Roofline",
        "",
        f"- XLA cost analysis: {flops:.0f} FLOPs per vehicle-step (controllers + RK4 plant, "
        "quaternion attitude; the metrics are not counted).",
        f"- Achieved at batch {big}: {achieved / 1e9:.2f} GFLOP/s.",
        f"- Measured float32 peaks: GEMM {peaks['gemm_flops'] / 1e9:.1f} GFLOP/s, element-wise "
        f"FMA chain {peaks['fma_flops'] / 1e9:.1f} GFLOP/s.",
        f"- So the rollout runs at {achieved / peaks['fma_flops']:.0%} of the element-wise peak "
        f"and {achieved / peaks['gemm_flops']:.0%} of the GEMM peak.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_doc:
        write_block(args.doc, "throughput", text, "## Throughput (`benchmarks/throughput.py`)")
        print(f"wrote {args.doc}")


if __name__ == "__main__":
    main()
