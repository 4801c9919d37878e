"""What the deposit costs (issue 30 §4): the heavy sprayer's sortie over a ``--field``
(default 200 × 100 m) at a 1 m grid, one rollout with and without the deposit, forward and
with the gradient, in one process, interleaved over ``--rounds`` (best kept).

- ``track``: the rollout and its z-RMSE [m];
- ``dose``: the rollout, its liquid laid on the grid (``spraying.lay``) and the dose's CV
  over the field's interior;
- each forward (``jit``) and as a value and gradient in a scale on the position gains
  ``K_pid`` (``jit(value_and_grad)``).

Target: the deposit adds at most 25 % to a rollout's time, forward and with the gradient.
Writes the ``deposit`` block of ``docs/performance.md``::

    python benchmarks/deposit.py --field 200x100 --rounds 3
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docblock import bench_parser, publish  # noqa: E402

import agriuav_jax as ag  # noqa: E402
from agriuav_jax.field.conditions import IDEAL  # noqa: E402
from agriuav_jax.flight import get_controller  # noqa: E402
from agriuav_jax.gains.synthesis import synthesize  # noqa: E402
from agriuav_jax.mission import Pattern, dose_metrics, rectangle_field  # noqa: E402
from agriuav_jax.mission.spraying import FieldMission, lay, prepare  # noqa: E402
from agriuav_jax.model.vehicle import load_vehicle  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--field", default="200x100", help="W x L [m] (default 200x100)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (best)")
    args = ap.parse_args()
    w, length = (float(x) for x in args.field.lower().split("x"))
    vehicle = load_vehicle("heavy-sprayer")
    lmi, _ = synthesize(vehicle.params)
    gains = get_controller("paper-adaptive").seed(lmi, vehicle.params)
    mission = FieldMission(polygon=rectangle_field(w, length))
    pattern = Pattern()
    s = prepare(vehicle, mission, IDEAL, pattern, 1.0, 1e-3, 100)
    plan, grid = s.plan, s.grid

    def rollout(scale):
        g = type(gains)(K_pid=gains.K_pid * scale, K_ts=gains.K_ts, estimator=gains.estimator)
        return ag.simulate(vehicle.params, g, plan.sortie.profile, plan.ref, config=s.config)

    def track(scale):
        return rollout(scale).metrics.rmse[2]

    def dose(scale):
        d, _, _ = lay(rollout(scale), grid, pattern, s.wind)
        return dose_metrics(d, s.interior, s.field, mission.rate)["cv"]

    cases = {
        "track, forward": jax.jit(track),
        "track + deposit, forward": jax.jit(dose),
        "track, value and gradient": jax.jit(jax.value_and_grad(track)),
        "track + deposit, value and gradient": jax.jit(jax.value_and_grad(dose)),
    }
    one = jnp.asarray(1.0, jnp.result_type(float))
    first = {}
    for name, f in cases.items():
        t0 = time.perf_counter()
        jax.block_until_ready(f(one))
        first[name] = time.perf_counter() - t0
    best = {name: float("inf") for name in cases}
    values = {}
    for _ in range(args.rounds):
        for name, f in cases.items():
            t0 = time.perf_counter()
            values[name] = jax.block_until_ready(f(one))
            best[name] = min(best[name], time.perf_counter() - t0)
    ny, nx = grid.shape
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {os.cpu_count()} CPU cores "
        f"({platform.machine()}), JAX {jax.__version__}, {jnp.result_type(float)}; the heavy "
        f"sprayer's sortie over {args.field} m ({plan.sortie.end:.0f} s, "
        f"{round(s['config'].T / 1e-3)} steps of 1 ms), {len(plan.rows)} rows, a {ny} × {nx} "
        f"grid of 1 m cells, releases every 0.1 s; best of {args.rounds} interleaved rounds.",
        f"Command: `python benchmarks/deposit.py --field {args.field} --rounds {args.rounds}`",
        "",
        "| case | first call [s] | run [s] | deposit's share |",
        "|---|---|---|---|",
    ]
    for name in cases:
        share = "–"
        if "deposit" in name:
            base = name.replace(" + deposit", "")
            share = f"{best[name] / best[base] - 1.0:+.1%}"
        lines.append(f"| {name} | {first[name]:.1f} | {best[name]:.2f} | {share} |")
    cv, dcv = values["track + deposit, value and gradient"]
    lines += [
        "",
        f"The CV {float(cv):.4f}, its derivative in the K_pid scale {float(dcv):.4g}.",
        "",
    ]
    publish(
        args,
        lines,
        ROOT / "docs" / "performance.md",
        "deposit",
        "## The deposit (`benchmarks/deposit.py`)",
    )


if __name__ == "__main__":
    main()
