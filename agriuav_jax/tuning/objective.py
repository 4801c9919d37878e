"""The tuning loss of a batch of rollouts and the jitted objectives (value, reverse- and
forward-mode gradients, a population of candidates)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp

from ..field.conditions import IDEAL, Conditions
from ..field.noise import rollout_keys
from ..flight.laws import Gains
from ..mass import MassProfile
from ..params import UAVParams
from ..simulate import SimConfig, batch_rollout, batch_rollout_in_winds, initial_state
from .batches import _block_len, _profiles
from .parametrization import GainParametrization

__all__ = [
    "LossConfig",
    "batch_loss",
    "make_objective",
    "make_forward_objective",
    "make_population_objective",
    "minibatch_keys",
    "make_heldout_evaluator",
]


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """Weights of the tuning loss (dimensionless unless said).

    - ``effort_weight``: weight on the mean rotor effort ``Σ_k (ω_k²/ω_hover² − 1)²``.
    - ``premise_weight``: weight on the mean squared excursion out of the premise box
      [(rad/s)⁻² · m²].
    - ``cvar_alpha``: 0 for the batch mean; in (0, 1) for CVaR, the mean of the worst
      ``1 − alpha`` fraction of the per-rollout losses.
    """

    effort_weight: float = 0.0
    premise_weight: float = 0.0
    cvar_alpha: float = 0.0

    def __post_init__(self):
        for name in ("effort_weight", "premise_weight"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"loss.{name} must be finite and >= 0, got {v!r}")
        if not 0.0 <= self.cvar_alpha < 1.0:
            raise ValueError(f"loss.cvar_alpha must lie in [0, 1), got {self.cvar_alpha!r}")


def batch_loss(metrics, cfg: LossConfig) -> jax.Array:
    """Scalar loss [m²] of a batch of rollouts from their (B,)-shaped metrics."""
    per = (
        metrics.mean_squared_error
        + cfg.effort_weight * metrics.mean_control_effort
        + cfg.premise_weight * metrics.mean_premise_excess
    )
    if cfg.cvar_alpha == 0.0:
        return jnp.mean(per)
    k = max(1, int(math.ceil((1.0 - cfg.cvar_alpha) * per.shape[0])))
    return jnp.mean(jax.lax.top_k(per, k)[0])


def make_objective(
    seed_gains: Gains,
    param: GainParametrization,
    loss_cfg: LossConfig,
    config: SimConfig,
    reference,
    params: UAVParams = UAVParams(),
    conditions: Conditions = IDEAL,
) -> tuple[Callable, Callable]:
    """Jitted ``value(θ, times, masses, keys=None, wind=None)`` and ``value_and_grad(θ,
    times, masses, keys=None, wind=None)`` (reverse mode) under ``conditions`` (default
    ideal).

    Both return ``(loss, (diverged_count, mean z-RMSE))``; ``times``/``masses`` are (B, K),
    ``keys`` (B,) the rollouts' PRNG keys (:func:`minibatch_keys`; unused under ideal),
    ``wind`` (B, 2) an optional mean wind per profile (speed [m/s], heading [rad];
    :func:`agriuav_jax.simulate.batch_rollout_in_winds`), else the conditions' own.
    """
    objective = _objective(seed_gains, param, loss_cfg, config, reference, params, conditions)
    return jax.jit(objective), jax.jit(jax.value_and_grad(objective, has_aux=True))


def minibatch_keys(seed: int, n: int) -> jax.Array:
    """PRNG keys (n,) of a minibatch sampled with ``seed``: rollout i gets the noise that
    Monte-Carlo gives profile i of that seed (``rollout_keys(seed, range(n))``)."""
    return rollout_keys(seed, range(n))


def _objective(seed_gains, param, loss_cfg, config, reference, params, conditions=IDEAL):
    """The un-jitted ``objective(θ, times, masses, keys=None, wind=None) -> (loss, aux)``
    of :func:`make_objective`."""

    def objective(theta, times, masses, keys=None, wind=None):
        gains = param.gains(seed_gains, theta)
        x0 = initial_state(reference, times.dtype)
        prof = MassProfile(times, masses)
        if wind is None:
            sol = batch_rollout(params, gains, prof, reference, x0, config, conditions, keys)
        else:  # each profile under its own mean wind (the adversary's worst cases)
            sol = batch_rollout_in_winds(
                params, gains, prof, reference, x0, config, conditions, keys, wind
            )
        m = sol.metrics
        aux = (jnp.sum(m.diverged), jnp.mean(m.rmse[:, 2]))
        return batch_loss(m, loss_cfg), aux

    return objective


def make_population_objective(
    seed_gains,
    param,
    loss_cfg,
    config,
    reference,
    params: UAVParams = UAVParams(),
    conditions: Conditions = IDEAL,
):
    """Jitted ``value_many(thetas (P, n), times, masses, keys=None)`` -> ``(losses (P,),
    (diverged (P,), mean z-RMSE (P,)))``: all P candidates on the same B profiles (and the
    same noise) as one batch of P·B rollouts with per-rollout gains (the fast layout for
    the derivative-free baselines)."""

    def value_many(thetas, times, masses, keys=None):
        n_pop, batch = thetas.shape[0], times.shape[0]
        gains = jax.vmap(lambda th: param.gains(seed_gains, th))(thetas)
        rep = lambda x: jnp.repeat(x, batch, axis=0)  # noqa: E731
        tile = lambda x: jnp.tile(x, (n_pop,) + (1,) * (x.ndim - 1))  # noqa: E731
        x0 = initial_state(reference, times.dtype)
        sol = batch_rollout(
            params,
            jax.tree.map(rep, gains),
            MassProfile(tile(times), tile(masses)),
            reference,
            x0,
            config,
            conditions,
            None if keys is None else tile(keys),
        )
        m = jax.tree.map(lambda x: x.reshape((n_pop, batch) + x.shape[1:]), sol.metrics)
        losses = jax.vmap(lambda mm: batch_loss(mm, loss_cfg))(m)
        return losses, (jnp.sum(m.diverged, axis=1), jnp.mean(m.rmse[..., 2], axis=1))

    return jax.jit(value_many)


def make_forward_objective(
    seed_gains, param, loss_cfg, config, reference, params=UAVParams(), conditions=IDEAL
):
    """As :func:`make_objective`, the gradient in forward mode: one rollout carries the primal
    and one tangent per tuned parameter (``vmap`` of ``jvp``), so memory does not grow with the
    horizon and cost grows with the number of parameters (:data:`GRAD_COST`)."""
    objective = _objective(seed_gains, param, loss_cfg, config, reference, params, conditions)

    def vg(theta, times, masses, keys=None, wind=None):
        # One rollout carrying the n tangents of the unit directions beside the primal (vmap
        # of jvp: the primal is computed once, the tangents as one (n, ...) batch).
        def directional(v):
            loss, dloss, aux = jax.jvp(
                lambda th: objective(th, times, masses, keys, wind), (theta,), (v,), has_aux=True
            )
            return loss, aux, dloss

        basis = jnp.eye(theta.shape[0], dtype=theta.dtype)
        loss, aux, grad = jax.vmap(directional, out_axes=(None, None, 0))(basis)
        return (loss, aux), grad

    return jax.jit(objective), jax.jit(vg)


def make_heldout_evaluator(
    seed_gains,
    param,
    loss_cfg,
    sim: SimConfig,
    tc,
    reference,
    conditions: Conditions = IDEAL,
    params: UAVParams = UAVParams(),
) -> Callable:
    """``evaluate(θ) -> (loss, diverged count, mean z-RMSE [m])`` on the fixed held-out set of
    ``tc`` (its family, size and seed over ``tc.family_config``'s ranges, horizon
    ``tc.heldout_T or sim.T``), flown by the airframe ``params``, with the noise that
    Monte-Carlo gives those profiles: the one yardstick of the tuner and the baselines."""
    dtype = jnp.result_type(float)
    h_T = tc.heldout_T or sim.T
    h_cfg = dataclasses.replace(sim, T=h_T, save_every=_block_len(h_T, sim.dt))
    value, _ = make_objective(
        seed_gains, param, loss_cfg, h_cfg, reference, params=params, conditions=conditions
    )
    times, masses = _profiles(
        tc.heldout_family, tc.heldout_n, tc.heldout_seed, h_T, dtype, tc.family_config
    )
    keys = minibatch_keys(tc.heldout_seed, tc.heldout_n)

    def evaluate(theta):
        loss, (div, rmse_z) = value(jnp.asarray(theta, dtype), times, masses, keys)
        return float(loss), int(div), float(rmse_z)

    return evaluate
