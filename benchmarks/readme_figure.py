"""The README's figure: the paper's large step (1.121 → 2.5 kg at 10 s) in hover under
``field``, on the ``field_robust`` gains, flown by ``paper`` (the nominal mass m̂ in the
position loop) and ``paper-adaptive`` (its online mass estimate), with the true mass.

Writes ``docs/figures/readme_large_step.png`` and prints the sinks [m]::

    python benchmarks/readme_figure.py [--T 30]
"""

from __future__ import annotations

import sys
from pathlib import Path

import jax
import matplotlib
import numpy as np

matplotlib.use("Agg")

jax.config.update("jax_enable_x64", True)

import agriuav_jax as ag  # noqa: E402
from agriuav_jax import plots  # noqa: E402
from agriuav_jax.flight import get_controller  # noqa: E402
from agriuav_jax.gains.files import load_gains  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docblock import bench_parser  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "figures" / "readme_large_step.png"


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--T", type=float, default=30.0, help="horizon [s] (30)")
    args = ap.parse_args()
    P = ag.UAVParams()
    prof = ag.MassProfile(
        np.array([0.0, 10.0, 10.0, args.T]), np.array([P.m_hat, P.m_hat, 2.5, 2.5])
    )
    robust = load_gains(ROOT / "tuning/results/field_robust/gains.json")
    sets = {"paper": robust, "paper-adaptive": get_controller("paper-adaptive").seed(robust)}
    cfg = ag.SimConfig(T=args.T, save_every=10)
    field = ag.load_conditions("field")
    sols = {
        n: ag.simulate(P, g, prof, ag.Hover(), config=cfg, conditions=field)
        for n, g in sets.items()
    }
    import matplotlib.pyplot as plt

    fig, (ax_z, ax_m) = plt.subplots(2, 1, figsize=(7.0, 4.6), sharex=True)
    t = np.asarray(sols["paper"].t)
    for name, sol in sols.items():
        e_z = np.asarray(sol.state)[:, 2] - np.asarray(sol.ref)[:, 2]
        ax_z.plot(t, e_z, label=name)
        print(f"{name}: max sink {-e_z.min():.3f} m")
        ax_m.plot(t, np.asarray(sol.mass_estimate), label=f"{name}: what it believes")
    ax_m.plot(t, np.asarray(sols["paper"].mass), "k--", label="true mass")
    ax_z.set_ylabel("height error e_z [m]")
    ax_m.set_ylabel("mass [kg]")
    ax_m.set_xlabel("t [s]")
    ax_z.set_title("The paper's large step under field conditions (hover, field_robust gains)")
    for ax in fig.axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    plots.save_figure(fig, OUT)
    print(f"wrote {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
