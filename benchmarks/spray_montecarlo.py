"""The spraying Monte-Carlo (issue 30 §5): ``agriuav spray --field 200x100 --vehicle
heavy-sprayer --conditions field --n N --seed S`` with ``paper-adaptive``'s seed (or
``--gains``), each sortie under its own mean wind (0 to ``--wind-max`` m/s, any heading),
its Dryden turbulence and its tank fill at take-off (``--fill-min`` to full).

Prints and writes the ``spray-montecarlo`` block of ``docs/spraying.md`` (the statistics of
the CV, the under- and over-dosed shares, the drift, the tracking on the rows and the
sortie, and the rate of sorties per second) and ``docs/results/spray_montecarlo.json`` (the
summary and every draw's row, which notebook 10 plots); with ``--fill-min`` below 1 (tanks
that may run dry) the ``spray-montecarlo-fill`` block and ``spray_montecarlo_fill.json``::

    python benchmarks/spray_montecarlo.py --n 16
    python benchmarks/spray_montecarlo.py --n 16 --fill-min 0.5
"""

from __future__ import annotations

import csv
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docblock import bench_parser, publish  # noqa: E402

from agriuav_jax.cli import main as agriuav  # noqa: E402
from agriuav_jax.io import write_json  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: (metric, label, format of one value)
ROWS = (
    ("cv", "CV", "{:.1%}"),
    ("under", "under-dosed", "{:.1%}"),
    ("over", "over-dosed", "{:.1%}"),
    ("drift_share", "drift", "{:.2%}"),
    ("max_ez_rows_m", "max abs e_z on the rows [m]", "{:.3f}"),
    ("cross_track_rmse_m", "cross-track RMSE [m]", "{:.3f}"),
    ("time_s", "sortie [s]", "{:.0f}"),
    ("liquid_l", "liquid [L]", "{:.2f}"),
    ("remaining_area_m2", "area left unsprayed [m²]", "{:.0f}"),
)


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--field", default="200x100")
    ap.add_argument("--wind-max", type=float, default=6.0)
    ap.add_argument("--fill-min", type=float, default=1.0)
    ap.add_argument("--chunk", type=int, default=8)
    ap.add_argument("--gains", default=None, help="a gains file (default paper-adaptive's seed)")
    args = ap.parse_args()
    cmd = [
        "spray", "--field", args.field, "--vehicle", "heavy-sprayer", "--conditions", "field",
        "--n", str(args.n), "--seed", str(args.seed), "--wind-max", str(args.wind_max),
        "--fill-min", str(args.fill_min), "--chunk", str(args.chunk),
    ]  # fmt: skip
    if args.gains:
        cmd += ["--gains", args.gains, "--any-vehicle"]
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "mc"
        t0 = time.perf_counter()
        if agriuav([*cmd, "--out", str(out)]) != 0:
            raise SystemExit("agriuav spray --n failed")
        wall = time.perf_counter() - t0
        summary = json.loads((out / "summary.json").read_text())
        run = json.loads((out / "run.json").read_text())
        with open(out / "draws.csv", newline="") as f:
            table = list(csv.DictReader(f))
    draws = {k: [float(r[k]) for r in table] for k in table[0] if k != "diverged"}
    draws["diverged"] = [r["diverged"] == "true" for r in table]
    stats = summary["metrics"]
    lines = [
        f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()} "
        f"({jax.devices()[0].platform}), JAX {jax.__version__}, `agriuav {' '.join(cmd)}` "
        f"({'the gains of ' + args.gains if args.gains else 'paper-adaptive seed'}): "
        f"{args.n} sorties of {summary['metrics']['time_s']['max']:.0f} s at most, "
        f"{wall:.0f} s with compilation ({run['draws_per_s']:.3f} sorties/s on "
        f"{run['devices']} device(s)); diverged {summary['diverged']['count']}.",
        "",
        "| metric | mean | std | p5 | median | p95 | min | max |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, label, fmt in ROWS:
        s = stats[key]
        cells = " | ".join(
            fmt.format(s[q]) for q in ("mean", "std", "p5", "median", "p95", "min", "max")
        )
        lines.append(f"| {label} | {cells} |")
    name = "spray-montecarlo" if args.fill_min == 1.0 else "spray-montecarlo-fill"
    publish(args, lines, ROOT / "docs" / "spraying.md", name)
    if not args.no_doc:
        write_json(
            ROOT / "docs" / "results" / f"{name.replace('-', '_')}.json",
            {"command": "agriuav " + " ".join(cmd), "summary": summary, "draws": draws},
        )


if __name__ == "__main__":
    main()
