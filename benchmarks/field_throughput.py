"""Throughput under field conditions, side by side with the ideal plant and with the code
before the field stages existed (issue 8 §11).

Each measurement runs in a fresh process (``mc.run`` at one batch, warm-up then the best
of ``--repeat`` timed runs, every CPU core a JAX device); the three cases are interleaved
so that the machine's noise hits them alike. ``--baseline-rev`` checks out that revision in
a temporary git worktree for the "before" case; ``--field-rev`` adds the ideal and field
cases of another revision (a change to the field step measured beside the code it
changes). Writes the ``field-throughput`` block of ``docs/performance.md``::

    python benchmarks/field_throughput.py --batch 4096 --T 20 --baseline-rev 06d1488 \
        --field-rev 9d144ad
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _docblock import bench_parser, publish

ROOT = Path(__file__).resolve().parents[1]

_MEASURE = r"""
import json, os, sys, time
os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count()}")
import jax, numpy as np
import agriuav_jax as ag
try:
    from agriuav_jax.ensemble import montecarlo as mc
except ImportError:  # a revision from before the tree was in folders (issue 48)
    from agriuav_jax import montecarlo as mc
batch, T, repeat, name = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
gains, _ = ag.synthesize()
prof, _ = mc.sample_profiles("mixed", batch, 0, T=T)
cfg = ag.SimConfig(T=T, save_every=100)
kw = {}
if name.startswith("{"):  # a conditions table (benchmarks/field_profile.py)
    from agriuav_jax.field.conditions import conditions_from_dict
    kw["conditions"] = conditions_from_dict(json.loads(name))
elif name != "before":
    from agriuav_jax.field.conditions import load_conditions
    kw["conditions"] = load_conditions(name)
t0 = time.perf_counter()
mc.run(gains, prof, ag.Helix(), config=cfg, chunk=batch, **kw)
compile_s = time.perf_counter() - t0
best = float("inf")
for _ in range(repeat):
    t0 = time.perf_counter()
    res = mc.run(gains, prof, ag.Helix(), config=cfg, chunk=batch, **kw)
    best = min(best, time.perf_counter() - t0)
print(json.dumps({"run_s": best, "first_s": compile_s, "devices": len(jax.devices()),
                  "diverged": int(np.sum(res.metrics.diverged)), "jax": jax.__version__,
                  "rate": batch * round(T / 1e-3) / best}))
"""


def measure(name: str, batch: int, T: float, repeat: int, path: Path) -> dict:
    """One case in a fresh process at ``path``: ``name`` "before" (that revision's ideal
    plant), a conditions preset, or a conditions table as JSON. **Returns:** its timing."""
    env = {**os.environ, "PYTHONPATH": str(path)}
    out = subprocess.run(
        [sys.executable, "-c", _MEASURE, str(batch), str(T), str(repeat), name],
        env=env,
        cwd=path,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--batch", type=int, default=4096, help="rollouts per call (default 4096)")
    ap.add_argument("--T", type=float, default=20.0, help="horizon [s] (default 20)")
    ap.add_argument("--repeat", type=int, default=2, help="timed runs per process (best)")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds (best)")
    ap.add_argument(
        "--baseline-rev", default=None, help="git revision before the field stages (the 'before')"
    )
    ap.add_argument(
        "--field-rev",
        default=None,
        help="git revision whose ideal and field cases run beside today's (a field-step change)",
    )
    args = ap.parse_args()

    # case -> (conditions name, code path)
    cases: dict[str, tuple[str, Path]] = {"ideal": ("ideal", ROOT), "field": ("field", ROOT)}
    trees: list[Path] = []

    def worktree(rev: str) -> Path:
        tree = Path(tempfile.mkdtemp(prefix="agriuav-before-")) / "wt"
        subprocess.run(
            ["git", "worktree", "add", "--detach", "-q", str(tree), rev], cwd=ROOT, check=True
        )
        trees.append(tree)
        return tree

    best: dict[str, dict] = {}
    try:
        if args.baseline_rev:
            cases = {"before": ("before", worktree(args.baseline_rev)), **cases}
        if args.field_rev:
            old = worktree(args.field_rev)
            cases.update({"ideal-rev": ("ideal", old), "field-rev": ("field", old)})
        for _ in range(args.rounds):
            for case, (name, path) in cases.items():
                r = measure(name, args.batch, args.T, args.repeat, path)
                print(case, f"{r['rate']:.3g} vehicle-steps/s", flush=True)
                if case not in best or r["rate"] > best[case]["rate"]:
                    best[case] = r
    finally:
        for tree in trees:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT)

    ref = best.get("before")
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {os.cpu_count()} CPU cores "
        f"({platform.machine()}), {best['ideal']['devices']} JAX devices, JAX "
        f"{best['ideal']['jax']}, float32; best of {args.rounds} interleaved rounds × "
        f"{args.repeat} runs, each case in a fresh process.",
        f"Command: `python benchmarks/field_throughput.py --batch {args.batch} --T {args.T:g} "
        f"--rounds {args.rounds} --repeat {args.repeat}"
        + (f" --baseline-rev {args.baseline_rev}" if args.baseline_rev else "")
        + (f" --field-rev {args.field_rev}" if args.field_rev else "")
        + "`",
        "",
        "| case | batch | first call [s] | run [s] | vehicle-steps/s | vs before | "
        "/ ideal of its code | diverged |",
        "|---|---|---|---|---|---|---|---|",
    ]
    labels = {
        "before": f"ideal, code before the field stages ({args.baseline_rev})",
        "ideal": "ideal (default)",
        "field": "field preset",
        "ideal-rev": f"ideal, code at {args.field_rev}",
        "field-rev": f"field preset, code at {args.field_rev}",
    }
    for case, r in best.items():
        vs = f"{r['rate'] / ref['rate']:.3f}" if ref else "–"
        own = best.get("ideal-rev" if case.endswith("-rev") else "ideal")
        of_ideal = f"{r['rate'] / own['rate']:.3f}" if own and case != "before" else "–"
        lines.append(
            f"| {labels[case]} | {args.batch} | {r['first_s']:.1f} | {r['run_s']:.2f} | "
            f"{r['rate']:.3g} | {vs} | {of_ideal} | {r['diverged']} |"
        )
    lines.append("")
    publish(
        args,
        lines,
        ROOT / "docs" / "performance.md",
        "field-throughput",
        "## Field conditions (`benchmarks/field_throughput.py`)",
    )


if __name__ == "__main__":
    main()
