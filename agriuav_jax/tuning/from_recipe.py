"""A recipe turned into the tuner's pieces, its digest, and the held-out evaluation of gains."""

from __future__ import annotations

import hashlib
import json

import numpy as np

from ..field.conditions import IDEAL, Conditions
from ..flight.laws import Gains
from ..model.families import FamilyConfig, sample_profiles
from ..model.params import UAVParams
from ..sim.rollout import SimConfig
from .batches import _block_len
from .objective import LossConfig
from .parametrization import GainParametrization
from .train import TrainConfig, default_optimizer

__all__ = ["build", "evaluate_gains", "recipe_digest"]


def recipe_digest(recipe: dict) -> str:
    """A short stable hash of a recipe (what a checkpoint is tied to)."""
    return hashlib.sha256(json.dumps(recipe, sort_keys=True).encode()).hexdigest()[:16]


def evaluate_gains(
    gains: Gains,
    recipe: dict,
    reference,
    conditions: Conditions = IDEAL,
    *,
    params: UAVParams = UAVParams(),
    family_config: FamilyConfig = FamilyConfig(),
) -> dict:
    """Held-out statistics of ``gains`` on the recipe's ``[evaluate]`` set (Monte-Carlo,
    sharded, under ``conditions``; the profiles over ``family_config``'s ranges, flown by the
    airframe ``params``): mean and p95 z-RMSE [m], diverged rate, and the share of time
    inside the premise box."""
    from ..ensemble import montecarlo as mc

    ev = recipe["evaluate"]
    cfg = SimConfig(
        T=ev["T"], dt=recipe["sim"]["dt"], save_every=_block_len(ev["T"], recipe["sim"]["dt"])
    )
    prof, _ = sample_profiles(
        recipe["heldout"]["family"], ev["n"], ev["seed"], T=ev["T"], config=family_config
    )
    res = mc.run(
        gains, prof, reference, config=cfg, params=params, conditions=conditions, seed=ev["seed"]
    )
    rmse_z = np.asarray(res.metrics.rmse)[:, 2]
    oob = np.asarray(res.metrics.premise_out_of_bounds_fraction)
    return {
        "n": int(ev["n"]),
        "T": ev["T"],
        "seed": ev["seed"],
        "rmse_z_mean": float(rmse_z.mean()),
        "rmse_z_p95": float(np.percentile(rmse_z, 95)),
        "rmse_xyz_mean": float(np.asarray(res.metrics.rmse_xyz).mean()),
        "diverged_rate": float(np.asarray(res.metrics.diverged).mean()),
        "premise_in_box_time_fraction": float(1.0 - oob.mean()),
    }


def build(
    recipe: dict,
    seed_gains: Gains,
    *,
    steps: int | None = None,
    batch: int | None = None,
    family_config: FamilyConfig = FamilyConfig(),
):
    """The pieces of a recipe: ``(param, loss_cfg, sim, train_cfg, reference, optimizer)``;
    the train config's profiles over ``family_config``'s ranges (the vehicle's)."""
    from ..model.reference import make_reference

    r = recipe
    param = GainParametrization.for_seed(
        seed_gains,
        r["params"]["mode"],
        r["params"]["tune_ts_scale"],
        r["params"]["log_bound"],
        r["params"]["ts_axis_scales"],
        r["params"].get("tune_estimator", False),
    )
    loss_cfg = LossConfig(**r["loss"])
    sim = SimConfig(
        T=r["sim"]["T"], dt=r["sim"]["dt"], save_every=_block_len(r["sim"]["T"], r["sim"]["dt"])
    )
    tc = TrainConfig(
        family=r["train"]["family"],
        batch=batch or r["train"]["batch"],
        steps=steps or r["train"]["steps"],
        seed=r["train"]["seed"],
        heldout_family=r["heldout"]["family"],
        heldout_n=r["heldout"]["n"],
        heldout_seed=r["heldout"]["seed"],
        eval_every=r["heldout"]["eval_every"],
        checkpoint_every=r["run"]["checkpoint_every"],
        heldout_T=r["heldout"]["T"] or None,
        curriculum=tuple((int(s), float(t)) for s, t in r["train"]["curriculum"]),
        family_config=family_config,
    )
    opt = default_optimizer(r["optimizer"]["learning_rate"], r["optimizer"]["clip_norm"])
    return param, loss_cfg, sim, tc, make_reference(r["sim"]["trajectory"]), opt
