"""The paper's experiments (§4): its four mass scenarios on one batched call, and the table.

SPEC §9.12: the paper's §4.2 claims a lasting z offset after the small step, which only a
position loop without integral action shows. :func:`without_integral` gives that variant,
so both the paper's behaviour and the default (recovering) one are reproduced.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..field.conditions import IDEAL, Conditions
from ..field.noise import rollout_keys
from ..flight.laws import Gains
from ..model.mass import SCENARIOS, MassProfile, scenario, stack_profiles
from ..model.params import UAVParams
from ..model.reference import make_reference
from ..sim.metrics import metrics_to_dict
from ..sim.rollout import SimConfig, Solution, simulate_batch

__all__ = ["without_integral", "run_scenarios", "metrics_table", "TABLE_COLUMNS"]


def without_integral(gains: Gains) -> Gains:
    """The same gains with the position loop's integral columns (eq. 34, columns 7–9) zeroed."""
    k = jnp.asarray(gains.K_pid)
    return dataclasses.replace(gains, K_pid=k.at[..., 6:9].set(0.0))


def run_scenarios(
    gains: Gains,
    *,
    names: tuple[str, ...] = tuple(SCENARIOS),
    trajectory: str = "helix",
    config: SimConfig = SimConfig(),
    params: UAVParams = UAVParams(),
    large_mass: float = 2.5,
    conditions: Conditions = IDEAL,
    seed: int = 0,
    vehicle=None,
) -> dict[str, Solution]:
    """Run the named paper scenarios (SPEC §4) in one batched rollout, under ``conditions``
    (default ideal: the paper's plant); scenario i draws its noise from
    ``rollout_keys(seed, i)``. ``vehicle`` (:class:`~agriuav_jax.model.vehicle.Vehicle`): fly
    its airframe (``params`` is then its own) with every scenario's masses scaled onto its
    range (:meth:`~agriuav_jax.model.vehicle.Vehicle.paper_mass`).

    **Returns:** ``{name: Solution}`` with unbatched solutions, in ``names`` order.
    """
    for n in names:
        if n not in SCENARIOS:
            raise ValueError(f"scenario must be one of {sorted(SCENARIOS)}, got {n!r}")
    if vehicle is None:
        cases = [scenario(n, m_hat=float(params.m_hat), large_mass=large_mass) for n in names]
    else:  # the paper's scenarios, their masses mapped onto the vehicle's range
        params = vehicle.params
        cases = [scenario(n, large_mass=large_mass) for n in names]
        cases = [MassProfile(c.times, jnp.asarray(vehicle.paper_mass(c.masses))) for c in cases]
    profiles = stack_profiles(cases)
    # pad to 5 breakpoints (the ramp's) so every call has the same shapes: no recompilation
    profiles = profiles.padded(max(5, profiles.num_breakpoints))
    batch = simulate_batch(
        params,
        gains,
        profiles,
        make_reference(trajectory),
        config=config,
        conditions=conditions,
        keys=rollout_keys(seed, range(len(names))),
    )
    return {n: jax.tree.map(lambda x, i=i: x[i], batch) for i, n in enumerate(names)}


#: Columns of the reproduction table: (header, key path in metrics_to_dict, unit).
TABLE_COLUMNS = [
    ("RMSE x", ("rmse", "x"), "m"),
    ("RMSE y", ("rmse", "y"), "m"),
    ("RMSE z", ("rmse", "z"), "m"),
    ("RMSE xyz", ("rmse", "xyz"), "m"),
    ("max |e_z|", ("max_abs_error", "z"), "m"),
    ("mean e_z 10-15 s", ("z_error_window", "mean"), "m"),
    ("final e_z", ("final_error", "z"), "m"),
    ("max |roll| settled", ("attitude_after_settle_deg", "roll"), "deg"),
    ("max |pitch| settled", ("attitude_after_settle_deg", "pitch"), "deg"),
    ("roll variation", ("attitude_variation_after_settle_deg", "roll"), "deg"),
    ("pitch variation", ("attitude_variation_after_settle_deg", "pitch"), "deg"),
    ("max |roll err| settled", ("attitude_error_after_settle_deg", "roll"), "deg"),
    ("max |pitch err| settled", ("attitude_error_after_settle_deg", "pitch"), "deg"),
    ("saturated", ("saturation_fraction",), "frac"),
    ("premise out of box", ("premise_out_of_bounds_fraction",), "frac"),
    ("diverged", ("diverged",), ""),
]


def _get(d: dict, path: tuple[str, ...]):
    for k in path:
        d = d[k]
    return d


def metrics_table(results: dict[str, dict]) -> tuple[str, str]:
    """Markdown and CSV tables of ``{row name: metrics_to_dict(...)}``."""
    heads = [f"{h} [{u}]" if u else h for h, _, u in TABLE_COLUMNS]
    md = ["| case | " + " | ".join(heads) + " |", "|---" * (len(heads) + 1) + "|"]
    csv = ["case," + ",".join(heads)]
    for name, m in results.items():
        vals = []
        for _, path, _ in TABLE_COLUMNS:
            v = _get(m, path)
            vals.append(str(v).lower() if isinstance(v, bool) else f"{v:.4g}")
        md.append(f"| {name} | " + " | ".join(vals) + " |")
        csv.append(name + "," + ",".join(vals))
    return "\n".join(md) + "\n", "\n".join(csv) + "\n"


def solution_metrics(sol: Solution) -> dict:
    """``metrics_to_dict`` of an unbatched solution."""
    return metrics_to_dict(sol.metrics)


def trajectory_arrays(sol: Solution) -> dict[str, np.ndarray]:
    """The arrays of ``trajectory.npz``: ``t`` (N,), ``state`` (N, 12), ``ref`` (N, 3),
    ``mass`` (N,) [kg], ``mass_estimate`` (N,) [kg] (what the flight software believes),
    ``rotor_speeds`` (N, 4), ``saturation`` (N,) the share of the steps before each sample
    in which the allocation was saturated; with a moving payload part (a sloshing tank, a
    slung load) ``payload`` (N, 4) its ``(ξx, ξy, ξ̇x, ξ̇y)`` [m, m/s]."""
    keys = ("t", "state", "ref", "mass", "mass_estimate", "rotor_speeds", "saturation")
    out = {k: np.asarray(getattr(sol, k)) for k in keys}
    if sol.payload is not None:
        out["payload"] = np.asarray(sol.payload)
    return out
