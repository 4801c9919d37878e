"""Sum the per-test JAX times of a test run made with ``AGRIUAV_COMPILE_REPORT=DIR``
(``tests/conftest.py``): per test and per file, the wall time and what of it JAX spent
tracing, lowering and compiling (XLA, outside the notebooks' kernels), and per jitted
function how often and how long XLA compiled it.

    AGRIUAV_COMPILE_REPORT=out/compile make test
    python tests/compile_report.py out/compile [--top 25]
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

KEYS = ("wall_s", "trace_s", "lower_s", "compile_s", "programs")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("dir", type=Path, help="the AGRIUAV_COMPILE_REPORT directory")
    ap.add_argument("--top", type=int, default=25, help="rows of each table (25)")
    args = ap.parse_args()
    tests: dict[str, dict] = {}
    for f in sorted(args.dir.glob("*.json")):
        tests.update(json.loads(f.read_text()))
    files: dict[str, dict] = defaultdict(lambda: dict.fromkeys(KEYS, 0.0))
    for node, row in tests.items():
        for k in KEYS:
            files[node.split("::")[0]][k] += row.get(k, 0.0)
    total = {k: sum(r.get(k, 0.0) for r in tests.values()) for k in KEYS}
    print(
        f"{len(tests)} tests: wall {total['wall_s']:.0f} s, of it JAX tracing "
        f"{total['trace_s']:.0f} s, lowering {total['lower_s']:.0f} s, XLA compiling "
        f"{total['compile_s']:.0f} s ({total['programs']:.0f} programs)\n"
    )
    for title, rows in (("file", files), ("test", tests)):
        print(f"| {title} | wall [s] | trace [s] | lower [s] | compile [s] | programs |")
        print("|---|---|---|---|---|---|")
        top = sorted(rows.items(), key=lambda kv: -kv[1].get("wall_s", 0.0))[: args.top]
        for name, r in top:
            print(
                f"| {name} | {r.get('wall_s', 0):.1f} | {r.get('trace_s', 0):.1f} | "
                f"{r.get('lower_s', 0):.1f} | {r.get('compile_s', 0):.1f} | "
                f"{r.get('programs', 0):.0f} |"
            )
        print()
    functions: dict[str, list] = defaultdict(lambda: [0, 0.0, set()])
    for node, row in tests.items():
        for fun, (n, secs) in row.get("functions", {}).items():
            functions[fun][0] += n
            functions[fun][1] += secs
            functions[fun][2].add(node.split("::")[0])
    if functions:
        print("| jitted function | compilations | compile [s] | files |")
        print("|---|---|---|---|")
        top = sorted(functions.items(), key=lambda kv: -kv[1][1])[: args.top]
        for fun, (n, secs, where) in top:
            print(f"| {fun} | {n} | {secs:.1f} | {len(where)} |")


if __name__ == "__main__":
    main()
