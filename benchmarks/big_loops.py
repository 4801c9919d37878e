"""Certificates of the big loops (issue 32 §1–2): ``certify`` of the tuned px4 and indi
gains under ``field`` (106 and 126 states), with the common Lyapunov matrix, timed stage
by stage.

Each gains set in a fresh process, certified twice in it ("cold": its first call, JAX
compiles; "warm": the second), 9 masses over [1.0089, 3] kg by default. With
``--baseline-rev REV`` the same cases run in a temporary git worktree of REV, each killed
after ``--baseline-timeout`` seconds (the SDP-only code takes more than 20 minutes per
call on px4): its time is then reported as "> T s", and the numbers of the reports that
both finished are compared. Writes the ``big-loops`` block of ``docs/performance.md``::

    python benchmarks/big_loops.py [--masses 9] [--baseline-rev 0cd57fe --baseline-timeout 900]
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

from _docblock import bench_parser, publish
from analysis_speed import compare, run_script

ROOT = Path(__file__).resolve().parents[1]
CASES = ("px4_field", "indi_field")

_CERTIFY = r"""
import inspect, json, sys, time, warnings
warnings.filterwarnings("ignore")
import jax
jax.config.update("jax_enable_x64", True)
import agriuav_jax as ag
try:
    from agriuav_jax.analysis import certificate as c
    from agriuav_jax.gains import load_gains
except ImportError:  # a revision from before the tree was in folders (issue 48)
    from agriuav_jax.analysis import certify as c
    from agriuav_jax.gains_file import load_gains
gains_path, n, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
gains, cond = load_gains(gains_path), ag.load_conditions("field")
kw = dict(conditions=cond, n_masses=n, mass_range=(1.0089, 3.0))
res = []
for _ in range(2):
    t0 = time.perf_counter()
    stages = {"trims": 0.0, "margins": 0.0, "lyapunov": 0.0}
    last = [t0]
    def progress(label):
        now = time.perf_counter()
        key = "trims" if label.startswith("trim") else "margins"
        key = "lyapunov" if label.startswith("Lyapunov") else key
        stages[key] += now - last[0]
        last[0] = now
    if "progress" in inspect.signature(c.certify).parameters:
        kw["progress"] = progress
    rep = c.certify(gains, **kw)
    res.append({"s": time.perf_counter() - t0, **stages})
json.dump(rep, open(out, "w"))
print(json.dumps({"cold": res[0], "warm": res[1], "lyapunov": rep["lyapunov"],
                  "certified": rep["certified"]}))
"""


def _run(tree: Path, gains: Path, n: int, out: Path, timeout: float | None) -> dict | None:
    """One case in a fresh process of ``tree`` with its report; None when it ran past
    ``timeout`` [s]."""
    r = run_script(_CERTIFY, [str(gains), str(n), str(out)], tree, timeout)
    if r is not None:
        r["report"] = json.loads(out.read_text())
    return r


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--masses", type=int, default=9, help="grid points (9)")
    ap.add_argument("--baseline-rev", default=None, help="a revision to time side by side")
    ap.add_argument("--baseline-timeout", type=float, default=900.0, help="[s] per case (900)")
    args = ap.parse_args()
    rows, diffs = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = tmp / "base"
        if args.baseline_rev:
            subprocess.run(
                ["git", "worktree", "add", "--detach", str(base), args.baseline_rev],
                cwd=ROOT,
                check=True,
                capture_output=True,
            )
        try:
            for case in CASES:
                gains = ROOT / "tuning" / "results" / case / "gains.json"
                now = _run(ROOT, gains, args.masses, tmp / f"{case}-now.json", None)
                print(f"{case} now: {json.dumps({k: now[k] for k in ('cold', 'warm')})}")
                old = None
                if args.baseline_rev:
                    out = tmp / f"{case}-base.json"
                    old = _run(base, gains, args.masses, out, args.baseline_timeout)
                    if old is not None:
                        diffs[case] = compare(now["report"], old["report"])
                rows.append((case, now, old))
        finally:
            if args.baseline_rev:
                subprocess.run(
                    ["git", "worktree", "remove", "--force", str(base)],
                    cwd=ROOT,
                    capture_output=True,
                )
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {os.cpu_count()} CPU cores "
        f"({platform.machine()}), float64, `field`, {args.masses} masses over [1.0089, 3] kg, "
        "the common Lyapunov matrix asked for; each case in a fresh process, cold = its "
        "first call (JAX compiles), warm = the second.",
        "Command: `python benchmarks/big_loops.py --masses "
        f"{args.masses}"
        + (
            f" --baseline-rev {args.baseline_rev} --baseline-timeout {args.baseline_timeout:g}`"
            if args.baseline_rev
            else "`"
        ),
        "",
        "| gains | cold [s] | warm [s] | warm: trims, margins, Lyapunov [s] | Lyapunov | "
        "certified | baseline warm [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for case, now, old in rows:
        w, lyap = now["warm"], now["lyapunov"]
        window = "none" if lyap["window_s"] is None else f"{lyap['window_s']:g} s window"
        if not args.baseline_rev:
            b = "not run"
        elif old is None:
            b = f"> {args.baseline_timeout:g} (cold not finished)"
        else:
            b = f"{old['warm']['s']:.1f}"
        lines.append(
            f"| {case} | {now['cold']['s']:.1f} | {w['s']:.1f} | {w['trims']:.1f}, "
            f"{w['margins']:.1f}, {w['lyapunov']:.2f} | {lyap['status']}, {window} | "
            f"{now['certified']} | {b} |"
        )
    for case, d in diffs.items():
        lines.append("")
        lines.append(
            f"{case} against the baseline: largest relative difference {d['max_rel']:.1e}, "
            f"{len(d['beyond'])} fields beyond 1e-6, text fields that differ: "
            + ("; ".join(d["text"][:3]) or "none")
        )
    publish(
        args,
        lines,
        ROOT / "docs" / "performance.md",
        "big-loops",
        "## Certificates of the big loops (`benchmarks/big_loops.py`)",
    )


if __name__ == "__main__":
    main()
