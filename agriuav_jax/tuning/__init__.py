"""Gradient-based tuning of the PID gains, seeded by the LMI, robust across mass profiles.

This package sits above :mod:`agriuav_jax.sim` and :mod:`agriuav_jax.ensemble` and calls
them. Its pieces:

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

One module per idea: :mod:`.parametrization` (θ and the gains it gives), :mod:`.objective`
(loss and jitted objectives), :mod:`.cost` (gradient cost by mode), :mod:`.batches`
(minibatches, history), :mod:`.train` (the gradient tuner), :mod:`.constraints` (the
closed-loop requirements it keeps), :mod:`.adversary` (the worst profiles of min–max
tuning), :mod:`.search` (the baselines), :mod:`.recipes` (a recipe's pieces and the held-out
evaluation).
"""

from .batches import History as History
from .batches import _block_len as _block_len
from .batches import _profiles as _profiles
from .cost import GRAD_COST as GRAD_COST
from .cost import gradient_cost as gradient_cost
from .cost import resolve_grad_mode as resolve_grad_mode
from .from_recipe import build as build
from .from_recipe import evaluate_gains as evaluate_gains
from .from_recipe import recipe_digest as recipe_digest
from .objective import LossConfig as LossConfig
from .objective import batch_loss as batch_loss
from .objective import make_forward_objective as make_forward_objective
from .objective import make_objective as make_objective
from .objective import make_population_objective as make_population_objective
from .objective import minibatch_keys as minibatch_keys
from .parametrization import GainParametrization as GainParametrization
from .search import cmaes_search as cmaes_search
from .search import random_search as random_search
from .train import TrainConfig as TrainConfig
from .train import default_optimizer as default_optimizer
from .train import train as train

__all__ = [
    "GainParametrization",
    "LossConfig",
    "batch_loss",
    "make_objective",
    "make_forward_objective",
    "make_population_objective",
    "minibatch_keys",
    "default_optimizer",
    "TrainConfig",
    "train",
    "GRAD_COST",
    "gradient_cost",
    "resolve_grad_mode",
    "cmaes_search",
    "random_search",
    "History",
    "build",
    "evaluate_gains",
    "recipe_digest",
]
