"""Throughput of the step as a pipeline of stages (issue 28 §1) against the one-function
step before it: ideal and field, each in a fresh process, the current tree and
``--baseline-rev`` (a temporary git worktree) interleaved so that the machine's noise hits
them alike. Writes the ``pipeline-throughput`` block of ``docs/performance.md``::

    python benchmarks/pipeline_throughput.py --baseline-rev c43c66a --batch 1024 --T 10
"""

from __future__ import annotations

import os
import platform
import subprocess
import tempfile
import time
from pathlib import Path

from _docblock import bench_parser, publish
from field_throughput import measure

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--baseline-rev", required=True, help="git revision of the step before")
    ap.add_argument("--batch", type=int, default=1024, help="rollouts per call (default 1024)")
    ap.add_argument("--T", type=float, default=10.0, help="horizon [s] (default 10)")
    ap.add_argument("--repeat", type=int, default=3, help="timed runs per process (best)")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds (best)")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="agriuav-before-")) / "wt"
    subprocess.run(
        ["git", "worktree", "add", "--detach", "-q", str(tmp), args.baseline_rev],
        cwd=ROOT,
        check=True,
    )
    trees = {"before": tmp, "pipeline": ROOT}
    best: dict[tuple[str, str], dict] = {}
    try:
        for _ in range(args.rounds):
            for plant in ("ideal", "field"):
                for tree, path in trees.items():
                    r = measure(plant, args.batch, args.T, args.repeat, path)
                    print(tree, plant, f"{r['rate']:.4g} vehicle-steps/s", flush=True)
                    if (tree, plant) not in best or r["rate"] > best[tree, plant]["rate"]:
                        best[tree, plant] = r
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(tmp)], cwd=ROOT)
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {os.cpu_count()} CPU cores "
        f"({platform.machine()}), JAX {best['pipeline', 'ideal']['jax']}, float32, batch "
        f"{args.batch}, T = {args.T:g} s; best of {args.rounds} interleaved rounds × "
        f"{args.repeat} runs, each case in a fresh process.",
        f"Command: `python benchmarks/pipeline_throughput.py --baseline-rev {args.baseline_rev} "
        f"--batch {args.batch} --T {args.T:g}`",
        "",
        "| plant | before: vehicle-steps/s | pipeline: vehicle-steps/s | pipeline / before "
        "| first call before / pipeline [s] |",
        "|---|---|---|---|---|",
    ]
    for plant in ("ideal", "field"):
        b, p = best["before", plant], best["pipeline", plant]
        lines.append(
            f"| {plant} | {b['rate']:.4g} | {p['rate']:.4g} | {p['rate'] / b['rate']:.3f} | "
            f"{b['first_s']:.1f} / {p['first_s']:.1f} |"
        )
    lines.append("")
    publish(
        args,
        lines,
        ROOT / "docs" / "performance.md",
        "pipeline-throughput",
        "## The step as a pipeline (`benchmarks/pipeline_throughput.py`)",
    )


if __name__ == "__main__":
    main()
