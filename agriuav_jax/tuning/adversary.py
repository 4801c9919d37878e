"""Adversarial (min–max) tuning: worst payload histories against the current gains, found
by the falsifier's gradient ascent (:mod:`agriuav_jax.analysis.falsifier`), added to every
minibatch.

A recipe's ``[adversary]`` (:class:`AdversaryConfig`) names a family (its parameter box,
:func:`agriuav_jax.analysis.falsifier.family_box`), a number of ``starts`` and of
``ascent_steps`` per tuning step, and a ``weight``. The adversary is persistent: its K
starts keep their place in the box between tuning steps, so each step re-evaluates them at
the new gains and climbs ``ascent_steps`` further (a few ascent steps per descent step, as
in adversarial training, instead of a fresh search each time). The tuning loss of a step is then

    (1 − weight) · loss(minibatch) + weight · loss(the K worst profiles)

with the same :func:`agriuav_jax.tuning.batch_loss`; the adversary's objective is the z-RMSE
[m] of each profile (the falsifier's ``z_rmse``). Rollouts are counted as the falsifier
counts them: a value-and-gradient of the K starts costs K × its measured cost.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from ..field.conditions import IDEAL, Conditions
from ..flight.laws import Gains
from ..model.families import FamilyConfig
from ..model.params import UAVParams
from ..sim.rollout import SimConfig

__all__ = ["AdversaryConfig", "Adversary"]


@dataclasses.dataclass(frozen=True)
class AdversaryConfig:
    """The recipe's ``[adversary]``: ``family`` (step, ramp, spray or drop), ``starts`` (K;
    0 turns the adversary off), ``ascent_steps`` per tuning step (≥ 1), ``weight`` in (0, 1)
    of the worst profiles in the loss, ``step``: the ascent's first step length
    (normalised box), ``seed``: draws the starts, ``airframe_min`` [kg]: also search the
    airframe's mass in [airframe_min, m_hat] (:func:`agriuav_jax.analysis.falsifier.make_search`;
    default ``None``: the airframe is m_hat; the search checks it against its airframe's
    m_hat)."""

    family: str = "ramp"
    starts: int = 0
    ascent_steps: int = 2
    weight: float = 0.5
    step: float = 0.1
    seed: int = 0
    airframe_min: float | None = None

    def __post_init__(self):
        if not (isinstance(self.starts, int) and self.starts >= 0):
            raise ValueError(f"adversary.starts must be an integer >= 0, got {self.starts!r}")
        if not (isinstance(self.ascent_steps, int) and self.ascent_steps >= 1):
            raise ValueError(
                f"adversary.ascent_steps must be an integer >= 1, got {self.ascent_steps!r}"
            )
        if not (math.isfinite(self.weight) and 0.0 < self.weight < 1.0):
            raise ValueError(f"adversary.weight must lie in (0, 1), got {self.weight!r}")
        if not (math.isfinite(self.step) and 0.0 < self.step <= 1.0):
            raise ValueError(f"adversary.step must lie in (0, 1], got {self.step!r}")
        if self.airframe_min is not None and not (
            isinstance(self.airframe_min, float | int)
            and math.isfinite(self.airframe_min)
            and 0.0 < self.airframe_min
        ):
            raise ValueError(f"adversary.airframe_min must be > 0 [kg], got {self.airframe_min!r}")

    @property
    def active(self) -> bool:
        return self.starts > 0

    @classmethod
    def from_recipe(cls, recipe: dict) -> AdversaryConfig:
        """From a validated recipe's ``[adversary]`` (``airframe_min = 0``: off; the recipe
        checked it against its vehicle's m̂, :func:`agriuav_jax.tuning.recipe.validate_recipe`)."""
        raw = dict(recipe["adversary"])
        raw["airframe_min"] = raw.get("airframe_min") or None
        return cls(**raw)


class Adversary:
    """The persistent adversary of a tuning run (numpy state; the search compiles once per
    horizon).

    :meth:`worst` moves the starts against the given gains and returns their profiles;
    ``state`` holds the starts between calls (normalised parameters (K, P), ``None`` before
    the first).
    """

    def __init__(
        self,
        cfg: AdversaryConfig,
        reference,
        conditions: Conditions = IDEAL,
        params: UAVParams = UAVParams(),
        family_config: FamilyConfig = FamilyConfig(),
    ):
        self.cfg = cfg
        self.reference = reference
        self.conditions = conditions
        self.params = params
        self.family_config = family_config
        self._searches: dict = {}
        # the starts' normalised parameters (K, P) in [0, 1], kept between steps (a tuning
        # checkpoint saves and restores it)
        self.state: np.ndarray | None = None
        self.grad_cost: float | None = None

    def _search(self, config: SimConfig):
        from ..analysis.falsifier import make_search

        if config not in self._searches:
            self._searches[config] = make_search(
                self.cfg.family,
                self.cfg.starts,
                objective="z_rmse",
                reference=self.reference,
                config=config,
                conditions=self.conditions,
                airframe_min=self.cfg.airframe_min,
                params=self.params,
                family_config=self.family_config,
            )
        return self._searches[config]

    def worst(self, gains: Gains, config: SimConfig):
        """Climb ``ascent_steps`` from the kept starts against ``gains`` over
        ``config.T``. **Returns:** ``(times, masses, wind, values, rollouts)``: the K
        profiles' breakpoints (K, K_MAX) at each start's best point of this step (worst
        first), their mean wind (K, 2) (speed [m/s], heading [rad]) where the conditions
        have wind (the search's box then holds it), else ``None``, their z-RMSE [m] (K,)
        and the rollouts this cost."""
        from ..analysis.falsifier import Ascent

        search = self._search(config)
        if self.state is None:
            rng = np.random.default_rng(self.cfg.seed)
            self.state = rng.uniform(size=(self.cfg.starts, len(search.box.names)))
        first = grad = None
        if self.grad_cost is None:  # measured once, at the first step
            self.grad_cost, (first, grad) = search.measure(gains, self.state)
        asc = Ascent(search, gains, self.state, first, grad, self.cfg.step)
        for _ in range(self.cfg.ascent_steps):
            asc.step(gains)
        self.state = asc.best_s
        order = np.argsort(-np.nan_to_num(asc.best_exact, nan=-np.inf))
        times, masses = search.profiles(jax.numpy.asarray(asc.best_s, search.dtype))
        wind = None
        if self.conditions.wind.on:  # the box's last two parameters: the mean wind
            wind = search.box.to_params(np.asarray(asc.best_s))[:, -2:][order]
        rollouts = (1 + self.cfg.ascent_steps) * self.cfg.starts * self.grad_cost
        return (
            np.asarray(times)[order],
            np.asarray(masses)[order],
            wind,
            asc.best_exact[order],
            rollouts,
        )
