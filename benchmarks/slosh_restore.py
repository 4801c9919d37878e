"""A controller that pumps the slosh, climbed back into the certificate (issue 29 §4).

``lqr``'s gain on the heavy sprayer is designed on the rigid plant, and with a bare-walled
tank (``[tank] slosh = true``, ζ = 0.002) its loop makes the liquid's first mode unstable.
This benchmark runs the tuner's phase 1 (:func:`agriuav_jax.tuning.constraints.restore`)
from that seed under the constraints that follow the payload modes (``docs/tuning.md``,
``docs/certificate.md`` "Payload modes"): the modes but the slosh's decaying at ≥ 0.1 /s,
each slosh mode stable and decaying at ≥ half of the liquid's own ζω, on ``--masses``
masses over the range with liquid on board. Then it certifies the seed and the restored
set on 5 masses (no common Lyapunov matrix). Writes the ``slosh-restore`` block of
``docs/vehicles.md`` and ``docs/results/slosh_restore.json`` (θ, the restored gains, the
certificates)::

    python benchmarks/slosh_restore.py [--conditions ideal|field]
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _docblock import bench_parser, publish  # noqa: E402

from agriuav_jax.analysis.certificate import Requirements, certify  # noqa: E402
from agriuav_jax.field.conditions import load_conditions  # noqa: E402
from agriuav_jax.flight import get_controller  # noqa: E402
from agriuav_jax.gains.files import gains_to_dict  # noqa: E402
from agriuav_jax.gains.synthesis import synthesize  # noqa: E402
from agriuav_jax.io import write_json  # noqa: E402
from agriuav_jax.model.vehicle import load_vehicle, vehicle_from_dict  # noqa: E402
from agriuav_jax.tuning import GainParametrization  # noqa: E402
from agriuav_jax.tuning.constraints import Constraints, check, restore  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = bench_parser(__doc__)
    ap.add_argument("--conditions", default="ideal", help="conditions preset (ideal)")
    ap.add_argument("--masses", type=int, default=3, help="constraint grid points (3)")
    ap.add_argument("--controller", default="lqr", help="the seed's controller (lqr)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    dry = load_vehicle("heavy-sprayer")
    wet = vehicle_from_dict({"preset": "heavy-sprayer", "tank": {"slosh": True}})
    lmi, _ = synthesize(dry.params)
    seed = get_controller(args.controller).seed(lmi, dry.params)
    cond = load_conditions(args.conditions)
    lo = float(dry.params.m_hat) + dry.family_config().min_payload  # liquid to slosh
    rng = (lo, dry.max_takeoff_mass)
    c = Constraints(
        min_decay_rate=0.1, mass_range=rng, n_masses=args.masses, conditions=cond,
        params=wet.params,
    )  # fmt: skip
    param = GainParametrization.for_seed(seed, "log")
    theta, rows = restore(c, param, seed, target=0.01, progress=lambda r: print(r, flush=True))
    restored = param.gains(seed, jnp.asarray(theta))
    t_restore = time.perf_counter() - t0
    req = Requirements(lyapunov=False)
    certs = {
        label: certify(
            g, conditions=cond, mass_range=rng, n_masses=5, params=wet.params, requirements=req
        )  # fmt: skip
        for label, g in (("seed", seed), ("restored", restored))
    }
    feasible = check(c, restored)[0]

    def cell(r, key, fmt):
        v = r["requirements"][key]["value"]
        return "unstable" if v is None else format(v, fmt)

    lines = [
        f"Measured {time.strftime('%Y-%m-%d')} on {platform.machine()}, JAX {jax.__version__}, "
        f"`python benchmarks/slosh_restore.py --conditions {args.conditions}`: "
        f"`{args.controller}`'s seed on the heavy sprayer with a bare-walled sloshing tank; "
        f"phase 1 under decay ≥ 0.1 /s (the modes but the slosh's) and each slosh mode "
        f"≥ half its own damping on {args.masses} masses over [{rng[0]:.1f}, {rng[1]:g}] kg "
        f"({len(rows) - 1} iterations, {t_restore:.0f} s, feasible: {feasible}); the "
        "certificates on 5 masses, no common Lyapunov matrix.",
        "",
        "| gains | certified | decay, all but the slosh [1/s] | slosh decay / its own "
        "| min disk margin [dB] |",
        "|---|---|---|---|---|",
    ]
    for label, r in certs.items():
        lines.append(
            f"| {label} | {r['certified']} | {cell(r, 'decay_rate', '.3f')} | "
            f"{cell(r, 'payload_damping', '.2f')} | {cell(r, 'gain_margin_db', '.2f')} |"
        )
    moved = {
        n: round(float(v), 3) for n, v in zip(param.names(), theta, strict=True) if abs(v) > 5e-4
    }
    lines += ["", f"θ (log scales of the seed's weights) moved: {moved}."]
    print(f"({time.perf_counter() - t0:.0f} s in all)")
    if not args.no_doc:
        write_json(
            ROOT / "docs" / "results" / f"slosh_restore_{args.conditions}.json",
            {
                "theta": dict(zip(param.names(), map(float, theta), strict=True)),
                "rows": rows,
                "restored_gains": gains_to_dict(restored),
                "certificates": {k: r["requirements"] for k, r in certs.items()},
            },
        )
    title = (
        "## A loop that pumps the slosh, climbed back (`benchmarks/slosh_restore.py`, "
        f"{args.conditions})"
    )
    publish(args, lines, ROOT / "docs" / "vehicles.md", f"slosh-restore-{args.conditions}", title)


if __name__ == "__main__":
    main()
