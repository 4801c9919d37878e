"""Adversarially tuned gains against gains tuned on the mean alone (issue 10 §4).

Both come from ``tuning/adversarial.toml`` (``agriuav tune --config tuning/adversarial.toml
--out tuning/results/adversarial`` and the same with ``--no-adversary --out
tuning/results/adversarial_mean_only``). Each gain set (and the LMI seed) gets a **fresh**
falsification (``agriuav_jax.falsify.falsify``, seeds other than the adversary's, the
recipe's horizon) on each family, and its held-out mean z-RMSE comes from the run's
``report.json`` (1024 rollouts of the recipe's ``[evaluate]`` seed). Prints the table and
rewrites the ``adversarial`` block of ``docs/falsification.md``::

    python benchmarks/adversarial.py [--families drop ramp] [--seeds 5] [--budget 400]
        [--first-seed 100] [--no-doc]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from _docblock import write_block  # noqa: E402

import agriuav_jax as ag  # noqa: E402
from agriuav_jax.falsify import falsify  # noqa: E402
from agriuav_jax.io import load_gains  # noqa: E402
from agriuav_jax.recipe import load_recipe  # noqa: E402
from agriuav_jax.simulate import SimConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "tuning" / "results"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", nargs="+", default=["drop", "ramp"])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--budget", type=int, default=400, help="rollouts per search (400)")
    ap.add_argument("--first-seed", type=int, default=100, help="first falsification seed")
    ap.add_argument("--no-doc", action="store_true", help="print only; leave the docs alone")
    args = ap.parse_args()
    recipe = load_recipe(ROOT / "tuning" / "adversarial.toml")
    T = recipe["sim"]["T"]
    config = SimConfig(T=T, dt=recipe["sim"]["dt"], save_every=10)
    reports = {
        name: json.loads((RESULTS / name / "report.json").read_text())
        for name in ("adversarial", "adversarial_mean_only")
    }
    seed, _ = ag.synthesize()
    sets = {
        "LMI seed": (seed, reports["adversarial"]["heldout_seed_gains"]["rmse_z_mean"]),
        "mean only": (
            load_gains(RESULTS / "adversarial_mean_only" / "gains.json"),
            reports["adversarial_mean_only"]["heldout_tuned_gains"]["rmse_z_mean"],
        ),
        "adversarial": (
            load_gains(RESULTS / "adversarial" / "gains.json"),
            reports["adversarial"]["heldout_tuned_gains"]["rmse_z_mean"],
        ),
    }
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    worst: dict[tuple[str, str], list[float]] = {}
    t0 = time.perf_counter()
    for family in args.families:
        for name, (g, _) in sets.items():
            worst[name, family] = [
                falsify(g, family, budget=args.budget, starts=8, seed=s, config=config)["values"][0]
                for s in seeds
            ]
            print(family, name, np.round(worst[name, family], 4), flush=True)
    wall = time.perf_counter() - t0
    fam_cols = " | ".join(f"worst {f} z-RMSE [m], max over seeds (min–max)" for f in args.families)
    lines = [
        f"Measured {time.strftime('%Y-%m-%d %H:%M')} on {jax.device_count()} CPU device(s), JAX "
        f"{jax.__version__}, float64, ideal plant, helix, T = {T:g} s. Command: `python "
        f"benchmarks/adversarial.py --families {' '.join(args.families)} --seeds {args.seeds} "
        f"--budget {args.budget} --first-seed {args.first_seed}` ({wall:.0f} s). Fresh "
        f"falsification seeds {seeds.start}–{seeds.stop - 1} (the adversary's starts came from "
        f"seed {recipe['adversary']['seed']}), {args.budget} rollouts each, 8 starts. Held-out: "
        f"{recipe['evaluate']['n']} mixed rollouts, seed {recipe['evaluate']['seed']}.",
        "",
        f"| gains | held-out mean z-RMSE [m] | {fam_cols} |",
        "|---|---|" + "---|" * len(args.families),
    ]
    for name, (_, held) in sets.items():
        cells = []
        for f in args.families:
            w = worst[name, f]
            cells.append(f"{max(w):.4f} ({min(w):.4f}–{max(w):.4f})")
        lines.append(f"| {name} | {held:.4f} | " + " | ".join(cells) + " |")
    lines.append("")
    held_m, held_a = sets["mean only"][1], sets["adversarial"][1]
    for f in args.families:
        wm, wa = max(worst["mean only", f]), max(worst["adversarial", f])
        per_seed = sum(
            a < m for a, m in zip(worst["adversarial", f], worst["mean only", f], strict=True)
        )
        lines.append(
            f"- {f}: adversarial worst case {1 - wa / wm:.1%} below the mean-only gains' "
            f"({wa:.4f} vs {wm:.4f} m; lower in {per_seed} of {args.seeds} seeds)."
        )
    lines.append(
        f"- Held-out mean z-RMSE: adversarial {held_a:.4f} m vs mean-only {held_m:.4f} m "
        f"({held_a / held_m - 1:+.1%})."
    )
    lines.append("")
    text = "\n".join(lines)
    print(text)
    if not args.no_doc:
        write_block(
            ROOT / "docs" / "falsification.md",
            "adversarial",
            text,
            "## Adversarial tuning (`[adversary]`, `benchmarks/adversarial.py`)",
        )


if __name__ == "__main__":
    main()
