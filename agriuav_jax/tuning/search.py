"""Derivative-free baselines (CMA-ES, random search) on the same parametrisation, bounds,
minibatches and rollout budget as the gradient tuner."""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp
import numpy as np

from ..field.conditions import IDEAL, Conditions
from ..model.params import UAVParams
from .batches import History, _block_len, _profiles, _row
from .constraints import Constraints
from .constraints import check as check_constraints
from .objective import make_heldout_evaluator, make_population_objective, minibatch_keys

__all__ = ["cmaes_search", "random_search"]


def _search(
    kind: str,
    seed_gains,
    param,
    loss_cfg,
    sim,
    tc,
    reference,
    *,
    budget: float,
    popsize: int = 8,
    sigma: float = 0.3,
    rng_seed: int = 0,
    progress=None,
    conditions: Conditions = IDEAL,
    constraints: Constraints | None = None,
    theta0=None,
    params: UAVParams = UAVParams(),
):
    """Shared loop of the derivative-free baselines: same minibatches (and noise), same
    budget unit, same airframe ``params``."""
    dtype = jnp.result_type(float)
    cfg = dataclasses.replace(sim, save_every=_block_len(sim.T, sim.dt))
    value_many = make_population_objective(
        seed_gains, param, loss_cfg, cfg, reference, params=params, conditions=conditions
    )
    evaluate = make_heldout_evaluator(
        seed_gains, param, loss_cfg, sim, tc, reference, conditions=conditions, params=params
    )
    history = History()
    best = np.zeros(param.size) if theta0 is None else np.asarray(theta0, float).copy()
    h0 = evaluate(best)[0]
    best_heldout, best_theta = h0, best.copy()
    nan = float("nan")
    history.rows.append(_row(0, nan, h0, nan, nan, True, 0, 0, jnp.asarray(best), param, 0.0))
    rollouts, gen = 0.0, 0
    # about ten held-out evaluations per run, as many as a gradient run of 10 x eval_every steps
    eval_every = max(tc.eval_every, int(budget // (popsize * tc.batch)) // 10)
    proposer = (_CMAES if kind == "cmaes" else _RandomSearch)(best, param, popsize, sigma, rng_seed)
    while rollouts + popsize * tc.batch <= budget:
        times, masses = _profiles(
            tc.family, tc.batch, tc.seed + gen + 1, sim.T, dtype, tc.family_config
        )
        keys = minibatch_keys(tc.seed + gen + 1, tc.batch)
        cands = proposer.ask()
        # all candidates of a generation in one vectorised call (vmap over theta)
        c_loss, (c_div, _) = value_many(jnp.asarray(np.stack(cands), dtype), times, masses, keys)
        losses = [
            float(v) if (math.isfinite(float(v)) and int(d) == 0) else 1e6
            for v, d in zip(np.asarray(c_loss), np.asarray(c_div), strict=True)
        ]
        if constraints is not None and constraints.active:  # infeasible: rejected
            losses = _feasible_losses(kind, losses, cands, constraints, param, seed_gains)
        rollouts += len(cands) * tc.batch
        incumbent = proposer.tell(cands, losses)
        gen += 1
        h_loss = h_rmse = nan
        h_div = -1
        if gen % eval_every == 0 or rollouts + popsize * tc.batch > budget:
            h_loss, h_div, h_rmse = evaluate(incumbent)
            feasible = constraints is None or not constraints.active
            if not feasible:
                gains = param.gains(seed_gains, jnp.asarray(incumbent))
                feasible = check_constraints(constraints, gains)[0]
            if h_div == 0 and h_loss < best_heldout and feasible:
                best_heldout, best_theta = h_loss, incumbent.copy()
        row = _row(
            gen,
            float(np.min(losses)),
            h_loss,
            h_rmse,
            nan,
            True,
            0,
            h_div,
            jnp.asarray(incumbent),
            param,
            rollouts,
        )
        history.rows.append(row)
        if progress is not None:
            progress(row)
    return jnp.asarray(best_theta, dtype), history


class _CMAES:
    """CMA-ES (the ``cmaes`` library) within the parametrisation's bounds: ``ask()`` a
    generation, ``tell(cands, losses)`` it and get the incumbent (its mean)."""

    def __init__(self, start, param, popsize, sigma, rng_seed):
        from cmaes import CMA

        bounds = np.tile([-param.log_bound, param.log_bound], (param.size, 1))
        self.opt = CMA(
            mean=start.copy(), sigma=sigma, bounds=bounds, seed=rng_seed, population_size=popsize
        )

    def ask(self) -> list:
        return [self.opt.ask() for _ in range(self.opt.population_size)]

    def tell(self, cands, losses):
        self.opt.tell(list(zip(cands, losses, strict=True)))
        return self.opt.mean.copy()


class _RandomSearch:
    """Random search around the best candidate so far (Gaussian steps of ``sigma``, clipped
    to the bounds; the best itself is one of each generation's candidates)."""

    def __init__(self, start, param, popsize, sigma, rng_seed):
        self.best, self.param, self.popsize, self.sigma = start, param, popsize, sigma
        self.rng = np.random.default_rng(rng_seed)

    def ask(self) -> list:
        p, bound = self.param, self.param.log_bound
        return [
            np.clip(self.best + self.rng.normal(0, self.sigma, p.size), -bound, bound)
            for _ in range(self.popsize - 1)
        ] + [self.best]

    def tell(self, cands, losses):
        if min(losses) < 1e6:  # else every candidate was rejected: keep the incumbent
            self.best = cands[int(np.argmin(losses))]
        return self.best


def _feasible_losses(kind, losses, cands, constraints, param, seed_gains) -> list[float]:
    """The losses with infeasible candidates' set to the rejected 1e6. CMA-ES ranks every
    candidate, so each is checked; random search keeps only the best feasible one, so its
    candidates are checked best first until one is feasible (the rest keep their loss but
    are never taken: a better one was infeasible, a worse one is not the best)."""
    out = list(losses)
    order = np.argsort(out) if kind == "random" else range(len(out))
    for i in order:
        if out[i] >= 1e6:
            continue
        if check_constraints(constraints, param.gains(seed_gains, cands[i]))[0]:
            if kind == "random":
                break
        else:
            out[i] = 1e6
    return out


def cmaes_search(seed_gains, param, loss_cfg, sim, tc, reference, **kwargs):
    """CMA-ES (the ``cmaes`` library) on θ within the bounds, one minibatch per generation
    (the same minibatch sequence as :func:`train`), until ``budget`` rollouts are spent.
    Keywords: ``budget`` (rollouts), ``popsize`` (8), ``sigma`` (0.3), ``rng_seed``,
    ``progress``, ``conditions``, ``constraints``, ``theta0`` (the start, default θ = 0)."""
    return _search("cmaes", seed_gains, param, loss_cfg, sim, tc, reference, **kwargs)


def random_search(seed_gains, param, loss_cfg, sim, tc, reference, **kwargs):
    """(1 + λ) random search: Gaussian perturbations of the incumbent, kept when better on
    the generation's minibatch; same bounds, batches, budget unit and keywords as
    :func:`cmaes_search`."""
    return _search("random", seed_gains, param, loss_cfg, sim, tc, reference, **kwargs)
