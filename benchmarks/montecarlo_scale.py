"""Monte-Carlo at scale: ``agriuav montecarlo --n N --T T`` end to end for several N, wall
time and peak memory of each, and what 10^6 and 10^7 profiles of 50 s would take from the
measured per-device rate.

Each N runs the CLI in a fresh process (as a user would) that reports its own peak RSS
(``getrusage`` at exit), reads its ``run.json``, times the profile sampling on its own,
and rewrites the ``montecarlo-scale`` block of ``docs/performance.md``. Memory must not
grow with N (issue 19 §3: the profiles drawn per chunk, the statistics streamed)::

    python benchmarks/montecarlo_scale.py --n 100000 1000000 --T 10
"""

from __future__ import annotations

import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _docblock import bench_parser, publish

ROOT = Path(__file__).resolve().parents[1]

_CHILD = r"""
import json, resource, sys
from agriuav_jax.cli import main
rc = main(sys.argv[1:])
print(json.dumps({"rc": rc, "maxrss_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def _measure(n: int, T: float, chunk: int, gains: Path, tmp: Path) -> dict:
    out = tmp / f"mc{n}"
    cmd = ["montecarlo", "--n", str(n), "--T", str(T), "--chunk", str(chunk)]
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, *cmd, "--gains", str(gains), "--out", str(out)],
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(proc.stderr[-3000:])
    child = json.loads(proc.stdout.strip().splitlines()[-1])
    run = json.loads((out / "run.json").read_text())
    res = {
        "n": n,
        "cmd": cmd,
        "wall_s": wall,
        "peak_gb": child["maxrss_kb"] * 1024 / 1e9,
        "run": run,
        "csv_mb": (out / "profiles.csv").stat().st_size / 1e6,
    }
    shutil.rmtree(out, ignore_errors=True)
    return res


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--n", type=int, nargs="+", default=[100_000, 1_000_000], help="profile counts")
    ap.add_argument("--T", type=float, default=10.0, help="horizon [s] (default 10)")
    ap.add_argument("--chunk", type=int, default=1024, help="rollouts per chunk (default 1024)")
    args = ap.parse_args()

    from agriuav_jax.ensemble import montecarlo as mc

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
        results = []
        for n in args.n:
            results.append(_measure(n, args.T, args.chunk, gains, tmp))
            r = results[-1]
            print(f"N = {n}: {r['wall_s']:.0f} s, peak RSS {r['peak_gb']:.3f} GB", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    import jax

    steps = round(args.T / 0.001)
    last = results[-1]["run"]
    host = last["vehicle_steps_per_s"]
    first = results[0]
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {os.cpu_count()} CPU cores "
        f"({platform.machine()}), {last['devices']} JAX devices, JAX {jax.__version__}, float32.",
        f"Command: `python benchmarks/montecarlo_scale.py --n {' '.join(map(str, args.n))} "
        f"--T {args.T:g}` (each N runs `agriuav montecarlo --n N --T {args.T:g} --chunk "
        f"{args.chunk}` in a fresh process).",
        "",
        "| profiles × horizon | vehicle-steps | wall time of the command [s] | rollouts alone "
        "[s] | vehicle-steps/s | peak RSS [GB] | vs the smallest N | profiles.csv [MB] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['n']} × {args.T:g} s | {r['n'] * steps:.3g} | {r['wall_s']:.0f} | "
            f"{r['run']['wall_s']:.0f} | {r['run']['vehicle_steps_per_s']:.3g} | "
            f"{r['peak_gb']:.3f} | {r['peak_gb'] / first['peak_gb'] - 1:+.1%} | "
            f"{r['csv_mb']:.0f} |"
        )
    lines += [
        "",
        f"Profile sampling (NumPy, one process): {sample_s_per_profile * 1e6:.0f} µs a "
        "profile; a run draws each chunk's profiles when it runs and their records once "
        "more for the statistics and once for profiles.csv.",
        "",
        "Projection from the per-device rate above (rollouts only):",
        "",
        "| profiles (50 s) | 1 host of this kind | 8 hosts of this kind | sampling per host "
        "(every host draws each chunk whole; process 0 twice more) |",
        "|---|---|---|---|",
    ]
    for n in (10**6, 10**7):
        t1 = n * 50_000 / host
        lines.append(
            f"| {n:.0e} | {t1 / 3600:.1f} h | {t1 / 8 / 3600:.2f} h | "
            f"{n * sample_s_per_profile:.0f} s ({3 * n * sample_s_per_profile:.0f} s) |"
        )
    lines += [
        "",
        "Memory that grows with N: a few (N,) columns of 8 bytes while the statistics are "
        "taken, one time sample of the z error (N values) and N bytes of family codes "
        "(10⁷ profiles: ≈ 0.4 GB); the profiles, their records and the per-rollout metrics "
        "are held a chunk at a time.",
        "",
        "One GPU: not measured here (no accelerator was lent to this task); the time is "
        "N × T/dt / (its vehicle-steps/s), which `benchmarks/throughput.py` measures on it.",
        "",
    ]
    publish(
        args,
        lines,
        ROOT / "docs" / "performance.md",
        "montecarlo-scale",
        "## Monte-Carlo at scale (`benchmarks/montecarlo_scale.py`)",
    )


if __name__ == "__main__":
    main()
