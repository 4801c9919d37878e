"""Minibatches of payload histories, history rows and the checkpoint block length shared by
the gradient tuner and the derivative-free searches."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..model.families import FamilyConfig, sample_profiles

__all__ = ["History"]


@dataclasses.dataclass
class History:
    """Rows of ``history.csv`` (one per step) and the held-out evaluations."""

    rows: list[dict] = dataclasses.field(default_factory=list)


def _profiles(family, n, seed, T, dtype, config: FamilyConfig = FamilyConfig()):
    """Profiles (n, K) as arrays of ``family`` over the ranges of ``config`` (the vehicle's,
    :meth:`agriuav_jax.model.vehicle.Vehicle.family_config`), sharded over all devices when n
    divides evenly (GSPMD then splits the batched rollout and its gradient across them)."""
    prof, _ = sample_profiles(family, n, seed, T=T, config=config)
    times, masses = jnp.asarray(prof.times, dtype), jnp.asarray(prof.masses, dtype)
    n_dev = len(jax.devices())
    if n_dev > 1 and n % n_dev == 0:
        from ..ensemble.montecarlo import make_mesh

        sharding = jax.sharding.NamedSharding(make_mesh(), jax.sharding.PartitionSpec("batch"))
        times, masses = jax.device_put(times, sharding), jax.device_put(masses, sharding)
    return times, masses


def _block_len(T: float, dt: float) -> int:
    """Checkpoint block ≈ √(steps), dividing the step count."""
    n = round(T / dt)
    target = max(1, int(math.sqrt(n)))
    for k in range(target, 0, -1):
        if n % k == 0:
            return k
    return 1


#: Cost of one value-and-gradient in forward batches on the project's 2-core CPU, measured by
#: ``benchmarks/tuning.py`` on minibatches of 16 profiles of 5 s (``docs/tuning.md``; the
#: benchmark passes its own fresh measurement to the runs it compares). Reverse mode costs the
#: same for any number of tuned parameters; forward mode one forward pass plus
#: ``forward_per_param`` per parameter (fitted at 9 parameters: 8.2; at 27 it measured 15.4,
#: not 22.6, so the model over-counts forward mode for many parameters, where "auto" takes
#: reverse mode anyway).


def _row(
    step, loss, h_loss, h_rmse, gnorm, ok, div, h_div, theta, param, rollouts, projected=0
) -> dict:
    """One ``history.csv`` row; ``projected``: 1 when the step's update was projected to
    keep the closed-loop constraints (:func:`.constraints.feasible_step`)."""
    row = {
        "step": step,
        "train_loss": loss,
        "heldout_loss": h_loss,
        "heldout_rmse_z": h_rmse,
        "grad_norm": gnorm,
        "accepted": bool(ok),
        "projected": int(projected),
        "diverged": div,
        "heldout_diverged": h_div,
        "rollouts": rollouts,
    }
    for name, v in zip(param.names(), np.asarray(theta).tolist(), strict=True):
        row[f"theta_{name}"] = v
    return row
