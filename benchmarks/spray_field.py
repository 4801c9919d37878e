"""The field's results (issue 30 §7): the heavy sprayer on a ``--field`` (default 200 × 100
m) flown by each controller's seed for this airframe (``Controller.seed(lmi, uav)``;
``--tuned`` below adds the tuned sprayer sets), in calm air (``ideal``) and under
``field`` with a mean wind of ``--winds`` m/s across the rows (toward the west; the
preset's turbulence, sensors, rates and lag), the tank full, ``--turn`` at the row ends.

Columns: CV of the dose over the interior, under- and over-dosed shares (< 80 %, > 120 %
of the 20 L/ha target), the share of the liquid landing outside the field (drift), the
effective swath of the pattern [m] (S386.2), the sortie [s], the largest |e_z| on the rows
[m] and the cross-track RMSE there [m], and whether the rollout diverged. Writes the
``spray-field`` block of ``docs/spraying.md``, ``docs/results/spray_field.json`` and
``docs/figures/spray_field.png`` (the dose maps under the middle wind side by side, and the
CV against the wind). ``--shape notch`` flies a field that is not a rectangle instead: the
``--field`` less a 30 m wide notch cut 140 m in from its east side, so that the rows east
of it are split in two (block ``spray-field-notch``, ``spray_field_notch.json`` and
``.png``). ``--tuned`` flies the sprayer with its tank sloshing, each controller's seed and
its ``tuning/results/NAME_sprayer`` set where one exists (block ``spray-field-tuned``)::

    python benchmarks/spray_field.py
    python benchmarks/spray_field.py --shape notch --winds 3
    python benchmarks/spray_field.py --tuned --controllers paper-adaptive
"""

from __future__ import annotations

import math
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", False)  # as agriuav spray flies it

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docblock import bench_parser, publish  # noqa: E402

