"""Tuning for the deposit, judged (issue 30 §6): ``paper-adaptive``'s LMI seed, its
z-RMSE-tuned set (``tuning/results/paper-adaptive_sprayer``, ``tuning/sprayer_slosh.toml``)
and its deposit-tuned set (``tuning/results/paper-adaptive_sprayer_deposit``,
``tuning/sprayer_deposit.toml``, seeded by the z-RMSE set) on the same held-out sorties of
the recipe's field, on the heavy sprayer with its tank sloshing under ``field``: each
sortie in its own mean wind (0 to 6 m/s, any heading) and tank fill (0.5 to 1), drawn
from a seed no tuning run saw (``--seed``, default 30000).

Prints and writes the ``deposit-tuning`` block of ``docs/spraying.md`` (per gains set: the
deposit loss, the CV's mean and p95, the under- and over-dosed shares, the drift, the
largest |e_z| on the rows, the cross-track and the height RMSE) and
``docs/results/deposit_tuning.json``::

    python benchmarks/deposit_tuning.py --n 32
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docblock import bench_parser, publish  # noqa: E402

from agriuav_jax.field.conditions import conditions_from_dict  # noqa: E402
from agriuav_jax.flight import get_controller  # noqa: E402
from agriuav_jax.gains.files import load_gains  # noqa: E402
from agriuav_jax.gains.synthesis import synthesize  # noqa: E402
from agriuav_jax.io import write_json  # noqa: E402
from agriuav_jax.model.vehicle import load_vehicle  # noqa: E402
from agriuav_jax.tuning import GainParametrization  # noqa: E402
from agriuav_jax.tuning.deposit_task import DepositConfig, DepositTask  # noqa: E402
from agriuav_jax.tuning.recipe import load_recipe  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "tuning" / "sprayer_deposit.toml"
VEHICLE = ROOT / "tuning" / "vehicles" / "heavy-sprayer-slosh.toml"
SETS = (
    ("LMI seed", None),
    ("z-RMSE-tuned", ROOT / "tuning" / "results" / "paper-adaptive_sprayer" / "gains.json"),
    (
        "deposit-tuned",
        ROOT / "tuning" / "results" / "paper-adaptive_sprayer_deposit" / "gains.json",
    ),
)
#: (key of DepositTask.evaluate, column, format)
COLUMNS = (
    ("loss_mean", "loss", "{:.4f}"),
    ("cv_mean", "CV mean", "{:.2%}"),
    ("cv_p95", "CV p95", "{:.2%}"),
    ("under_mean", "under-dosed", "{:.2%}"),
    ("over_mean", "over-dosed", "{:.2%}"),
    ("drift_share_mean", "drift", "{:.2%}"),
    ("max_ez_rows_m_mean", "max abs e_z on the rows [m]", "{:.4f}"),
    ("cross_track_rmse_m_mean", "cross-track RMSE [m]", "{:.4f}"),
    ("rmse_z_mean", "z-RMSE [m]", "{:.4f}"),
    ("diverged_rate", "diverged", "{:.0%}"),
)


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--n", type=int, default=32, help="held-out sorties (default 32)")
    ap.add_argument("--seed", type=int, default=30_000, help="their seed (default 30000)")
    args = ap.parse_args()
    vehicle = load_vehicle(VEHICLE)
    recipe = load_recipe(RECIPE, m_hat=float(vehicle.params.m_hat))
    conditions = conditions_from_dict(recipe["conditions"])
    lmi = get_controller("paper-adaptive").seed(synthesize(vehicle.params)[0], vehicle.params)
    param = GainParametrization.for_seed(lmi, "log", False, 1.0, False, False)
    task = DepositTask(
        DepositConfig.from_recipe(recipe), vehicle, lmi, param, conditions, batch=1, seed=0,
        heldout_n=1, heldout_seed=0, dt=recipe["sim"]["dt"],
    )  # fmt: skip
    rows, t0 = {}, time.perf_counter()
    for name, path in SETS:
        if path is not None and not path.exists():
            print(f"skipped {name}: no {path.relative_to(ROOT)}")
            continue
        gains = lmi if path is None else load_gains(path)
        rows[name] = task.evaluate(gains, args.seed, args.n)
        print(name, {k: round(v, 5) for k, v in rows[name].items() if isinstance(v, float)})
    wall = time.perf_counter() - t0
    d = recipe["deposit"]
    lines = [
        f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()} "
        f"({jax.devices()[0].platform}), JAX {jax.__version__}, `python benchmarks/"
        f"deposit_tuning.py --n {args.n} --seed {args.seed}` ({wall:.0f} s): {args.n} "
        f"held-out sorties of the {d['width']:g} × {d['length']:g} m field of "
        f"`tuning/sprayer_deposit.toml` on `{VEHICLE.relative_to(ROOT)}` under `field`, "
        f"winds 0–{d['wind_max']:g} m/s, fills {d['fill_min']:g}–1; loss = "
        f"{d['cv_weight']:g} · CV + {d['under_weight']:g} · under-dosed (smoothed).",
        "",
        "| gains | " + " | ".join(c for _, c, _ in COLUMNS) + " |",
        "|---|" + "---|" * len(COLUMNS),
    ]
    for name, r in rows.items():
        lines.append(f"| {name} | " + " | ".join(f.format(r[k]) for k, _, f in COLUMNS) + " |")
    publish(args, lines, ROOT / "docs" / "spraying.md", "deposit-tuning")
    if not args.no_doc:
        write_json(
            ROOT / "docs" / "results" / "deposit_tuning.json",
            {"n": args.n, "seed": args.seed, "sets": rows},
        )


if __name__ == "__main__":
    main()
