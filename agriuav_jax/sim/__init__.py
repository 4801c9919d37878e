"""Rollouts: the step's pipeline run by ``lax.scan``, batched by ``vmap``, and its metrics.

- :mod:`~agriuav_jax.sim.rollout`: the nested, checkpointed ``lax.scan`` rollout of the
  pipeline's step, one profile (:func:`simulate`) or a batch (:func:`simulate_batch`,
  :func:`batch_rollout`), and its :class:`Solution` pytree (SPEC §2, §6, §7).
- :mod:`~agriuav_jax.sim.pipeline`: the step's stages, one module each (environment, sense,
  estimate, control, allocate, actuate, integrate, record).
- :mod:`~agriuav_jax.sim.metrics`: the SPEC §7 metrics, accumulated online at every step.
"""

from .metrics import Metrics as Metrics
from .metrics import MetricsConfig as MetricsConfig
from .metrics import metrics_to_dict as metrics_to_dict
from .rollout import SimConfig as SimConfig
from .rollout import Solution as Solution
from .rollout import batch_rollout as batch_rollout
from .rollout import initial_state as initial_state
from .rollout import make_stepper as make_stepper
from .rollout import simulate as simulate
from .rollout import simulate_batch as simulate_batch

__all__ = [
    "Metrics",
    "MetricsConfig",
    "metrics_to_dict",
    "SimConfig",
    "Solution",
    "batch_rollout",
    "initial_state",
    "make_stepper",
    "simulate",
    "simulate_batch",
]
