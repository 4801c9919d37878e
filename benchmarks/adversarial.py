"""Adversarially tuned gains against gains tuned on the mean alone (issue 10 §4).

Both come from a min–max recipe, ``tuning/NAME.toml`` (``adversarial``: ideal plant;
``adversarial_field``: field conditions, the adversary searching the mean wind too):
``agriuav tune --config tuning/NAME.toml --out tuning/results/NAME`` and the same with
``--no-adversary --out tuning/results/NAME_mean_only``. Each gain set (and the LMI seed,
unless ``--skip-seed``) gets a **fresh** falsification (``agriuav_jax.analysis.falsifier.falsify``,
seeds other than the adversary's, the recipe's horizon and conditions) on each family, and
its held-out mean z-RMSE comes from the run's ``report.json`` (the recipe's ``[evaluate]``
rollouts). Prints the table and rewrites the ``NAME`` block of ``docs/falsification.md``::

    python benchmarks/adversarial.py [--recipe adversarial] [--families drop ramp]
        [--seeds 5] [--budget 400] [--first-seed 100] [--skip-seed] [--no-doc]
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from _docblock import bench_parser, publish  # noqa: E402

import agriuav_jax as ag  # noqa: E402
from agriuav_jax.analysis.falsifier import falsify  # noqa: E402
from agriuav_jax.field.conditions import conditions_from_dict  # noqa: E402
from agriuav_jax.gains.files import load_gains  # noqa: E402
from agriuav_jax.sim.rollout import SimConfig  # noqa: E402
from agriuav_jax.tuning.recipe import load_recipe  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "tuning" / "results"
TITLES = {
    "adversarial": "## Adversarial tuning (`[adversary]`, `benchmarks/adversarial.py`)",
    "adversarial_field": "## Adversarial tuning under field conditions",
}


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument(
        "--recipe",
        choices=sorted(TITLES),
        default="adversarial",
        help="the min-max recipe tuning/NAME.toml and its results (default adversarial)",
    )
    ap.add_argument("--families", nargs="+", default=["drop", "ramp"])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--budget", type=int, default=400, help="rollouts per search (400)")
    ap.add_argument("--first-seed", type=int, default=100, help="first falsification seed")
    ap.add_argument("--skip-seed", action="store_true", help="leave the LMI seed out")
    args = ap.parse_args()
    name = args.recipe
    recipe = load_recipe(ROOT / "tuning" / f"{name}.toml")
    conditions = conditions_from_dict(recipe["conditions"])
    plant = "ideal plant" if conditions.ideal else "field conditions"
    T = recipe["sim"]["T"]
    config = SimConfig(T=T, dt=recipe["sim"]["dt"], save_every=10)
    adv, mean_only = RESULTS / name, RESULTS / f"{name}_mean_only"
    rep_a, rep_m = (json.loads((d / "report.json").read_text()) for d in (adv, mean_only))
    sets = {}
    if not args.skip_seed:
        seed, _ = ag.synthesize()
        sets["LMI seed"] = (seed, rep_a["heldout_seed_gains"]["rmse_z_mean"])
    sets["mean only"] = (
        load_gains(mean_only / "gains.json"),
        rep_m["heldout_tuned_gains"]["rmse_z_mean"],
    )
    sets["adversarial"] = (
        load_gains(adv / "gains.json"),
        rep_a["heldout_tuned_gains"]["rmse_z_mean"],
    )
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    worst: dict[tuple[str, str], list[float]] = {}
    t0 = time.perf_counter()
    for family in args.families:
        for label, (g, _) in sets.items():
            worst[label, family] = [
                falsify(
                    g,
                    family,
                    budget=args.budget,
                    starts=8,
                    seed=s,
                    config=config,
                    conditions=conditions,
                )["values"][0]
                for s in seeds
            ]
            print(family, label, np.round(worst[label, family], 4), flush=True)
    wall = time.perf_counter() - t0
    fam_cols = " | ".join(f"worst {f} z-RMSE [m], max over seeds (min–max)" for f in args.families)
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {jax.device_count()} CPU device(s), JAX "
        f"{jax.__version__}, float64, {plant}, helix, T = {T:g} s. Command: `python "
        f"benchmarks/adversarial.py --recipe {name} --families {' '.join(args.families)} "
        f"--seeds {args.seeds} --budget {args.budget} --first-seed {args.first_seed}"
        f"{' --skip-seed' if args.skip_seed else ''}` ({wall:.0f} s). Fresh "
        f"falsification seeds {seeds.start}–{seeds.stop - 1} (the adversary's starts came from "
        f"seed {recipe['adversary']['seed']}), {args.budget} rollouts each, 8 starts. Held-out: "
        f"{recipe['evaluate']['n']} mixed rollouts, seed {recipe['evaluate']['seed']}.",
        "",
        f"| gains | held-out mean z-RMSE [m] | {fam_cols} |",
        "|---|---|" + "---|" * len(args.families),
    ]
    for label, (_, held) in sets.items():
        cells = []
        for f in args.families:
            w = worst[label, f]
            cells.append(f"{max(w):.4f} ({min(w):.4f}–{max(w):.4f})")
        lines.append(f"| {label} | {held:.4f} | " + " | ".join(cells) + " |")
    lines.append("")
    held_m, held_a = sets["mean only"][1], sets["adversarial"][1]
    for f in args.families:
        wm, wa = max(worst["mean only", f]), max(worst["adversarial", f])
        per_seed = sum(
            a < m for a, m in zip(worst["adversarial", f], worst["mean only", f], strict=True)
        )
        r = 1 - wa / wm
        lines.append(
            f"- {f}: adversarial worst case {abs(r):.1%} {'below' if r >= 0 else 'above'} the "
            f"mean-only gains' "
            f"({wa:.4f} vs {wm:.4f} m; lower in {per_seed} of {args.seeds} seeds)."
        )
    lines.append(
        f"- Held-out mean z-RMSE: adversarial {held_a:.4f} m vs mean-only {held_m:.4f} m "
        f"({held_a / held_m - 1:+.1%})."
    )
    lines.append("")
    publish(args, lines, ROOT / "docs" / "falsification.md", name, TITLES[name])


if __name__ == "__main__":
    main()
