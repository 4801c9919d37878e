"""Monte-Carlo at scale: ``agriuav montecarlo --n N --T 50`` end to end, wall time and peak
memory, and what 10^6 and 10^7 profiles would take, from the measured per-device rate.

Runs the CLI in a fresh process (as a user would), reads its ``run.json``, measures the
child's peak RSS (``getrusage``), times the profile sampling on its own, and rewrites the
``montecarlo-scale`` block of ``docs/performance.md``::

    python benchmarks/montecarlo_scale.py --n 100000 --T 50
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _docblock import write_block

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="profiles (default 100000)")
    ap.add_argument("--T", type=float, default=50.0, help="horizon [s] (default 50)")
    ap.add_argument("--chunk", type=int, default=1024, help="rollouts per chunk (default 1024)")
    ap.add_argument("--no-doc", action="store_true", help="print only; leave the docs alone")
    args = ap.parse_args()

    from agriuav_jax import montecarlo as mc

    t0 = time.perf_counter()
    mc.sample_profiles("mixed", 10_000, 0, T=args.T)
    sample_s_per_profile = (time.perf_counter() - t0) / 10_000

    tmp = Path(tempfile.mkdtemp(prefix="agriuav-scale-"))
    try:
        gains = tmp / "gains.json"
        subprocess.run(
            [sys.executable, "-m", "agriuav_jax.cli", "synthesize", "--out", gains],
            check=True,
            capture_output=True,
        )
        out = tmp / "mc"
        cmd = [
            "montecarlo",
            "--n",
            str(args.n),
            "--T",
            str(args.T),
            "--chunk",
            str(args.chunk),
            "--gains",
            str(gains),
            "--out",
            str(out),
        ]
        t0 = time.perf_counter()
        proc = subprocess.run(
            [sys.executable, "-m", "agriuav_jax.cli", *cmd], capture_output=True, text=True
        )
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            sys.exit(proc.stderr[-3000:])
        peak_gb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024 / 1e9
        run = json.loads((out / "run.json").read_text())
        csv_mb = (out / "profiles.csv").stat().st_size / 1e6
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    import jax

    steps = round(args.T / 0.001)
    per_device = run["vehicle_steps_per_s"] / run["devices"]
    host = run["vehicle_steps_per_s"]
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {os.cpu_count()} CPU cores "
        f"({platform.machine()}), {run['devices']} JAX devices, JAX {jax.__version__}, float32.",
        f"Command: `python benchmarks/montecarlo_scale.py --n {args.n} --T {args.T:g}` "
        f"(runs `agriuav {' '.join(cmd[:7])}` in a fresh process).",
        "",
        "| what | measured |",
        "|---|---|",
        f"| profiles × horizon | {args.n} × {args.T:g} s at 1 kHz "
        f"({args.n * steps:.3g} vehicle-steps) |",
        f"| wall time of the command (sampling, compile, rollouts, files, plots) | {wall:.0f} s |",
        f"| rollouts alone | {run['wall_s']:.0f} s, {host:.3g} vehicle-steps/s "
        f"({per_device:.3g} per device) |",
        f"| peak RSS of the command | {peak_gb:.2f} GB |",
        f"| profile sampling (NumPy) | {sample_s_per_profile * 1e6:.0f} µs a profile |",
        f"| profiles.csv | {csv_mb:.0f} MB |",
        "",
        "Projection from the per-device rate above (rollouts only; each host also samples "
        "all N profiles and process 0 assembles the results, the last two columns):",
        "",
        "| profiles (50 s) | 1 host of this kind | 8 hosts of this kind | sampling per host "
        "| profiles + records in memory per host |",
        "|---|---|---|---|---|",
    ]
    for n in (10**6, 10**7):
        t1 = n * steps / host
        t8 = t1 / 8
        # profiles (2 × 8 float64) + records (≈ 0.6 kB of Python dicts) + metrics columns
        mem = n * (2 * 8 * 8 + 600 + 45 * 8) / 1e9
        lines.append(
            f"| {n:.0e} | {t1 / 3600:.1f} h | {t8 / 3600:.2f} h | "
            f"{n * sample_s_per_profile:.0f} s | ≈ {mem:.1f} GB |"
        )
    lines += [
        "",
        "At 10⁷ profiles the per-host memory of the sampled profiles and their records "
        "(every host holds all N) exceeds this machine's share; sampling each chunk's "
        "profiles when it runs (profile i depends only on (seed, i)) would remove it.",
        "",
        "One GPU: not measured here (no accelerator was lent to this task); the time is "
        "N × 5·10⁴ / (its vehicle-steps/s), which `benchmarks/throughput.py` measures on it.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_doc:
        write_block(
            ROOT / "docs" / "performance.md",
            "montecarlo-scale",
            text,
            "## Monte-Carlo at scale (`benchmarks/montecarlo_scale.py`)",
        )


if __name__ == "__main__":
    main()
