"""Gradient-based tuning of the PID gains, seeded by the LMI, robust across mass profiles.

This module sits beside :mod:`agriuav_jax.simulate` and :mod:`agriuav_jax.montecarlo` and
calls them. Its pieces:

- :class:`GainParametrization`: ``K = K_seed ⊙ exp(θ)`` (sign-preserving, a multiplicative
  step in every direction), θ clipped to ``[-log_bound, log_bound]``. What is tuned: the 9
  per-axis PID gains (default), or all 27 entries of ``K_pid``, optionally with one log-scale
  on the attitude gains ``K_ts``.
- :class:`LossConfig` and :func:`batch_loss`: the time average of ``‖p − p_ref‖²`` per rollout,
  plus optional weights on rotor effort and on excursions out of the fuzzy premise box,
  averaged over the batch or taken as CVaR (the mean of the worst ``1 − alpha`` fraction).
- :func:`train`: any ``optax.GradientTransformation`` on fresh minibatches (profile seeds are
  step-indexed, so a resumed run sees the same batches), with a guard that rejects a step
  whose loss or gradient is non-finite or whose rollouts diverge more than the last accepted
  gains', atomic checkpoints every K steps, and resume.
- :func:`cmaes_search` and :func:`random_search`: derivative-free baselines on the same
  parametrisation, bounds and minibatches, with the budget counted in rollout-equivalents.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from .conditions import IDEAL, Conditions
from .controllers import Gains
from .mass import MassProfile
from .montecarlo import FamilyConfig, sample_profiles
from .noise import rollout_keys
from .params import UAVParams
from .simulate import SimConfig, batch_rollout, initial_state

__all__ = [
    "GainParametrization",
    "LossConfig",
    "batch_loss",
    "make_objective",
    "make_population_objective",
    "minibatch_keys",
    "default_optimizer",
    "TrainConfig",
    "train",
    "gradient_cost",
    "resolve_grad_mode",
    "cmaes_search",
    "random_search",
    "History",
]


@dataclasses.dataclass(frozen=True)
class GainParametrization:
    """``K_pid = K_seed ⊙ exp(θ)`` around the seed gains, with ``|θ| <= log_bound``.

    - ``mode``: ``"pid9"`` (θ (9,): k_p, k_d, k_i of x, y, z; the other entries of K_pid stay
      zero) or ``"full"`` (θ (27,), one per entry of K_pid: a nonzero seed entry is scaled by
      ``exp(θ)`` as in ``pid9``; an entry that is zero in the seed (below 1e-6 of its column's
      largest: the cross-axis couplings of the per-axis LMI seed) becomes
      ``θ · max_i |K_seed[i, j]|``, an additive coupling in units of its column's seed gain,
      of either sign, zero at θ = 0).
    - ``tune_ts_scale``: append one θ that scales all of K_ts by ``exp(θ)``.
    - ``log_bound``: bound on every θ (``exp(±log_bound)`` times the seed; a coupling of
      ``full`` at most ``log_bound`` times its column's seed gain).
    """

    mode: str = "pid9"
    tune_ts_scale: bool = False
    log_bound: float = 1.6

    def __post_init__(self):
        if self.mode not in ("pid9", "full"):
            raise ValueError(f"mode must be 'pid9' or 'full', got {self.mode!r}")
        if not (math.isfinite(self.log_bound) and self.log_bound > 0):
            raise ValueError(f"log_bound must be finite and > 0, got {self.log_bound!r}")

    @property
    def size(self) -> int:
        """Number of tuned parameters."""
        return (9 if self.mode == "pid9" else 27) + int(self.tune_ts_scale)

    def init(self) -> jax.Array:
        """θ = 0: the seed gains."""
        return jnp.zeros(self.size)

    def clip(self, theta: jax.Array) -> jax.Array:
        """θ projected into the bounds."""
        return jnp.clip(theta, -self.log_bound, self.log_bound)

    def gains(self, seed: Gains, theta: jax.Array) -> Gains:
        """The gains at ``theta`` (clipped), for the seed gains ``seed``."""
        theta = self.clip(theta)
        k_seed = jnp.asarray(seed.K_pid)
        if self.mode == "pid9":
            scale = jnp.ones((3, 9), theta.dtype)
            for j in range(3):
                scale = scale.at[j, 2 * j].set(jnp.exp(theta[3 * j]))
                scale = scale.at[j, 2 * j + 1].set(jnp.exp(theta[3 * j + 1]))
                scale = scale.at[j, 6 + j].set(jnp.exp(theta[3 * j + 2]))
            mask = jnp.zeros((3, 9)).at[jnp.arange(3), 2 * jnp.arange(3)].set(1.0)
            mask = mask.at[jnp.arange(3), 2 * jnp.arange(3) + 1].set(1.0)
            mask = mask.at[jnp.arange(3), 6 + jnp.arange(3)].set(1.0)
            k_pid = k_seed * mask * scale
        else:
            th = theta[:27].reshape(3, 9)
            col = jnp.max(jnp.abs(k_seed), axis=0, keepdims=True)  # (1, 9) column scale
            # the LMI's structural zeros come out as ~1e-17, not 0: judge them relatively
            coupling = jnp.abs(k_seed) <= 1e-6 * col
            k_pid = jnp.where(coupling, th * col, k_seed * jnp.exp(th))
        k_ts = jnp.asarray(seed.K_ts)
        if self.tune_ts_scale:
            k_ts = k_ts * jnp.exp(theta[-1])
        return Gains(K_pid=k_pid, K_ts=k_ts)

    def names(self) -> list[str]:
        """Labels of the θ entries (for ``history.csv``)."""
        if self.mode == "pid9":
            out = [f"{g}_{a}" for a in "xyz" for g in ("kp", "kd", "ki")]
        else:
            out = [f"K_pid_{i}_{j}" for i in range(3) for j in range(9)]
        return out + (["ts_scale"] if self.tune_ts_scale else [])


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
    """Jitted ``value(θ, times, masses, keys=None)`` and ``value_and_grad(θ, times, masses,
    keys=None)`` (reverse mode) under ``conditions`` (default ideal).

    Both return ``(loss, (diverged_count, mean z-RMSE))``; ``times``/``masses`` are (B, K),
    ``keys`` (B,) the rollouts' PRNG keys (:func:`minibatch_keys`; unused under ideal).
    """
    objective = _objective(seed_gains, param, loss_cfg, config, reference, params, conditions)
    return jax.jit(objective), jax.jit(jax.value_and_grad(objective, has_aux=True))


def minibatch_keys(seed: int, n: int) -> jax.Array:
    """PRNG keys (n,) of a minibatch sampled with ``seed``: rollout i gets the noise that
    Monte-Carlo gives profile i of that seed (``rollout_keys(seed, range(n))``)."""
    return rollout_keys(seed, range(n))


def _objective(seed_gains, param, loss_cfg, config, reference, params, conditions=IDEAL):
    """The un-jitted ``objective(θ, times, masses, keys) -> (loss, aux)`` of
    :func:`make_objective`."""

    def objective(theta, times, masses, keys=None):
        gains = param.gains(seed_gains, theta)
        x0 = initial_state(reference, times.dtype)
        sol = batch_rollout(
            params, gains, MassProfile(times, masses), reference, x0, config, conditions, keys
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
            Gains(rep(gains.K_pid), rep(gains.K_ts)),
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

    def vg(theta, times, masses, keys=None):
        # One rollout carrying the n tangents of the unit directions beside the primal (vmap
        # of jvp: the primal is computed once, the tangents as one (n, ...) batch).
        def directional(v):
            loss, dloss, aux = jax.jvp(
                lambda th: objective(th, times, masses, keys), (theta,), (v,), has_aux=True
            )
            return loss, aux, dloss

        basis = jnp.eye(theta.shape[0], dtype=theta.dtype)
        loss, aux, grad = jax.vmap(directional, out_axes=(None, None, 0))(basis)
        return (loss, aux), grad

    return jax.jit(objective), jax.jit(vg)


def default_optimizer(learning_rate: float = 0.05, clip_norm: float = 1.0):
    """Zero NaNs, clip by global norm, Adam (the default of the tuning recipes)."""
    return optax.chain(
        optax.zero_nans(), optax.clip_by_global_norm(clip_norm), optax.adam(learning_rate)
    )


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run (SI units): what the recipe's ``[train]``/``[heldout]``/``[run]`` say.

    - ``family``, ``batch``, ``steps``, ``seed``: minibatch ``t`` is profiles
      ``sample_profiles(family, batch, seed + t)``.
    - ``heldout_family``, ``heldout_n``, ``heldout_seed``: the fixed held-out set.
    - ``eval_every``: steps between held-out evaluations; ``checkpoint_every``: between
      checkpoints.
    - ``curriculum``: ``((step, T), ...)``: the horizon from each step on (static shapes, so
      each phase compiles once); empty for the fixed ``sim.T``.
    - ``heldout_T`` [s]: horizon of the held-out evaluations (default ``sim.T``); longer than
      the training horizon, it keeps gains that are unstable over long runs from being chosen.
    """

    family: str = "mixed"
    batch: int = 32
    steps: int = 100
    seed: int = 0
    heldout_family: str = "mixed"
    heldout_n: int = 256
    heldout_seed: int = 10_000
    eval_every: int = 10
    checkpoint_every: int = 10
    curriculum: tuple[tuple[int, float], ...] = ()
    heldout_T: float | None = None

    def __post_init__(self):
        for name in ("batch", "steps", "heldout_n", "eval_every", "checkpoint_every"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"train.{name} must be an integer >= 1, got {v!r}")
        for name in ("seed", "heldout_seed"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"train.{name} must be an integer >= 0, got {v!r}")


@dataclasses.dataclass
class History:
    """Rows of ``history.csv`` (one per step) and the held-out evaluations."""

    rows: list[dict] = dataclasses.field(default_factory=list)


def _profiles(family, n, seed, T, dtype):
    """Profiles (n, K) as arrays, sharded over all devices when n divides evenly (GSPMD then
    splits the batched rollout and its gradient across them)."""
    prof, _ = sample_profiles(family, n, seed, T=T, config=FamilyConfig())
    times, masses = jnp.asarray(prof.times, dtype), jnp.asarray(prof.masses, dtype)
    n_dev = len(jax.devices())
    if n_dev > 1 and n % n_dev == 0:
        from .montecarlo import make_mesh

        sharding = jax.sharding.NamedSharding(make_mesh(), jax.sharding.PartitionSpec("batch"))
        times, masses = jax.device_put(times, sharding), jax.device_put(masses, sharding)
    return times, masses


def _save_checkpoint(path: Path, state: dict) -> None:
    """Atomic checkpoint: arrays in an NPZ, the rest in its JSON sidecar field."""
    from .io import write_npz

    arrays = ("theta", "good_theta", "best_theta")
    leaves = {f"opt_{i}": np.asarray(x) for i, x in enumerate(state["opt_leaves"])}
    meta = {k: v for k, v in state.items() if k not in ("opt_leaves", *arrays)}
    write_npz(
        path,
        **{k: np.asarray(state[k]) for k in arrays},
        meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
        **leaves,
    )


def _load_checkpoint(path: Path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(bytes(z["meta"]).decode())
        n = sum(1 for k in z.files if k.startswith("opt_"))
        meta["opt_leaves"] = [z[f"opt_{i}"] for i in range(n)]
        for k in ("theta", "good_theta", "best_theta"):
            meta[k] = z[k]
    return meta


def train(
    seed_gains: Gains,
    param: GainParametrization,
    loss_cfg: LossConfig,
    sim: SimConfig,
    tc: TrainConfig,
    reference,
    *,
    optimizer: optax.GradientTransformation | None = None,
    grad_mode: str = "auto",
    grad_cost: float | None = None,
    checkpoint: Path | None = None,
    resume: bool = False,
    recipe_id: str = "",
    progress: Callable[[dict], None] | None = None,
    stop_after: int | None = None,
    conditions: Conditions = IDEAL,
) -> tuple[jax.Array, History]:
    """Tune θ with ``optimizer`` (default :func:`default_optimizer`) on fresh minibatches.

    Step ``t`` evaluates the loss and its gradient at the current θ on minibatch ``t``. If the
    loss or the gradient is non-finite, or a rollout of the minibatch diverged, the current θ
    is rejected: θ and the optimiser state go back to the last accepted ones and a step-size
    factor on the updates halves (it grows back by 1.25× per accepted step, up to 1). Else θ
    is accepted and updated.

    **Arguments:** ``grad_mode``: ``"reverse"`` (checkpointed scan), ``"forward"`` (one
    tangent per parameter) or ``"auto"`` (the cheaper by :func:`gradient_cost`);
    ``grad_cost``: the cost of one value-and-gradient in forward batches, for the rollout
    budget (default :func:`gradient_cost`); ``checkpoint``: path
    of the atomic checkpoint written every ``tc.checkpoint_every`` steps; ``resume``: continue
    from it (it must come from the recipe ``recipe_id``); ``stop_after``: end after that step;
    ``conditions``: the field conditions of every rollout (minibatch t's noise from its
    sampling seed, :func:`minibatch_keys`).

    **Returns:** ``(best_theta, history)``: the accepted θ with the lowest held-out loss and
    no held-out divergence, and one history row per step.

    **Raises:** ``ValueError`` for a missing or foreign checkpoint on ``resume``.
    """
    optimizer = optimizer or default_optimizer()
    dtype = jnp.result_type(float)
    grad_mode = resolve_grad_mode(grad_mode, param.size)
    cost = grad_cost if grad_cost is not None else gradient_cost(grad_mode, param.size)
    maker = make_objective if grad_mode == "reverse" else make_forward_objective
    phases = sorted(tc.curriculum) or [(0, sim.T)]
    cache: dict = {}

    def fns(step):
        T = max(((s_, t_) for s_, t_ in phases if s_ <= step), default=phases[0])[1]
        cfg = dataclasses.replace(sim, T=T, save_every=_block_len(T, sim.dt))
        if cfg not in cache:
            cache[cfg] = maker(seed_gains, param, loss_cfg, cfg, reference, conditions=conditions)
        return cfg, cache[cfg]

    h_T = tc.heldout_T or sim.T
    full_cfg = dataclasses.replace(sim, T=h_T, save_every=_block_len(h_T, sim.dt))
    heldout_value, _ = make_objective(
        seed_gains, param, loss_cfg, full_cfg, reference, conditions=conditions
    )
    h_times, h_masses = _profiles(tc.heldout_family, tc.heldout_n, tc.heldout_seed, h_T, dtype)
    h_keys = minibatch_keys(tc.heldout_seed, tc.heldout_n)

    def evaluate(th):
        loss, (div, rmse_z) = heldout_value(th, h_times, h_masses, h_keys)
        return float(loss), int(div), float(rmse_z)

    theta = param.init().astype(dtype)
    opt_state = optimizer.init(theta)
    treedef = jax.tree.structure(opt_state)
    good_theta, good_state = theta, opt_state
    start, factor, history, rollouts = 0, 1.0, History(), 0.0
    if resume:
        if checkpoint is None or not Path(checkpoint).exists():
            raise ValueError(f"--resume: no checkpoint at {checkpoint}")
        st = _load_checkpoint(Path(checkpoint))
        if st.get("recipe_id") != recipe_id:
            raise ValueError(
                f"--resume: the checkpoint {checkpoint} was written by another recipe "
                f"({st.get('recipe_id')!r}; this one is {recipe_id!r})"
            )
        n_leaves = treedef.num_leaves
        theta, good_theta = jnp.asarray(st["theta"]), jnp.asarray(st["good_theta"])
        opt_state = jax.tree.unflatten(
            treedef, [jnp.asarray(x) for x in st["opt_leaves"][:n_leaves]]
        )
        good_state = jax.tree.unflatten(
            treedef, [jnp.asarray(x) for x in st["opt_leaves"][n_leaves:]]
        )
        best_theta = jnp.asarray(st["best_theta"])
        start, factor, best_heldout = st["step"], st["factor"], st["best_heldout"]
        history.rows, rollouts = st["history"], st["rollouts"]
    else:
        h_loss, h_div, h_rmse = evaluate(theta)
        best_heldout, best_theta = h_loss, theta
        history.rows.append(
            _row(
                0,
                float("nan"),
                h_loss,
                h_rmse,
                float("nan"),
                True,
                0,
                h_div,
                theta,
                param,
                rollouts,
            )
        )

    last = tc.steps if stop_after is None else min(tc.steps, stop_after)
    for step in range(start, last):
        cfg, (_, vg) = fns(step)
        times, masses = _profiles(tc.family, tc.batch, tc.seed + step + 1, cfg.T, dtype)
        keys = minibatch_keys(tc.seed + step + 1, tc.batch)
        (loss, (div, _)), grad = vg(theta, times, masses, keys)
        loss, div = float(loss), int(div)
        gnorm = float(jnp.linalg.norm(grad))
        rollouts += tc.batch * cost
        ok = math.isfinite(loss) and math.isfinite(gnorm) and div == 0
        evaluated = theta
        if ok:
            good_theta, good_state = theta, opt_state
            updates, opt_state = optimizer.update(grad, opt_state, theta)
            theta = param.clip(theta + factor * updates)
            factor = min(1.0, factor * 1.25)
        else:
            theta, opt_state = good_theta, good_state
            factor *= 0.5
        h_loss = h_rmse = float("nan")
        h_div = -1
        if ok and ((step + 1) % tc.eval_every == 0 or step + 1 == tc.steps):
            h_loss, h_div, h_rmse = evaluate(evaluated)
            if h_div == 0 and h_loss < best_heldout:
                best_heldout, best_theta = h_loss, evaluated
        row = _row(
            step + 1, loss, h_loss, h_rmse, gnorm, ok, div, h_div, evaluated, param, rollouts
        )
        history.rows.append(row)
        if progress is not None:
            progress(row)
        if checkpoint is not None and ((step + 1) % tc.checkpoint_every == 0 or step + 1 == last):
            _save_checkpoint(
                Path(checkpoint),
                {
                    "step": step + 1,
                    "factor": factor,
                    "theta": theta,
                    "good_theta": good_theta,
                    "best_theta": best_theta,
                    "best_heldout": best_heldout,
                    "opt_leaves": jax.tree.leaves(opt_state) + jax.tree.leaves(good_state),
                    "history": history.rows,
                    "rollouts": rollouts,
                    "recipe_id": recipe_id,
                },
            )
    return best_theta, history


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
GRAD_COST = {"reverse": 13.3, "forward_per_param": 0.8}


def _mode_costs(n_params: int) -> dict[str, float]:
    per = GRAD_COST["forward_per_param"]
    return {"reverse": GRAD_COST["reverse"], "forward": 1.0 + per * n_params}


def gradient_cost(mode: str, n_params: int) -> float:
    """Rollout-equivalents of one value-and-gradient in ``mode`` with ``n_params`` tuned
    parameters (:data:`GRAD_COST`); the budgets of the derivative-free baselines use it."""
    return _mode_costs(n_params)[resolve_grad_mode(mode, n_params)]


def resolve_grad_mode(mode: str, n_params: int) -> str:
    """``"reverse"`` or ``"forward"``; ``"auto"`` is the cheaper of the two by
    :data:`GRAD_COST` (forward for the 9 PID gains, reverse for the 27 entries of K_pid)."""
    if mode not in ("reverse", "forward", "auto"):
        raise ValueError(f"grad_mode must be 'reverse', 'forward' or 'auto', got {mode!r}")
    if mode == "auto":
        costs = _mode_costs(n_params)
        return "forward" if costs["forward"] < costs["reverse"] else "reverse"
    return mode


def _row(step, loss, h_loss, h_rmse, gnorm, ok, div, h_div, theta, param, rollouts) -> dict:
    row = {
        "step": step,
        "train_loss": loss,
        "heldout_loss": h_loss,
        "heldout_rmse_z": h_rmse,
        "grad_norm": gnorm,
        "accepted": bool(ok),
        "diverged": div,
        "heldout_diverged": h_div,
        "rollouts": rollouts,
    }
    for name, v in zip(param.names(), np.asarray(theta).tolist(), strict=True):
        row[f"theta_{name}"] = v
    return row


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
):
    """Shared loop of the derivative-free baselines: same minibatches (and noise), same
    budget unit."""
    dtype = jnp.result_type(float)
    cfg = dataclasses.replace(sim, save_every=_block_len(sim.T, sim.dt))
    value_many = make_population_objective(
        seed_gains, param, loss_cfg, cfg, reference, conditions=conditions
    )
    h_T = tc.heldout_T or sim.T
    h_cfg = dataclasses.replace(sim, T=h_T, save_every=_block_len(h_T, sim.dt))
    h_value, _ = make_objective(
        seed_gains, param, loss_cfg, h_cfg, reference, conditions=conditions
    )
    h_times, h_masses = _profiles(tc.heldout_family, tc.heldout_n, tc.heldout_seed, h_T, dtype)
    h_keys = minibatch_keys(tc.heldout_seed, tc.heldout_n)
    rng = np.random.default_rng(rng_seed)
    history = History()
    best = np.zeros(param.size)
    h0 = float(h_value(jnp.asarray(best, dtype), h_times, h_masses, h_keys)[0])
    best_heldout, best_theta = h0, best.copy()
    history.rows.append(
        _row(
            0,
            float("nan"),
            h0,
            float("nan"),
            float("nan"),
            True,
            0,
            0,
            jnp.asarray(best),
            param,
            0.0,
        )
    )
    rollouts, gen = 0.0, 0
    # about ten held-out evaluations per run, as many as a gradient run of 10 x eval_every steps
    eval_every = max(tc.eval_every, int(budget // (popsize * tc.batch)) // 10)
    if kind == "cmaes":
        from cmaes import CMA

        bounds = np.tile([-param.log_bound, param.log_bound], (param.size, 1))
        opt = CMA(
            mean=np.zeros(param.size),
            sigma=sigma,
            bounds=bounds,
            seed=rng_seed,
            population_size=popsize,
        )
    while rollouts + popsize * tc.batch <= budget:
        times, masses = _profiles(tc.family, tc.batch, tc.seed + gen + 1, sim.T, dtype)
        keys = minibatch_keys(tc.seed + gen + 1, tc.batch)
        if kind == "cmaes":
            cands = [opt.ask() for _ in range(opt.population_size)]
        else:
            cands = [
                np.clip(best + rng.normal(0, sigma, param.size), -param.log_bound, param.log_bound)
                for _ in range(popsize - 1)
            ] + [best]
        # all candidates of a generation in one vectorised call (vmap over theta)
        c_loss, (c_div, _) = value_many(jnp.asarray(np.stack(cands), dtype), times, masses, keys)
        losses = [
            float(v) if (math.isfinite(float(v)) and int(d) == 0) else 1e6
            for v, d in zip(np.asarray(c_loss), np.asarray(c_div), strict=True)
        ]
        rollouts += len(cands) * tc.batch
        if kind == "cmaes":
            opt.tell(list(zip(cands, losses, strict=True)))
            incumbent = opt.mean.copy()
        else:
            incumbent = cands[int(np.argmin(losses))]
            best = incumbent
        gen += 1
        h_loss = h_rmse = float("nan")
        h_div = -1
        if gen % eval_every == 0 or rollouts + popsize * tc.batch > budget:
            hl, (hd, hr) = h_value(jnp.asarray(incumbent, dtype), h_times, h_masses, h_keys)
            h_loss, h_div, h_rmse = float(hl), int(hd), float(hr)
            if h_div == 0 and h_loss < best_heldout:
                best_heldout, best_theta = h_loss, incumbent.copy()
        row = _row(
            gen,
            float(np.min(losses)),
            h_loss,
            h_rmse,
            float("nan"),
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


def cmaes_search(seed_gains, param, loss_cfg, sim, tc, reference, **kwargs):
    """CMA-ES (the ``cmaes`` library) on θ within the bounds, one minibatch per generation
    (the same minibatch sequence as :func:`train`), until ``budget`` rollouts are spent.
    Keywords: ``budget`` (rollouts), ``popsize`` (8), ``sigma`` (0.3), ``rng_seed``,
    ``progress``, ``conditions``."""
    return _search("cmaes", seed_gains, param, loss_cfg, sim, tc, reference, **kwargs)


def random_search(seed_gains, param, loss_cfg, sim, tc, reference, **kwargs):
    """(1 + λ) random search: Gaussian perturbations of the incumbent, kept when better on
    the generation's minibatch; same bounds, batches, budget unit and keywords as
    :func:`cmaes_search`."""
    return _search("random", seed_gains, param, loss_cfg, sim, tc, reference, **kwargs)


def recipe_digest(recipe: dict) -> str:
    """A short stable hash of a recipe (what a checkpoint is tied to)."""
    return hashlib.sha256(json.dumps(recipe, sort_keys=True).encode()).hexdigest()[:16]


def evaluate_gains(gains: Gains, recipe: dict, reference, conditions: Conditions = IDEAL) -> dict:
    """Held-out statistics of ``gains`` on the recipe's ``[evaluate]`` set (Monte-Carlo,
    sharded, under ``conditions``): mean and p95 z-RMSE [m], diverged rate, and the share of
    time inside the premise box."""
    from . import montecarlo as mc

    ev = recipe["evaluate"]
    cfg = SimConfig(
        T=ev["T"], dt=recipe["sim"]["dt"], save_every=_block_len(ev["T"], recipe["sim"]["dt"])
    )
    prof, _ = sample_profiles(recipe["heldout"]["family"], ev["n"], ev["seed"], T=ev["T"])
    res = mc.run(gains, prof, reference, config=cfg, conditions=conditions, seed=ev["seed"])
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


def build(recipe: dict, seed_gains: Gains, *, steps: int | None = None, batch: int | None = None):
    """The pieces of a recipe: ``(param, loss_cfg, sim, train_cfg, reference, optimizer)``."""
    from .reference import make_reference

    r = recipe
    param = GainParametrization(
        r["params"]["mode"], r["params"]["tune_ts_scale"], r["params"]["log_bound"]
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
    )
    opt = default_optimizer(r["optimizer"]["learning_rate"], r["optimizer"]["clip_norm"])
    return param, loss_cfg, sim, tc, make_reference(r["sim"]["trajectory"]), opt
