"""Where the cost of a tuning gradient goes on this CPU: reverse and forward mode against a
forward batch, by batch size, with XLA's own cost analysis and kernel counts.

Usage::

    python benchmarks/gradient_cost.py [--batches 32 256 1024] [--T 1] [--no-doc]

For each batch of mixed profiles (horizon ``--T`` s, RK4 1 kHz, float32, every core a JAX
device): the time of one loss evaluation, of one reverse-mode value-and-gradient (the nested,
checkpointed scan of ``agriuav_jax.tuning.make_objective``) and of one forward-mode
value-and-gradient (9 tangents, ``make_forward_objective``), best of three, per vehicle-step
and as ratios. Then, for 256 profiles on one device, the FLOPs and bytes that XLA's cost
analysis assigns to the compiled loss and the compiled reverse-mode gradient (loop bodies
counted once, so these are per-step figures), and the number of fused kernels in their loop
bodies. Writes the ``gradient`` block of ``docs/performance.md``.
"""

from __future__ import annotations

import os
import re
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

import agriuav_jax as ag
from agriuav_jax import tuning as tn
from agriuav_jax.ensemble import montecarlo as mc

sys.path.insert(0, str(Path(__file__).parent))
from _docblock import bench_parser, write_block

mc.use_every_cpu_core()  # before JAX starts its backend

ROOT = Path(__file__).parents[1]


def _objectives(gains, T: float):
    param, lc = tn.GainParametrization(), tn.LossConfig()
    cfg = ag.SimConfig(T=T, save_every=tn._block_len(T, 1e-3))
    value, reverse = tn.make_objective(gains, param, lc, cfg, ag.Helix())
    _, forward = tn.make_forward_objective(gains, param, lc, cfg, ag.Helix())
    return param.init().astype(jnp.float32), value, reverse, forward


def _best_of(f, *args, n=3) -> float:
    jax.block_until_ready(f(*args))
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - t0)
    return min(times)


def _loop_fusions(hlo: str) -> list[int]:
    """Fused kernels in the body of each while loop of a compiled HLO module (text)."""
    bodies = {}
    name = None
    for line in hlo.splitlines():
        head = re.match(r"^%(\S+) .*\{$", line)
        if head:
            name, bodies[head.group(1)] = head.group(1), 0
        elif line.startswith("}"):
            name = None
        elif name is not None and re.search(r"= \S+ fusion\(", line):
            bodies[name] += 1
    return [bodies.get(b, 0) for b in re.findall(r"while\(.*?body=%([^,\s]+)", hlo)]


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--batches", type=int, nargs="+", default=[32, 256, 1024])
    ap.add_argument("--T", type=float, default=1.0, help="horizon [s]")
    args = ap.parse_args()

    gains = ag.synthesize()[0]
    theta, value, reverse, forward = _objectives(gains, args.T)
    n_steps = round(args.T / 1e-3)
    rows = []
    for batch in args.batches:
        times, masses = tn._profiles("mixed", batch, 1, args.T, jnp.float32)
        t = {
            name: _best_of(f, theta, times, masses)
            for name, f in (("value", value), ("reverse", reverse), ("forward", forward))
        }
        us = {k: v / (n_steps * batch) * 1e6 for k, v in t.items()}
        rows.append(
            f"| {batch} | {us['value']:.3f} | {us['reverse']:.3f} | {us['forward']:.3f} "
            f"| {t['reverse'] / t['value']:.1f} | {t['forward'] / t['value']:.1f} |"
        )
        print(rows[-1], flush=True)

    # XLA's view of one step, one device, 256 profiles (the shapes matter, not the horizon)
    dev = jax.devices()[:1]
    times, masses = tn._profiles("mixed", 256, 1, 0.2, jnp.float32)
    times, masses = jax.device_put(times, dev[0]), jax.device_put(masses, dev[0])
    theta_s, value_s, reverse_s, _ = _objectives(gains, 0.2)
    stats = {}
    for name, f in (("value", value_s), ("reverse", reverse_s)):
        compiled = f.lower(theta_s, times, masses).compile()
        cost = compiled.cost_analysis()
        cost = cost[0] if isinstance(cost, list) else cost
        stats[name] = (cost["flops"], cost["bytes accessed"], _loop_fusions(compiled.as_text()))
        print(name, stats[name], flush=True)
    (fv, bv, kv), (fr, br, kr) = stats["value"], stats["reverse"]

    text = "\n".join(
        [
            f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {os.cpu_count()} CPU cores, "
            f"{len(jax.devices())} JAX devices, JAX {jax.__version__}, float32.",
            f"Command: `python benchmarks/gradient_cost.py --batches "
            f"{' '.join(map(str, args.batches))} --T {args.T:g}`",
            "",
            f"Mixed profiles, T = {args.T:g} s, RK4 1 kHz, 9 tuned PID gains; µs per "
            "vehicle-step (best of three), and the value-and-gradient over the loss alone:",
            "",
            "| batch | loss [µs] | reverse value+grad [µs] | forward value+grad [µs] "
            "| reverse / loss | forward / loss |",
            "|---|---|---|---|---|---|",
            *rows,
            "",
            "XLA's cost analysis of the compiled programs (one device, 256 profiles; loop "
            "bodies counted once, i.e. per step):",
            "",
            f"- FLOPs: loss {fv:.3g}, reverse value-and-gradient {fr:.3g} ({fr / fv:.1f}×); "
            f"bytes accessed: {bv:.3g} vs {br:.3g} ({br / bv:.1f}×).",
            f"- Fused kernels per loop body: loss {kv}; reverse value-and-gradient {kr} "
            "(forward pass, rematerialisation and transposed step, inner and outer loops).",
            "",
        ]
    )
    print(text)
    if not args.no_doc:
        write_block(
            ROOT / "docs" / "performance.md",
            "gradient",
            text,
            title="## Gradients (`benchmarks/gradient_cost.py`)",
        )
        print("wrote docs/performance.md")


if __name__ == "__main__":
    main()