from agriuav_jax.field.conditions import IDEAL, load_conditions, with_mean_wind  # noqa: E402
from agriuav_jax.flight import get_controller  # noqa: E402
from agriuav_jax.gains.files import load_gains  # noqa: E402
from agriuav_jax.gains.synthesis import synthesize  # noqa: E402
from agriuav_jax.io import write_json  # noqa: E402
from agriuav_jax.mission import rectangle_field  # noqa: E402
from agriuav_jax.mission.spraying import FieldMission, fly_field  # noqa: E402
from agriuav_jax.model.vehicle import load_vehicle  # noqa: E402
from agriuav_jax.plots import dose_comparison_figure, save_figure  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SLOSH = ROOT / "tuning" / "vehicles" / "heavy-sprayer-slosh.toml"
CONTROLLERS = ["paper", "paper-adaptive", "se3", "lqr", "px4", "indi"]


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--field", default="200x100", help="W x L [m] (default 200x100)")
    ap.add_argument("--winds", type=float, nargs="+", default=[0.0, 3.0, 6.0])
    ap.add_argument("--controllers", nargs="+", default=CONTROLLERS)
    ap.add_argument("--turn", choices=["stop", "radius"], default="stop")
    ap.add_argument(
        "--shape",
        choices=["rectangle", "notch"],
        default="rectangle",
        help="the --field rectangle, or it less a notch from its east side (module doc)",
    )
    ap.add_argument(
        "--tuned",
        action="store_true",
        help="fly the sprayer with its tank sloshing (tuning/vehicles/heavy-sprayer-slosh.toml), "
        "each controller's seed and its tuning/results/NAME_sprayer set where one exists",
    )
    args = ap.parse_args()
    w, length = (float(x) for x in args.field.lower().split("x"))
    vehicle = load_vehicle(SLOSH if args.tuned else "heavy-sprayer")
    lmi, _ = synthesize(vehicle.params)
    polygon = rectangle_field(w, length) if args.shape == "rectangle" else notched(w, length)
    mission = FieldMission(polygon=polygon, turn=args.turn).check()
    suffix = ("" if args.shape == "rectangle" else f"_{args.shape}") + (
        "_tuned" if args.tuned else ""
    )
    field = load_conditions("field")
    cases = [("ideal", 0.0, IDEAL)] + [
        ("field", v, with_mean_wind(field, v, math.pi / 2)) for v in args.winds
    ]
    rows, results, maps = [], [], {}
    mid = args.winds[len(args.winds) // 2]
    sets = []
    for name in args.controllers:
        sets.append((name, get_controller(name).seed(lmi, vehicle.params)))
        tuned = ROOT / "tuning" / "results" / f"{name}_sprayer" / "gains.json"
        if args.tuned and tuned.exists():
            sets.append((f"{name} (tuned)", load_gains(tuned)))
    for name, gains in sets:
        for label, wind, cond in cases:
            t0 = time.perf_counter()
            r = fly_field(vehicle, gains, mission, conditions=cond, key=jax.random.key(0))
            m = {k: v for k, v in r.metrics.items() if not isinstance(v, dict)}
            wall = time.perf_counter() - t0
            results.append({"controller": name, "conditions": label, "wind_m_s": wind, **m})
            rows.append(
                f"| {name} | {label} | {wind:g} | {m['cv']:.1%} | {m['under']:.1%} | "
                f"{m['over']:.1%} | {m['drift_share']:.2%} | {m['effective_swath_m']:.2f} | "
                f"{m['time_s']:.0f} | {m['max_ez_rows_m']:.3f} | {m['cross_track_rmse_m']:.3f} "
                f"| {m['diverged']} |"
            )
            print(rows[-1], f"({wall:.1f} s)", flush=True)
            if label == "field" and wind == mid:
                maps[f"{name}: CV {m['cv']:.1%}"] = (
                    np.asarray(r.dose),
                    np.asarray(r.grid.centres()),
                )
    cv = {}
    for name, _ in sets:
        mine = [x for x in results if x["controller"] == name and x["conditions"] == "field"]
        cv[name] = ([x["wind_m_s"] for x in mine], [x["cv"] for x in mine])
    lines = [
        f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()} "
        f"({jax.devices()[0].platform}), `python benchmarks/spray_field.py` "
        f"(--field {args.field}, --shape {args.shape}, --turn {args.turn}): the heavy "
        f"sprayer{' with its tank sloshing (bare walls), --tuned' if args.tuned else ''}, each "
        f"controller's seed{' and its tuned sprayer set' if args.tuned else ''}, the tank full, "
        "20 L/ha over 9 m; `field` with the wind across the rows.",
        "",
        "| controller | conditions | wind [m/s] | CV | under | over | drift | eff. swath [m] "
        "| sortie [s] | max \\|e_z\\| rows [m] | cross-track RMSE [m] | diverged |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
    ]
    if not args.no_doc:
        write_json(ROOT / "docs" / "results" / f"spray_field{suffix}.json", {"rows": results})
        fig = dose_comparison_figure(maps, mission.polygon, mission.rate, cv)
        fig.suptitle(f"dose under field, {mid:g} m/s across the rows")
        save_figure(fig, ROOT / "docs" / "figures" / f"spray_field{suffix}.png")
    title = "## Every controller on the field (`benchmarks/spray_field.py`)"
    if args.shape != "rectangle":
        title = f"## Every controller on a field with a {args.shape}"
    if args.tuned:
        title = "## The tuned sprayer sets on the field, the tank sloshing"
    publish(args, lines, ROOT / "docs" / "spraying.md", "spray-field" + suffix.replace("_", "-"),
            title)  # fmt: skip


def notched(width: float, length: float) -> np.ndarray:
    """The ``width`` (east) × ``length`` (north) [m] field less a notch 30 m wide across the
    north and ``width - 60`` m deep from its east side, centred north-south: its corners
    (8, 2) [m] (north, west). The rows along north east of the notch's end are split in
    two."""
    a, b = length / 2 - 15.0, length / 2 + 15.0
    return np.array(
        [[0.0, 0.0], [length, 0.0], [length, -width], [b, -width], [b, -60.0], [a, -60.0],
         [a, -width], [0.0, -width]]
    )  # fmt: skip


if __name__ == "__main__":
    main()
