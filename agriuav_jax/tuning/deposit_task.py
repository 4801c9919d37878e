"""Tuning for the deposit (issue 30 §6; docs/spraying.md "Tuning for the deposit"): the
gains judged by where the liquid lands, not by the height error.

A recipe with a ``[deposit]`` section (``width`` and ``length`` > 0) tunes on sorties of a
``width`` × ``length`` [m] field (:func:`~agriuav_jax.mission.spraying.plan_field`: its rows, the
trajectory the vehicle can fly, the tank draining while it sprays), each in its own
weather and tank (:func:`~agriuav_jax.mission.spraying.weather_draws`: a mean wind of uniform speed
in [0, ``wind_max``] m/s blowing towards a uniform compass heading, the turbulence's
intensity following it, a fill in [``fill_min``, 1]). A sortie's loss is

    cv_weight · CV + under_weight · under~

with CV the coefficient of variation of the dose over the field's interior and under~ the
share of the interior under-dosed (< 80 % of the target rate), smoothed to a logistic step
``under_softness`` of the target wide (:func:`~agriuav_jax.mission.soft_under`) so that it
has a gradient; the step's loss is the mean over ``train.batch`` sorties, differentiated in
reverse mode through the deposit, the rollout and the gains
(:func:`~agriuav_jax.mission.spraying.fly_draw`).

Minibatch ``t`` draws sorties ``0 … batch − 1`` of seed ``train.seed + t + 1``; the held-out
set is ``heldout.n`` sorties of ``heldout.seed`` (the same yardstick at every evaluation),
and the report's evaluation ``[deposit] evaluate_n`` sorties of ``evaluate.seed``.
:class:`DepositTask` gives :func:`~agriuav_jax.tuning.train` its steps and held-out loss.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..field.conditions import Conditions
from ..field.noise import rollout_keys
from ..io import as_number
from ..mission import rectangle_field, soft_under
from ..mission.settings import SprayWeather, default
from ..mission.spraying import (
    FieldMission,
    fly_draws,
    pattern_of,
    prepare,
    sortie_draws,
)
from .parametrization import GainParametrization

__all__ = ["DepositConfig", "DepositTask"]


@dataclasses.dataclass(frozen=True)
class DepositConfig:
    """A recipe's ``[deposit]`` (SI units): the field, its draws and the deposit loss.

    - ``width``, ``length`` [m]: the rectangular field (0: the recipe does not tune for the
      deposit); ``angle`` [deg, compass], ``spacing`` [m] (the swath), ``headland`` [m],
      ``rate`` [L/ha], ``turn`` (``"stop"`` or ``"radius"``): a
      :class:`~agriuav_jax.mission.settings.FieldMission`'s, with its defaults.
    - ``wind_max`` [m/s], ``fill_min`` (0, 1]: the draws' ranges, a
      :class:`~agriuav_jax.mission.settings.SprayWeather`'s, with its defaults.
    - ``cv_weight``, ``under_weight`` [-] (≥ 0, not both 0) and ``under_softness`` (of the
      target, > 0): the loss.
    - ``cell`` [m] (> 0): the dose grid; ``save_every`` [steps] (≥ 1): between releases.
    - ``evaluate_n`` (≥ 1): sorties of the report's evaluation (seed ``evaluate.seed``).
    """

    width: float = 0.0
    length: float = 0.0
    angle: float = default(FieldMission, "angle")
    spacing: float = default(FieldMission, "spacing")
    headland: float = default(FieldMission, "headland")
    rate: float = default(FieldMission, "rate")
    turn: str = default(FieldMission, "turn")
    wind_max: float = default(SprayWeather, "wind_max")
    fill_min: float = default(SprayWeather, "fill_min")
    cv_weight: float = 1.0
    under_weight: float = 1.0
    under_softness: float = 0.05
    cell: float = 1.0
    save_every: int = 100
    evaluate_n: int = 32

    def check(self) -> DepositConfig:
        """Itself, or ``ValueError`` naming ``DepositConfig.field`` (and, for the settings
        it shares, ``FieldMission.field`` and ``SprayWeather.field``: one check each)."""
        if not (as_number(self.width, "DepositConfig.width") >= 0.0
                and as_number(self.length, "DepositConfig.length") >= 0.0
                and (self.width > 0.0) == (self.length > 0.0)):  # fmt: skip
            raise ValueError(
                "DepositConfig.width and DepositConfig.length must both be > 0 (a field) or "
                f"both 0 (off), got {self.width} and {self.length}"
            )
        FieldMission(
            polygon=None, angle=self.angle, spacing=self.spacing, headland=self.headland,
            rate=self.rate, turn=self.turn,
        ).check()  # fmt: skip
        SprayWeather(self.wind_max, self.fill_min).check()
        for name in ("cv_weight", "under_weight"):
            if not as_number(getattr(self, name), f"DepositConfig.{name}") >= 0.0:
                raise ValueError(f"DepositConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.active and not self.cv_weight + self.under_weight > 0.0:
            raise ValueError("DepositConfig.cv_weight or DepositConfig.under_weight must be > 0")
        for name in ("under_softness", "cell", "save_every", "evaluate_n"):
            if not as_number(getattr(self, name), f"DepositConfig.{name}") > 0:
                raise ValueError(f"DepositConfig.{name} must be > 0, got {getattr(self, name)}")
        return self

    @property
    def active(self) -> bool:
        return self.width > 0.0 and self.length > 0.0

    @classmethod
    def from_recipe(cls, recipe: dict) -> DepositConfig:
        """The recipe's ``[deposit]`` (validated by
        :func:`agriuav_jax.tuning.recipe.validate_recipe`)."""
        return cls(**recipe.get("deposit", {}))

    def mission(self) -> FieldMission:
        """The field as ``agriuav spray --field WxL`` flies it, with a full tank."""
        return FieldMission(
            polygon=rectangle_field(self.width, self.length), angle=self.angle,
            spacing=self.spacing, headland=self.headland, rate=self.rate, turn=self.turn,
        ).check()  # fmt: skip


class DepositTask:
    """The deposit objective of a tuning run: ``step(θ, t)`` and ``heldout(θ)`` for
    :func:`~agriuav_jax.tuning.train` (module docstring), and ``evaluate(gains, seed, n)``
    for the report.

    **Arguments:** ``cfg`` (:class:`DepositConfig`, active), ``vehicle`` (a
    :class:`~agriuav_jax.model.vehicle.Vehicle` with a ``[spray]``), ``seed_gains`` and ``param``
    (θ's gains), ``conditions`` (with a wind: the draws replace its mean), ``batch``,
    ``seed`` (minibatch ``t`` from ``seed + t + 1``), ``heldout_n``, ``heldout_seed``, ``dt``
    [s]. **Raises:** ``ValueError`` naming the field: a vehicle that does not spray,
    conditions without a wind, a field the rows cannot cover."""

    def __init__(
        self,
        cfg: DepositConfig,
        vehicle,
        seed_gains,
        param: GainParametrization,
        conditions: Conditions,
        *,
        batch: int,
        seed: int,
        heldout_n: int,
        heldout_seed: int,
        dt: float = 1e-3,
    ):
        if not conditions.wind.on:
            raise ValueError(
                "recipe: [deposit] draws the mean wind: the recipe's conditions need a [wind] "
                '(e.g. conditions = "field")'
            )
        self.cfg, self.vehicle, self.param = cfg, vehicle, param
        self.seed_gains, self.conditions = seed_gains, conditions
        self.batch, self.seed = batch, seed
        self.mission = cfg.mission()
        self.pattern = pattern_of(vehicle)
        strongest = dataclasses.replace(conditions, wind=dataclasses.replace(
            conditions.wind, mean=(cfg.wind_max, 0.0, 0.0)))  # fmt: skip
        self.setup = prepare(
            vehicle, self.mission, strongest, self.pattern, cfg.cell, dt, cfg.save_every
        )
        self.setup = self.setup._replace(
            config=dataclasses.replace(self.setup.config, checkpoint=True)
        )
        self.knots = self.setup.plan.sortie.profile.num_breakpoints
        #: rollout-equivalents of one step (a reverse-mode gradient: about three forwards)
        self.cost = 3.0 * batch
        self._heldout_draws = self._draws(heldout_seed, heldout_n)
        self._metrics = jax.jit(self._per_draw)
        loss = lambda th, d: self._loss(self._gains(th), d)  # noqa: E731
        self._value = jax.jit(loss)
        self._value_and_grad = jax.jit(jax.value_and_grad(loss, has_aux=True))

    def _gains(self, theta):
        return self.param.gains(self.seed_gains, theta)

    def _draws(self, seed: int, n: int) -> tuple:
        """Sorties ``0 … n − 1`` of ``seed``: (times, masses) (n, K) [s, kg], wind speed and
        compass heading (n,) [m/s, deg], the noise keys' data (n, 2)."""
        d, prof, _ = sortie_draws(
            self.vehicle, self.mission, self.setup.plan, seed, 0, n, self.cfg.wind_max,
            self.cfg.fill_min, self.knots,
        )  # fmt: skip
        dtype = jnp.result_type(float)
        return (
            jnp.asarray(prof.times, dtype),
            jnp.asarray(prof.masses, dtype),
            jnp.asarray(d["wind_speed"], dtype),
            jnp.asarray(d["wind_towards_deg"], dtype),
            jax.random.key_data(rollout_keys(seed, range(n))),
        )

    def _per_draw(self, gains, draws) -> dict:
        """The outcome's metrics (n,) of every sortie of ``draws`` flown with ``gains``."""

        def with_soft(dose, m):
            soft = soft_under(dose, self.setup.interior, self.cfg.rate, self.cfg.under_softness)
            return {**m, "under_soft": soft}

        return fly_draws(
            self.setup, self.vehicle.params, gains, self.conditions, self.pattern, self.cfg.rate,
            draws, per_draw=with_soft,
        )  # fmt: skip

    def _per_sortie(self, m: dict):
        """Each sortie's loss (n,) from its metrics: ``cv_weight · CV + under_weight ·
        under~``."""
        return self.cfg.cv_weight * m["cv"] + self.cfg.under_weight * m["under_soft"]

    def _loss(self, gains, draws):
        """``(mean loss, (diverged count, mean z-RMSE [m]))`` of the sorties ``draws``."""
        m = self._per_draw(gains, draws)
        return jnp.mean(self._per_sortie(m)), (jnp.sum(m["diverged"]), jnp.mean(m["rmse_z_m"]))

    def step(self, theta, t: int):
        """``(loss, diverged, gradient, NaN, rollout-equivalents spent)`` at ``theta`` on
        minibatch ``t`` (the tuner's task interface: no adversary, so no worst case)."""
        draws = self._draws(self.seed + t + 1, self.batch)
        (loss, (div, _)), grad = self._value_and_grad(jnp.asarray(theta), draws)
        return float(loss), int(div), grad, float("nan"), self.cost

    def heldout(self, theta):
        """``(loss, diverged count, mean z-RMSE [m])`` on the fixed held-out sorties."""
        loss, (div, rmse) = self._value(jnp.asarray(theta), self._heldout_draws)
        return float(loss), int(div), float(rmse)

    def evaluate(self, gains, seed: int, n: int) -> dict:
        """The deposit of ``gains`` on sorties ``0 … n − 1`` of ``seed`` (JSON-ready): the
        mean and p95 of the CV, the mean under-dosed and over-dosed shares, drift share,
        the loss, the largest |e_z| on the rows and the cross-track RMSE [m], diverged."""
        m = {k: np.asarray(v) for k, v in self._metrics(gains, self._draws(seed, n)).items()}
        per = self._per_sortie(m)
        return {
            "n": int(n),
            "seed": int(seed),
            "loss_mean": float(per.mean()),
            "cv_mean": float(m["cv"].mean()),
            "cv_p95": float(np.percentile(m["cv"], 95)),
            "under_mean": float(m["under"].mean()),
            "over_mean": float(m["over"].mean()),
            "drift_share_mean": float(m["drift_share"].mean()),
            "max_ez_rows_m_mean": float(m["max_ez_rows_m"].mean()),
            "cross_track_rmse_m_mean": float(m["cross_track_rmse_m"].mean()),
            "rmse_z_mean": float(m["rmse_z_m"].mean()),
            "diverged_rate": float(m["diverged"].mean()),
            "field_m": [self.cfg.width, self.cfg.length],
            "wind_max": self.cfg.wind_max,
            "fill_min": self.cfg.fill_min,
        }
