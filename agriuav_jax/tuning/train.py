"""The gradient tuner: an optax optimiser on fresh minibatches with a guard, atomic
checkpoints and resume."""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..field.conditions import IDEAL, Conditions
from ..flight.laws import Gains
from ..io import write_npz
from ..model.families import FamilyConfig
from ..model.params import UAVParams
from ..sim.rollout import SimConfig
from .adversary import Adversary
from .batches import History, _block_len, _profiles, _row
from .constraints import Constraints, feasible_step
from .cost import gradient_cost, resolve_grad_mode
from .objective import (
    LossConfig,
    make_forward_objective,
    make_heldout_evaluator,
    make_objective,
    minibatch_keys,
)
from .parametrization import GainParametrization

__all__ = ["default_optimizer", "TrainConfig", "train"]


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
    - ``family_config``: the families' mass ranges and rates [kg, kg/s] of the minibatches and
      the held-out set (the vehicle's, :meth:`agriuav_jax.model.vehicle.Vehicle.family_config`;
      default the paper's).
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
    family_config: FamilyConfig = FamilyConfig()

    def __post_init__(self):
        for name in ("batch", "steps", "heldout_n", "eval_every", "checkpoint_every"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"train.{name} must be an integer >= 1, got {v!r}")
        for name in ("seed", "heldout_seed"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"train.{name} must be an integer >= 0, got {v!r}")


def _save_checkpoint(path: Path, state: dict) -> None:
    """Atomic checkpoint: arrays in an NPZ, the rest in its JSON sidecar field."""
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
    constraints: Constraints | None = None,
    theta0=None,
    adversary: Adversary | None = None,
    params: UAVParams = UAVParams(),
    task=None,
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
    sampling seed, :func:`minibatch_keys`); ``constraints``: closed-loop requirements
    (:mod:`.constraints`) that every θ must meet: an update that would leave the feasible
    set is projected along it (:func:`.constraints.feasible_step`; the row's ``projected``
    is 1), so every evaluated θ is feasible (the start must be: check it first, or climb
    into the feasible set with :func:`.constraints.restore`); ``theta0``: the start
    (default θ = 0, the seed gains); ``adversary``: min–max tuning
    (:class:`.adversary.Adversary`): each step's loss and gradient also take the worst
    profiles the adversary finds against the current gains, weighted by its ``weight``
    (the row's ``adversary_worst`` is the largest z-RMSE [m] it found); ``params``: the
    airframe every rollout flies (default the paper's; its profiles' ranges are
    ``tc.family_config``); ``task``: another objective than the mass profiles' tracking
    (:class:`_ProfileTask`), with ``step(θ, t) -> (loss, diverged, gradient, worst or NaN,
    rollout-equivalents spent)`` on minibatch ``t`` and ``heldout(θ) -> (loss, diverged,
    mean z-RMSE [m])``: the deposit of :class:`.deposit.DepositTask` (no adversary with it).

    **Returns:** ``(best_theta, history)``: the accepted θ with the lowest held-out loss and
    no held-out divergence, and one history row per step.

    **Raises:** ``ValueError`` for a missing or foreign checkpoint on ``resume``.
    """
    optimizer = optimizer or default_optimizer()
    dtype = jnp.result_type(float)
    if task is not None and adversary is not None:
        raise ValueError("recipe: [deposit] tuning takes no [adversary] (set adversary.starts = 0)")
    if task is None:
        task = _ProfileTask(
            seed_gains, param, loss_cfg, sim, tc, reference, grad_mode, grad_cost,
            conditions=conditions, params=params, adversary=adversary,
        )  # fmt: skip
    theta = (param.init() if theta0 is None else jnp.asarray(theta0)).astype(dtype)
    if resume:
        run = _restore(checkpoint, recipe_id, optimizer.init(theta), adversary)
    else:
        run = _start(theta, optimizer.init(theta), task.heldout, param, adversary)

    last = tc.steps if stop_after is None else min(tc.steps, stop_after)
    for step in range(run.step, last):
        loss, div, grad, worst, spent = task.step(run.theta, step)
        run.rollouts += spent
        evaluated, ok, gnorm, projected = _guarded_update(
            run, loss, div, grad, optimizer, param, seed_gains, constraints
        )
        h_loss = h_rmse = float("nan")
        h_div = -1
        if ok and ((step + 1) % tc.eval_every == 0 or step + 1 == tc.steps):
            h_loss, h_div, h_rmse = task.heldout(evaluated)
            if h_div == 0 and h_loss < run.best_heldout:
                run.best_heldout, run.best_theta = h_loss, evaluated
        row = _row(
            step + 1, loss, h_loss, h_rmse, gnorm, ok, div, h_div, evaluated, param,
            run.rollouts, projected,
        )  # fmt: skip
        if adversary is not None:
            row["adversary_worst"] = worst
        run.history.rows.append(row)
        run.step = step + 1
        if progress is not None:
            progress(row)
        if checkpoint is not None and ((step + 1) % tc.checkpoint_every == 0 or step + 1 == last):
            _save_checkpoint(Path(checkpoint), run.to_checkpoint(recipe_id, adversary))
    return run.best_theta, run.history


class _ProfileTask:
    """The default objective of :func:`train`: tracking on minibatches of mass profiles
    (``tc``'s family; the curriculum's horizon at each step, each horizon compiled once),
    with the adversary's worst profiles for min–max tuning, and the held-out profiles'
    loss (:func:`.objective.make_heldout_evaluator`). ``step(θ, t) -> (loss, diverged,
    gradient, worst z-RMSE [m] or NaN, rollout-equivalents spent)``; ``heldout(θ) ->
    (loss, diverged, mean z-RMSE [m])``."""

    def __init__(self, seed_gains, param, loss_cfg, sim, tc, reference, grad_mode, grad_cost,
                 *, conditions, params, adversary):  # fmt: skip
        grad_mode = resolve_grad_mode(grad_mode, param.size)
        self.cost = grad_cost if grad_cost is not None else gradient_cost(grad_mode, param.size)
        self.maker = make_objective if grad_mode == "reverse" else make_forward_objective
        self.phases = sorted(tc.curriculum) or [(0, sim.T)]
        self.problem = (seed_gains, param, loss_cfg)
        self.sim, self.tc, self.reference = sim, tc, reference
        self.on = dict(params=params, conditions=conditions)
        self.adversary, self.cache = adversary, {}
        self.heldout = make_heldout_evaluator(
            seed_gains, param, loss_cfg, sim, tc, reference, **self.on
        )

    def _fns(self, step):
        """The config and objective of step ``step``'s horizon (compiled once per horizon)."""
        T = max(((s_, t_) for s_, t_ in self.phases if s_ <= step), default=self.phases[0])[1]
        cfg = dataclasses.replace(self.sim, T=T, save_every=_block_len(T, self.sim.dt))
        if cfg not in self.cache:
            self.cache[cfg] = self.maker(*self.problem, cfg, self.reference, **self.on)
        return cfg, self.cache[cfg]

    def step(self, theta, step: int):
        cfg, (_, vg) = self._fns(step)
        seed_gains, param, _ = self.problem
        loss, div, grad, worst, spent = _step_gradient(
            vg, step, cfg, self.tc, seed_gains, param, self.adversary, self.cost, theta=theta
        )
        return loss, div, grad, worst, spent + self.tc.batch * self.cost


@dataclasses.dataclass
class _Run:
    """What a training run carries from step to step (and a checkpoint holds)."""

    theta: jax.Array  # (n,) the current parameters
    opt_state: object  # the optimiser's state at theta
    good_theta: jax.Array  # the last accepted parameters, where a rejected step goes back
    good_state: object
    best_theta: jax.Array  # the accepted parameters with the lowest held-out loss
    best_heldout: float
    step: int = 0  # steps done
    factor: float = 1.0  # the guard's step-size factor on the updates
    rollouts: float = 0.0  # rollout-equivalents spent
    history: History = dataclasses.field(default_factory=History)

    def to_checkpoint(self, recipe_id: str, adversary: Adversary | None) -> dict:
        return {
            "step": self.step,
            "factor": self.factor,
            "theta": self.theta,
            "good_theta": self.good_theta,
            "best_theta": self.best_theta,
            "best_heldout": self.best_heldout,
            "opt_leaves": jax.tree.leaves(self.opt_state) + jax.tree.leaves(self.good_state),
            "history": self.history.rows,
            "rollouts": self.rollouts,
            "recipe_id": recipe_id,
            "adversary_s": (
                None
                if adversary is None or adversary.state is None
                else np.asarray(adversary.state).tolist()
            ),
        }


def _start(theta, opt_state, evaluate, param, adversary) -> _Run:
    """A fresh run at ``theta``: the held-out loss of the start is history row 0."""
    h_loss, h_div, h_rmse = evaluate(theta)
    run = _Run(theta, opt_state, theta, opt_state, theta, h_loss)
    nan = float("nan")
    row = _row(0, nan, h_loss, h_rmse, nan, True, 0, h_div, theta, param, run.rollouts)
    if adversary is not None:
        row["adversary_worst"] = nan
    run.history.rows.append(row)
    return run


def _restore(checkpoint, recipe_id: str, opt_state0, adversary) -> _Run:
    """The run a checkpoint holds (``opt_state0``: the optimiser state's structure).
    **Raises:** ``ValueError`` for a missing checkpoint or one of another recipe."""
    if checkpoint is None or not Path(checkpoint).exists():
        raise ValueError(f"resume=True: no checkpoint at {checkpoint}")
    st = _load_checkpoint(Path(checkpoint))
    if st.get("recipe_id") != recipe_id:
        raise ValueError(
            f"resume=True: the checkpoint {checkpoint} was written by another recipe "
            f"({st.get('recipe_id')!r}; this one is {recipe_id!r})"
        )
    treedef = jax.tree.structure(opt_state0)
    n = treedef.num_leaves
    leaves = [jnp.asarray(x) for x in st["opt_leaves"]]
    run = _Run(
        theta=jnp.asarray(st["theta"]),
        opt_state=jax.tree.unflatten(treedef, leaves[:n]),
        good_theta=jnp.asarray(st["good_theta"]),
        good_state=jax.tree.unflatten(treedef, leaves[n:]),
        best_theta=jnp.asarray(st["best_theta"]),
        best_heldout=st["best_heldout"],
        step=st["step"],
        factor=st["factor"],
        rollouts=st["rollouts"],
    )
    run.history.rows = st["history"]
    if adversary is not None and st.get("adversary_s") is not None:
        adversary.state = np.asarray(st["adversary_s"], float)
    return run


def _step_gradient(vg, step, cfg, tc, seed_gains, param, adversary, cost, *, theta):
    """The loss, divergences and gradient of step ``step`` at ``theta`` on its minibatch
    (and, for min–max tuning, on the worst profiles the adversary finds, weighted).
    **Returns:** ``(loss, diverged, grad, worst z-RMSE or NaN, the adversary's
    rollout-equivalents)``."""
    dtype = jnp.result_type(float)
    times, masses = _profiles(
        tc.family, tc.batch, tc.seed + step + 1, cfg.T, dtype, tc.family_config
    )
    keys = minibatch_keys(tc.seed + step + 1, tc.batch)
    (loss, (div, _)), grad = vg(theta, times, masses, keys)
    worst, spent = float("nan"), 0.0
    if adversary is not None:  # min-max: the worst profiles against the current gains
        a_times, a_masses, a_wind, a_values, a_cost = adversary.worst(
            param.gains(seed_gains, theta), cfg
        )
        k = len(a_values)
        (a_loss, (a_div, _)), a_grad = vg(
            theta,
            jnp.asarray(a_times, dtype),
            jnp.asarray(a_masses, dtype),
            minibatch_keys(tc.seed + step + 1, k),
            None if a_wind is None else jnp.asarray(a_wind, dtype),
        )
        w = adversary.cfg.weight
        loss, grad = (1 - w) * loss + w * a_loss, (1 - w) * grad + w * a_grad
        div = div + a_div
        worst = float(a_values[0])
        spent = a_cost + k * cost
    return float(loss), int(div), grad, worst, spent


def _guarded_update(run: _Run, loss, div, grad, optimizer, param, seed_gains, constraints):
    """The guard: accept the step (update θ, projected to stay feasible) when the loss and
    the gradient are finite and nothing diverged, else go back to the last accepted θ and
    halve the step-size factor. **Returns:** ``(evaluated θ, ok, |grad|, projected)``."""
    gnorm = float(jnp.linalg.norm(grad))
    ok = math.isfinite(loss) and math.isfinite(gnorm) and div == 0
    evaluated, projected = run.theta, False
    if ok:
        run.good_theta, run.good_state = run.theta, run.opt_state
        updates, run.opt_state = optimizer.update(grad, run.opt_state, run.theta)
        theta = param.clip(run.theta + run.factor * updates)
        if constraints is not None and constraints.active:  # keep the next θ feasible
            theta, projected = feasible_step(constraints, param, seed_gains, run.good_theta, theta)
            theta = jnp.asarray(theta, jnp.result_type(float))
        run.theta = theta
        run.factor = min(1.0, run.factor * 1.25)
    else:
        run.theta, run.opt_state = run.good_theta, run.good_state
        run.factor *= 0.5
    return evaluated, ok, gnorm, projected
