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
from ..model.mass import MassProfile
from ..model.params import UAVParams
from ..sim.rollout import SimConfig, batch_rollout, batch_rollout_in_winds, initial_state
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
    :func:`agriuav_jax.sim.rollout.batch_rollout_in_winds`), else the conditions' own.

    One compiled program per setting, shared by every call: the seed gains, the reference,
    the airframe and the conditions are arguments of module-level jitted functions (only
    ``param``, ``loss_cfg`` and ``config`` are static), not constants of a closure, so a
    second tuner, evaluator or seed of the same setting traces and compiles nothing.
    """
    data = (seed_gains, reference, params, conditions)
    static = dict(param=param, loss_cfg=loss_cfg, config=config)

    def value(theta, times, masses, keys=None, wind=None):
        return _value(theta, times, masses, keys, wind, *data, **static)

    def value_and_grad(theta, times, masses, keys=None, wind=None):
        return _value_and_grad(theta, times, masses, keys, wind, *data, **static)

    return value, value_and_grad


def minibatch_keys(seed: int, n: int) -> jax.Array:
    """PRNG keys (n,) of a minibatch sampled with ``seed``: rollout i gets the noise that
    Monte-Carlo gives profile i of that seed (``rollout_keys(seed, range(n))``)."""
    return rollout_keys(seed, range(n))


def _loss(
    theta,
    times,
    masses,
    keys,
    wind,
    seed_gains,
    reference,
    params,
    conditions,
    *,
    param,
    loss_cfg,
    config,
):
    """``(loss, (diverged_count, mean z-RMSE))`` of the batch (B, K) at θ: the objective of
    :func:`make_objective`, un-jitted, every array an argument."""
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


_STATIC = ("param", "loss_cfg", "config")
_value = jax.jit(_loss, static_argnames=_STATIC)
_value_and_grad = jax.jit(jax.value_and_grad(_loss, has_aux=True), static_argnames=_STATIC)


def _forward(theta, times, masses, keys, wind, *data, **static):
    """``((loss, aux), grad)`` of :func:`_loss` in forward mode: one rollout carries the
    primal and the n tangents of the unit directions as one (n, ...) batch (``vmap`` of
    ``jvp``; the primal is computed once)."""

    def directional(v):
        loss, dloss, aux = jax.jvp(
            lambda th: _loss(th, times, masses, keys, wind, *data, **static),
            (theta,),
            (v,),
            has_aux=True,
        )
        return loss, aux, dloss

    basis = jnp.eye(theta.shape[0], dtype=theta.dtype)
    loss, aux, grad = jax.vmap(directional, out_axes=(None, None, 0))(basis)
    return (loss, aux), grad


_forward_value_and_grad = jax.jit(_forward, static_argnames=_STATIC)


def _many(
    thetas,
    times,
    masses,
    keys,
    seed_gains,
    reference,
    params,
    conditions,
    *,
    param,
    loss_cfg,
    config,
):
    """Losses (P,) and aux of P candidates on the same B profiles: one batch of P·B."""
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


_value_many = jax.jit(_many, static_argnames=_STATIC)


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
    the derivative-free baselines). One program per setting, as :func:`make_objective`."""
    data = (seed_gains, reference, params, conditions)
    static = dict(param=param, loss_cfg=loss_cfg, config=config)

    def value_many(thetas, times, masses, keys=None):
        return _value_many(thetas, times, masses, keys, *data, **static)

    return value_many


def make_forward_objective(
    seed_gains, param, loss_cfg, config, reference, params=UAVParams(), conditions=IDEAL
):
    """As :func:`make_objective`, the gradient in forward mode: one rollout carries the primal
    and one tangent per tuned parameter (``vmap`` of ``jvp``), so memory does not grow with the
    horizon and cost grows with the number of parameters (:data:`GRAD_COST`)."""
    data = (seed_gains, reference, params, conditions)
    static = dict(param=param, loss_cfg=loss_cfg, config=config)
    value, _ = make_objective(seed_gains, param, loss_cfg, config, reference, params, conditions)

    def vg(theta, times, masses, keys=None, wind=None):
        return _forward_value_and_grad(theta, times, masses, keys, wind, *data, **static)

    return value, vg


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
