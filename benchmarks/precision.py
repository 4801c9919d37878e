"""Float32 against float64: the paper's four scenarios and a Monte-Carlo batch.

Usage::

    python benchmarks/precision.py [--n 512] [--no-doc]

Runs the four paper scenarios (T = 50 s, RK4, 1 kHz) and ``--n`` mixed mass profiles in
float32 (the default, with the vectorised polynomial arctangent) and in float64 (exact
functions), and reports the largest differences of the metrics. Writes the block into
``docs/performance.md`` between markers.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import numpy as np

import agriuav_jax as ag
from agriuav_jax.ensemble import montecarlo as mc
from agriuav_jax.mission.paper import run_scenarios

sys.path.insert(0, str(Path(__file__).parent))
from _docblock import bench_parser, write_block  # noqa: E402


def roll_err(m: dict) -> float:
    return m["attitude_error_after_settle_deg"]["roll"]


def runs(x64: bool, n: int):
    with jax.enable_x64(x64):
        gains, _ = ag.synthesize()
        cfg = ag.SimConfig(T=50.0, save_every=100)
        paper = {
            k: ag.metrics_to_dict(v.metrics) for k, v in run_scenarios(gains, config=cfg).items()
        }
        prof, _ = mc.sample_profiles("mixed", n, 0, T=50.0)
        res = mc.run(gains, prof, ag.Helix(), config=cfg, mesh=mc.make_mesh(jax.devices()[:1]))
        return paper, mc.flat_metrics(res.metrics)


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--n", type=int, default=512)
    ap.add_argument(
        "--doc", type=Path, default=Path(__file__).parents[1] / "docs" / "performance.md"
    )
    args = ap.parse_args()
    p32, m32 = runs(False, args.n)
    p64, m64 = runs(True, args.n)
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')}, JAX {jax.__version__}. "
        f"Command: `python benchmarks/precision.py --n {args.n}`",
        "",
        "| scenario | RMSE z f32 [m] | RMSE z f64 [m] | abs. diff RMSE xyz [m] "
        "| abs. diff final e_z [m] | abs. diff max roll err [deg] |",
        "|---|---|---|---|---|---|",
    ]
    for k in p32:
        a, b = p32[k], p64[k]
        lines.append(
            f"| {k} | {a['rmse']['z']:.6f} | {b['rmse']['z']:.6f} | "
            f"{abs(a['rmse']['xyz'] - b['rmse']['xyz']):.2e} | "
            f"{abs(a['final_error']['z'] - b['final_error']['z']):.2e} | "
            f"{abs(roll_err(a) - roll_err(b)):.2e} |"
        )
    rel = np.abs(m32["rmse_xyz"] - m64["rmse_xyz"]) / m64["rmse_xyz"]
    div = int(np.sum(m32["diverged"] != m64["diverged"]))
    lines += [
        "",
        f"Over {args.n} mixed profiles (50 s): xyz-RMSE relative difference f32 vs f64 median "
        f"{np.median(rel):.1e}, max {rel.max():.1e}; diverged flags that differ: {div}.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_doc:
        write_block(
            args.doc, "precision", text, "## Float32 against float64 (`benchmarks/precision.py`)"
        )
        print(f"wrote {args.doc}")


if __name__ == "__main__":
    main()
