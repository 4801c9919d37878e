"""Optimising the spray plan against the deposit (issue 50 §1, §2, §4; docs/plan-optimisation.md).

The gains barely move the deposit (docs/spraying.md: tuning them for it moved the CV by
0.03 points); the plan does. :class:`PlanProblem` flies a field's route moved by its
continuous parameters (:mod:`agriuav_jax.mission.plan_params`: per-row cross-track
offsets, the spacing's and the height's changes) through the closed-loop sortie and the
deposit, in draws of a wind :class:`Forecast`, and scores it with :class:`PlanLoss`:

    cv · CV + under · under~ + drift · drift share

(under~ the soft under-dosed share, :func:`~agriuav_jax.mission.soft_under`; the drift
share the liquid landing outside the field), over the field's interior, or over the whole
field where the mission flies headland laps (``FieldMission.headland_passes``: they are
there to dose the edges, so the edges are judged). Its gradient reaches the parameters in
reverse mode through the deposit, the rollout (checkpointed) and the reference.

:func:`optimise` runs Adam (optax) on the same ``n`` draws at every step (common random
numbers), each step projected onto :class:`PlanBounds` (limits are constraints, never
penalties that can lose), keeping the best plan seen. :func:`grid_search` is the baseline a
user would try, spacing × height at the same number of sortie evaluations; the rule of
thumb is the route as planned (spacing the pattern's effective swath, rows across the
wind: :func:`rule_of_thumb`). Each is judged on held-out draws (:meth:`PlanProblem.evaluate`).

The number of rows is a discrete choice, searched in an outer loop (:func:`search_rows`,
docs/decisions.md): each candidate number is planned at the spacing that fills the field
with it (:func:`~agriuav_jax.mission.coverage.rows_spacing`), refused unflown where its
sortie takes longer than the time limit or runs its tank dry (a constraint, not a term),
and the others optimised; the lowest training loss wins, and the candidates' held-out CV
against their time is the front (:func:`pareto`).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..field.conditions import Conditions
from ..field.noise import rollout_keys
from ..io import as_number
from ..mission import soft_under
from ..mission.coverage import rows_spacing
from ..mission.dose import effective_swath
from ..mission.plan_params import (
    PlanParams,
    blend_peaks,
    lanes_of,
    nominal,
    scaled_masses,
    shifted,
)
from ..mission.settings import WIND_MAX, FieldMission
from ..mission.spraying import (
    drift_guidance,
    fly_draw,
    pattern_of,
    plan_field,
    prepare,
    release_every,
    sortie_step,
)

__all__ = [
    "Forecast",
    "PlanLoss",
    "PlanBounds",
    "PlanProblem",
    "optimise",
    "grid_search",
    "warm_start",
    "rule_of_thumb",
    "reserved",
    "RowCandidate",
    "row_candidates",
    "search_rows",
    "pareto",
]


@dataclasses.dataclass(frozen=True)
class Forecast:
    """The winds a plan is flown in: a forecast mean wind of ``speed`` [m/s] blowing
    towards ``towards`` [deg, compass], each draw's speed uniform within ``± speed_spread``
    [m/s] of it (never below 0) and its heading within ``± heading_spread`` [deg]; or,
    with ``speed = None``, the spray Monte-Carlo's: uniform in [0, ``wind_max``] [m/s],
    any heading."""

    speed: float | None = None
    towards: float = 0.0
    speed_spread: float = 1.0
    heading_spread: float = 20.0
    wind_max: float = 6.0

    def check(self) -> Forecast:
        """Itself, or ``ValueError`` naming ``Forecast.field``."""
        if self.speed is not None:
            if not 0.0 <= as_number(self.speed, "Forecast.speed") <= WIND_MAX:
                raise ValueError(
                    f"Forecast.speed must be in [0, {WIND_MAX:g}] m/s, got {self.speed!r}"
                )
            if not abs(as_number(self.towards, "Forecast.towards")) <= 360.0:
                raise ValueError(
                    f"Forecast.towards must be in [-360, 360] deg, got {self.towards!r}"
                )
        for name, hi in (
            ("speed_spread", WIND_MAX),
            ("heading_spread", 180.0),
            ("wind_max", WIND_MAX),
        ):
            if not 0.0 <= as_number(getattr(self, name), f"Forecast.{name}") <= hi:
                raise ValueError(
                    f"Forecast.{name} must be in [0, {hi:g}], got {getattr(self, name)!r}"
                )
        return self

    @property
    def strongest(self) -> float:
        """The strongest mean wind a draw may have [m/s]."""
        return self.wind_max if self.speed is None else self.speed + self.speed_spread

    def draws(self, seed: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Draws ``0 … n − 1`` of ``seed``: the mean wind's speed [m/s] and compass heading
        [deg], each (n,); draw ``i`` from ``(seed, i)`` alone."""
        u = np.array([np.random.default_rng([seed, i]).random(2) for i in range(n)]).reshape(n, 2)
        if self.speed is None:
            return self.wind_max * u[:, 0], 360.0 * u[:, 1]
        speed = np.maximum(self.speed + self.speed_spread * (2.0 * u[:, 0] - 1.0), 0.0)
        return speed, self.towards + self.heading_spread * (2.0 * u[:, 1] - 1.0)


@dataclasses.dataclass(frozen=True)
class PlanLoss:
    """The loss's weights [-] (≥ 0, not all 0) on the CV, the soft under-dosed share
    (``softness`` of the target wide) and the drift share (module docstring)."""

    cv: float = 1.0
    under: float = 1.0
    drift: float = 1.0
    softness: float = 0.05

    def check(self) -> PlanLoss:
        """Itself, or ``ValueError`` naming ``PlanLoss.field``."""
        for name in ("cv", "under", "drift"):
            if not as_number(getattr(self, name), f"PlanLoss.{name}") >= 0.0:
                raise ValueError(f"PlanLoss.{name} must be >= 0, got {getattr(self, name)!r}")
        if not self.cv + self.under + self.drift > 0.0:
            raise ValueError("PlanLoss: one of cv, under, drift must be > 0")
        if not as_number(self.softness, "PlanLoss.softness") > 0.0:
            raise ValueError(f"PlanLoss.softness must be > 0, got {self.softness!r}")
        return self


@dataclasses.dataclass(frozen=True)
class PlanBounds:
    """Where the parameters may go [m]: each row's offset and each lap leg's shift within
    ``± offset``, the spacing's change within ``spacing`` (lo, hi) and the height's within
    ``height`` (lo, hi) (of the planned route's), and each row end's cut within
    ``[0, row_end]`` (and the row's length: :func:`~agriuav_jax.mission.plan_params.
    row_cuts`). Kept by projection after every step (:meth:`project`; with
    :meth:`PlanProblem.project`, the acceleration too). ``accel_reserve`` [m/s²]: the share
    of the trajectory's acceleration limit (``FieldMission.accel``) the route leaves to the
    parameters' blends: the route is planned at ``accel − accel_reserve``, and no blend may
    add more than ``accel_reserve`` (:func:`~agriuav_jax.mission.plan_params.blend_peaks`),
    so the moved route never asks more than ``accel`` (the tilt ``atan(accel / g)``)."""

    offset: float = 5.0
    spacing: tuple[float, float] = (-3.0, 3.0)
    height: tuple[float, float] = (-1.0, 1.5)
    row_end: float = 10.0
    accel_reserve: float = 1.0

    def check(self, spacing: float, height: float) -> PlanBounds:
        """Itself, or ``ValueError`` naming ``PlanBounds.field``: the route's own
        ``spacing`` and ``height`` [m] must stay > 0 within the bounds."""
        if not 0.0 <= as_number(self.offset, "PlanBounds.offset") <= 50.0:
            raise ValueError(f"PlanBounds.offset must be in [0, 50] m, got {self.offset!r}")
        if not 0.0 <= as_number(self.row_end, "PlanBounds.row_end") <= 100.0:
            raise ValueError(f"PlanBounds.row_end must be in [0, 100] m, got {self.row_end!r}")
        if not as_number(self.accel_reserve, "PlanBounds.accel_reserve") >= 0.0:
            raise ValueError(
                f"PlanBounds.accel_reserve must be >= 0 m/s², got {self.accel_reserve!r}"
            )
        for name, base in (("spacing", spacing), ("height", height)):
            lo, hi = (as_number(x, f"PlanBounds.{name}") for x in getattr(self, name))
            if not (lo <= 0.0 <= hi and base + lo > 0.0):
                raise ValueError(
                    f"PlanBounds.{name} ({lo:g}, {hi:g}) m must hold 0 and keep the route's "
                    f"{name} {base:g} m above 0"
                )
        return self

    def project(self, p: PlanParams) -> PlanParams:
        """``p`` clipped into the bounds."""
        laps = None if p.laps is None else jnp.clip(p.laps, -self.offset, self.offset)
        ends = None if p.ends is None else jnp.clip(p.ends, 0.0, self.row_end)
        return PlanParams(
            jnp.clip(p.offsets, -self.offset, self.offset),
            jnp.clip(p.spacing, *self.spacing),
            jnp.clip(p.height, *self.height),
            laps,
            ends,
        )


def reserved(mission: FieldMission, reserve: float) -> FieldMission:
    """``mission`` with its route planned at ``accel − reserve`` [m/s²] (the rest of the
    trajectory's limit left to the plan's blends, :class:`PlanBounds`). **Raises:**
    ``ValueError`` naming ``PlanBounds.accel_reserve`` where nothing would be left."""
    if not 0.0 <= reserve < mission.accel:
        raise ValueError(
            f"PlanBounds.accel_reserve {reserve:g} m/s² must be in [0, {mission.accel:g}) "
            "(FieldMission.accel: the trajectory's acceleration limit)"
        )
    return dataclasses.replace(mission, accel=mission.accel - reserve) if reserve else mission


def rule_of_thumb(vehicle, mission: FieldMission, forecast: Forecast) -> FieldMission:
    """The plan an operator draws by hand: the spacing the pattern's effective swath at
    the spraying height, and, for a forecast, the rows across the wind (along the
    forecast's heading + 90°). A mission with headland laps keeps them at that spacing (its
    headland ``headland_passes × spacing``)."""
    height = mission.height or vehicle.spray.height
    swath = float(effective_swath(pattern_of(vehicle), height))
    angle = mission.angle if forecast.speed is None else (forecast.towards + 90.0) % 180.0
    strip = mission.headland_passes * swath if mission.headland_passes else mission.headland
    return dataclasses.replace(mission, spacing=swath, angle=float(angle), headland=strip).check()


class PlanProblem:
    """A field's plan to optimise (module docstring): ``vehicle`` (with a ``[spray]``),
    ``gains``, ``mission`` (a field's rows, stop-and-turn, no refills), ``conditions``
    (with a ``[wind]``: each draw replaces its mean), the ``forecast``, the ``loss`` and
    the ``bounds``; the sortie at ``dt`` [s] (default
    :func:`~agriuav_jax.mission.spraying.sortie_step`), released every 0.1 s, on a
    ``cell`` [m] grid; ``drift_compensation``: the flight software moves the rows upwind by
    its own wind estimate's drift (:mod:`agriuav_jax.flight.drift_guidance`; give the
    mission a ``lead_in``); ``row_ends``: the spray's on and off positions at each row's
    ends are parameters too (``PlanParams.ends``, within ``bounds.row_end``; off: each row
    sprayed end to end). The route is planned at ``mission.accel −
    bounds.accel_reserve`` (:func:`reserved`): the moved route's acceleration stays within
    ``mission.accel`` (:meth:`project`). **Raises:** ``ValueError`` naming the field, or
    where the tank runs dry before the route's end (one sortie, no refills)."""

    def __init__(self, vehicle, gains, mission: FieldMission, conditions: Conditions,
                 forecast: Forecast, loss: PlanLoss = PlanLoss(),
                 bounds: PlanBounds = PlanBounds(), *, dt: float | None = None,
                 cell: float = 1.0, budget=None,
                 drift_compensation: bool = False, row_ends: bool = False):  # fmt: skip
        if not conditions.wind.on:
            raise ValueError("a plan is optimised in winds: the conditions need a [wind]")
        self.vehicle, self.mission, self.conditions = vehicle, mission, conditions
        self.forecast, self.loss_weights = forecast.check(), loss.check()
        self.pattern = pattern_of(vehicle)
        dt = sortie_step(conditions) if dt is None else dt
        strongest = dataclasses.replace(conditions, wind=dataclasses.replace(
            conditions.wind, mean=(forecast.strongest, 0.0, 0.0)))  # fmt: skip
        guidance = drift_guidance(self.pattern) if drift_compensation else None
        route = reserved(mission, bounds.accel_reserve)  # the blends' share of the limit
        setup = prepare(vehicle, route, strongest, self.pattern, cell, dt,
                        release_every(dt), budget, guidance)  # fmt: skip
        sortie = setup.plan.sortie
        if sortie.dry:  # one sortie, no refills: the rest of the field would be left bare
            raise ValueError(
                f"the tank runs dry at {sortie.end:.0f} s, {sortie.remaining_area / 1e4:.2f} ha "
                f"of the field unsprayed ({setup.plan.liquid:.1f} L for "
                f"{sortie.planned_area / 1e4:.2f} ha at {mission.rate:g} L/ha): a plan is "
                "optimised over one sortie without refills; a lower rate or a smaller field "
                "fits one tank"
            )
        self.setup = setup._replace(config=dataclasses.replace(setup.config, checkpoint=True))
        self.lanes = lanes_of(self.setup.plan, route)
        self.bounds = bounds.check(self.lanes.spacing, self.lanes.height)
        self._peaks = jax.jit(lambda p: blend_peaks(self.lanes, p))
        self.dry = float(vehicle.mass_range[0])
        self.row_ends = bool(row_ends)
        dtype = jnp.result_type(float)
        self.gains = jax.tree.map(lambda x: jnp.asarray(x, dtype), gains)
        self._value = jax.jit(self.loss)
        self._value_and_grad = jax.jit(jax.value_and_grad(self.loss))
        self._judge = jax.jit(self._judged)

    def feasible(self, params: PlanParams) -> bool:
        """Whether no blend of ``params`` adds more than ``bounds.accel_reserve`` [m/s²] to
        the route's acceleration (:func:`~agriuav_jax.mission.plan_params.blend_peaks`)."""
        peak = float(jnp.max(self._peaks(params), initial=0.0))
        return peak <= self.bounds.accel_reserve * (1.0 + 1e-6) + 1e-9

    def project(self, params: PlanParams, prev: PlanParams | None = None) -> PlanParams:
        """``params`` within the bounds (:meth:`PlanBounds.project`) and, where a blend
        would then ask more than the acceleration reserve, moved back along the segment
        from ``prev`` (feasible; default the route as planned) to the farthest point that
        does not (bisection, 1e-6 of the segment: the constraint is convex in the
        parameters, so that point is the segment's last feasible one)."""
        params = self.bounds.project(params)
        if self.feasible(params):
            return params
        prev = self.start if prev is None else prev
        lo, hi = 0.0, 1.0
        for _ in range(20):
            mid = 0.5 * (lo + hi)
            q = jax.tree.map(lambda a, b, m=mid: a + m * (b - a), prev, params)
            lo, hi = (mid, hi) if self.feasible(q) else (lo, mid)
        return jax.tree.map(lambda a, b: a + lo * (b - a), prev, params)

    def peak_accel(self, params: PlanParams) -> float:
        """The moved route's largest horizontal acceleration [m/s²], sampled every 0.02 s
        (the trajectory's limit: ``mission.accel``)."""
        t = jnp.arange(0.0, float(self.setup.plan.sortie.end), 0.02)
        a = jax.jit(jax.vmap(lambda s: shifted(self.setup.plan.ref, self.lanes, params)(s)[2]))(t)
        return float(jnp.max(jnp.linalg.norm(a[:, :2], axis=1)))

    @property
    def start(self) -> PlanParams:
        """The route as planned (with :attr:`row_ends`, its cuts zero)."""
        return nominal(self.lanes, ends=self.row_ends)

    def draws(self, seed: int, n: int) -> tuple:
        """Sorties ``0 … n − 1`` of ``seed`` (the forecast's winds, a full tank, their noise
        keys), as :meth:`loss` takes them."""
        speed, towards = self.forecast.draws(seed, n)
        prof = self.setup.plan.sortie.profile
        dtype = jnp.result_type(float)
        times = jnp.broadcast_to(jnp.asarray(prof.times, dtype), (n, prof.num_breakpoints))
        masses = jnp.broadcast_to(jnp.asarray(prof.masses, dtype), (n, prof.num_breakpoints))
        keys = jax.random.key_data(rollout_keys(seed, range(n)))
        return times, masses, jnp.asarray(speed, dtype), jnp.asarray(towards, dtype), keys

    def _one(self, params: PlanParams, times, masses, speed, towards, key_data):
        """One draw flown on the moved route: its dose (ny, nx) [L/ha] and metrics."""
        ref = shifted(self.setup.plan.ref, self.lanes, params)
        masses = scaled_masses(masses, self.lanes, params, self.dry)
        return fly_draw(
            self.setup, self.vehicle.params, self.gains, self.conditions, self.pattern,
            self.mission.rate, times, masses, speed, towards, key_data, reference=ref,
        )  # fmt: skip

    @property
    def cv_key(self) -> str:
        """The CV the loss is taken over: ``"field_cv"`` (the whole field) where the mission
        flies headland laps (they dose the edges, so the edges are judged), else ``"cv"``
        (the interior)."""
        return "field_cv" if self.mission.headland_passes else "cv"

    def _draw_loss(self, dose, m) -> jax.Array:
        """One draw's loss (module docstring) from its dose and metrics."""
        w = self.loss_weights
        cells = self.setup.field if self.cv_key == "field_cv" else self.setup.interior
        soft = soft_under(dose, cells, self.mission.rate, w.softness)
        return w.cv * m[self.cv_key] + w.under * soft + w.drift * m["drift_share"]

    def loss(self, params: PlanParams, draws) -> jax.Array:
        """The mean over ``draws`` of the loss (module docstring); traceable."""
        return jnp.mean(jax.vmap(lambda *d: self._draw_loss(*self._one(params, *d)))(*draws))

    _KEYS = ("cv", "under", "over", "field_cv", "field_under", "drift_share", "diverged")

    def _judged(self, params: PlanParams, draws):
        def one(*d):
            dose, m = self._one(params, *d)
            return self._draw_loss(dose, m), {k: m[k] for k in self._KEYS}, dose

        loss, metrics, dose = jax.vmap(one)(*draws)
        return jnp.mean(loss), metrics, jnp.mean(dose, axis=0)

    def mean_dose(self, params: PlanParams, draws) -> np.ndarray:
        """The dose (ny, nx) [L/ha] of ``params`` averaged over ``draws`` (on the problem's
        grid, ``setup.grid``)."""
        return self.judge(params, draws)[2]

    def value(self, params: PlanParams, draws) -> float:
        """The loss over ``draws`` (jitted)."""
        return float(self._value(params, draws))

    def value_and_grad(self, params: PlanParams, draws):
        """The loss over ``draws`` and its gradient in ``params`` (jitted)."""
        return self._value_and_grad(params, draws)

    def judge(self, params: PlanParams, draws) -> tuple[float, dict, np.ndarray]:
        """The loss (:meth:`value`'s), the per-draw metrics (:meth:`evaluate`) and the mean
        dose (:meth:`mean_dose`) of ``params`` over ``draws``, from one flight of each: one
        program, of which :meth:`evaluate` and :meth:`mean_dose` take their parts."""
        loss, metrics, dose = self._judge(params, draws)
        return float(loss), {k: np.asarray(v) for k, v in metrics.items()}, np.asarray(dose)

    def evaluate(self, params: PlanParams, draws) -> dict:
        """Per-draw metrics (n,) of ``params`` over ``draws``: the CV, the under- and
        over-dosed shares (the hard ones, :func:`~agriuav_jax.mission.dose_metrics`),
        the whole field's CV and under-dosed share (``field_cv``, ``field_under``: the
        headland included), the drift share and whether it diverged; NumPy."""
        return self.judge(params, draws)[1]


def optimise(problem: PlanProblem, draws, *, steps: int = 20, learning_rate: float = 0.3,
             progress: Callable[[int, float], None] | None = None,
             start: PlanParams | None = None) -> tuple[PlanParams, list[dict]]:  # fmt: skip
    """Adam (optax) from ``start`` (default the route as planned; :func:`warm_start` gives
    a coarse grid's best) on the loss over ``draws`` (the same at every step: common random
    numbers), each step projected onto the bounds; ``learning_rate`` [m per step] at the
    start, decaying along a cosine to 5 % of it by the last step. **Returns:** the best
    parameters seen (by that loss) and the history ``[{"step", "loss"}, ...]``;
    ``progress(step, loss)`` after each."""
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"optimise.steps must be an integer >= 1, got {steps!r}")
    # the step decays along a cosine to 5 % of it: large moves first, then settling
    opt = optax.adam(optax.cosine_decay_schedule(learning_rate, steps, alpha=0.05))
    params = problem.start if start is None else problem.project(start)
    state = opt.init(params)
    best, best_loss, history = params, math.inf, []
    for k in range(steps + 1):
        value, grad = problem.value_and_grad(params, draws)
        value = float(value)
        history.append({"step": k, "loss": value})
        if progress is not None:
            progress(k, value)
        if math.isfinite(value) and value < best_loss:
            best, best_loss = params, value
        if k == steps:
            break
        grad = jax.tree.map(lambda g: jnp.where(jnp.isfinite(g), g, 0.0), grad)
        updates, state = opt.update(grad, state, params)
        params = problem.project(optax.apply_updates(params, updates), params)
    return best, history


def warm_start(problem: PlanProblem, draws, side: int = 3) -> PlanParams:
    """Where :func:`optimise` starts: the best of a ``side`` × ``side`` grid of the spacing's
    × the height's changes (:func:`grid_search`, ``side²`` loss evaluations), the rule of
    thumb with ``side`` 0 or 1. The gradient then refines what a coarse look finds: the two
    parameters that decide most of the loss are bounded, and the gradient's steps are
    small next to their range."""
    if side <= 1:
        return problem.start
    return grid_search(problem, draws, side * side)[0]


def grid_search(problem: PlanProblem, draws, evaluations: int,
                progress: Callable[[int, float], None] | None = None,
                ) -> tuple[PlanParams, list[dict]]:  # fmt: skip
    """The baseline a user would try: a square grid of the spacing's × the height's changes
    within the bounds (no offsets), ``evaluations`` points at most (the gradient's budget in
    loss evaluations), each scored on ``draws``. **Returns:** the best and every point
    ``[{"spacing", "height", "loss"}, ...]``."""
    side = max(1, math.isqrt(max(1, evaluations)))
    grid = itertools.product(np.linspace(*problem.bounds.spacing, side),
                             np.linspace(*problem.bounds.height, side))  # fmt: skip
    dtype = jnp.result_type(float)
    best, best_loss, points = problem.start, math.inf, []
    for k, (ds, dh) in enumerate(grid):
        p = problem.start._replace(spacing=jnp.asarray(ds, dtype), height=jnp.asarray(dh, dtype))
        p = problem.project(p)  # a spacing whose crossings would ask too much: as far as allowed
        value = problem.value(p, draws)
        points.append({"spacing": float(p.spacing), "height": float(p.height), "loss": value})
        if progress is not None:
            progress(k, value)
        if math.isfinite(value) and value < best_loss:
            best, best_loss = p, value
    return best, points


# --- the outer search over the number of rows (issue 50 §1, §2, §6) ---------------------------


@dataclasses.dataclass(frozen=True)
class RowCandidate:
    """One number of ``rows`` of the outer search at one ground ``speed`` [m/s], planned at
    the ``spacing`` [m] that fills the field with them: its sortie's ``time`` [s], and
    ``refused`` (why it was not flown: faster than the vehicle, over the time limit, or its
    tank runs dry; None where it was). A flown one has its ``problem``, the best ``params``
    and their training ``loss``, and the ``history`` of its optimisation."""

    rows: int
    spacing: float
    time: float
    mission: FieldMission
    refused: str | None = None
    speed: float = math.nan
    problem: PlanProblem | None = None
    params: PlanParams | None = None
    loss: float = math.inf
    history: tuple = ()


def row_candidates(vehicle, mission: FieldMission, reach: int, time_limit: float = math.inf,
                   speeds=(None,), angles=(None,),
                   reserve: float = PlanBounds.accel_reserve) -> list[RowCandidate]:  # fmt: skip
    """The candidates: for each row angle of ``angles`` [deg] (None: the mission's), the
    rows ``K − reach … K + reach`` (at least 1), ``K`` the rows ``mission``'s spacing lays
    across its field at that angle (rounded), each at every ground speed of ``speeds``
    [m/s] (None: the mission's, else the vehicle's ``[spray]``). Each is a mission at the
    spacing that fills the field (with headland laps, the headland ``headland_passes ×``
    it), its route planned (:func:`~agriuav_jax.mission.spraying.plan_field`: its time
    [s]) and refused where the speed is over the vehicle's ``[limits]``, the time over
    ``time_limit`` [s] or the tank runs dry; nothing flown. Each route is planned as its
    :class:`PlanProblem` plans it, at ``mission.accel − reserve`` [m/s²] (the problem's
    ``PlanBounds.accel_reserve``), so its time is the one it flies. The speed and the angle are
    searched here, not by gradient: the speed sets the sortie's length, a static shape of
    the rollout, and the angle re-plans the rows. **Raises:** ``ValueError`` naming
    ``reach``, a speed or an angle."""
    if not (float(reach) == int(reach) and 0 <= int(reach) <= 10):
        raise ValueError(f"row search reach must be an integer in [0, 10], got {reach!r}")
    for v in speeds:
        if v is not None and not as_number(v, "row search speed") > 0.0:
            raise ValueError(f"row search speeds must be > 0 m/s, got {v!r}")
    for a in angles:
        if a is not None and not abs(as_number(a, "row search angle")) <= 360.0:
            raise ValueError(f"row search angles must be in [-360, 360] deg, got {a!r}")
    out = []
    for a in angles:
        at = dataclasses.replace(mission, angle=float(mission.angle if a is None else a))
        span = rows_spacing(at.shape(), at.angle, 1, at.headland)  # what the rows span
        middle = max(1, round(span / at.spacing))
        for rows in range(max(1, middle - int(reach)), middle + int(reach) + 1):
            for v in speeds:
                speed = float(v or at.speed or vehicle.spray.speed)
                out.append(_candidate(vehicle, at, rows, speed, time_limit, reserve))
    return out


def _candidate(vehicle, mission: FieldMission, rows: int, speed: float,
               time_limit: float, reserve: float) -> RowCandidate:  # fmt: skip
    """``rows`` rows of ``mission`` at ``speed`` [m/s], planned, or refused (and why)."""
    passes = mission.headland_passes
    try:
        spacing = rows_spacing(mission.shape(), mission.angle, rows, mission.headland, passes)
    except ValueError as exc:  # laps that leave no field for these rows
        return RowCandidate(rows, math.nan, math.nan, mission, str(exc), speed)
    moved = dict(spacing=spacing, speed=speed,
                 headland=passes * spacing if passes else mission.headland)  # fmt: skip
    m = dataclasses.replace(mission, **moved).check()
    fastest = float(vehicle.limits.speed)
    if speed > fastest:
        why = f"{speed:g} m/s is over the vehicle's {fastest:g} m/s (limits.speed)"
        return RowCandidate(rows, spacing, math.nan, m, why, speed)
    plan = plan_field(vehicle, reserved(m, reserve))
    time, refused = float(plan.sortie.end), None
    if plan.sortie.dry:
        refused = f"its tank runs dry at {time:.0f} s"
    elif time > time_limit:
        refused = f"its {time:.0f} s are over the limit of {time_limit:.0f} s"
    return RowCandidate(rows, spacing, time, m, refused, speed)


def search_rows(candidates: list[RowCandidate], build: Callable[[FieldMission], PlanProblem],
                fly: Callable[[PlanProblem], tuple[PlanParams, float, list]],
                ) -> tuple[RowCandidate, list[RowCandidate]]:  # fmt: skip
    """Flies every candidate :func:`row_candidates` did not refuse: ``build(mission)`` its
    problem, ``fly(problem)`` its best parameters, their training loss and the history
    (the CLI's: the warm start and :func:`optimise` on its draws). **Returns:** the flown
    candidate of the lowest finite loss, and every candidate. **Raises:** ``ValueError``
    where every candidate was refused (each named with its reason)."""
    if all(c.refused for c in candidates):
        why = "; ".join(f"{c.rows} rows: {c.refused}" for c in candidates)
        raise ValueError(f"no number of rows can be flown ({why})")
    out = []
    for c in candidates:
        if c.refused is None:
            problem = build(c.mission)
            params, loss, history = fly(problem)
            c = dataclasses.replace(c, problem=problem, params=params, loss=float(loss),
                                    history=tuple(history))  # fmt: skip
        out.append(c)
    flown = [c for c in out if c.problem is not None and math.isfinite(c.loss)]
    if not flown:
        raise ValueError("every number of rows flown gave a non-finite loss")
    return min(flown, key=lambda c: c.loss), out


def pareto(time, cost) -> np.ndarray:
    """Which points (n,) of ``time`` and ``cost`` are on the front: no other point is at
    least as good in both and better in one (NaNs never)."""
    t, c = np.asarray(time, float), np.asarray(cost, float)
    ok = np.isfinite(t) & np.isfinite(c)
    on = np.zeros(len(t), bool)
    for i in np.flatnonzero(ok):
        better = ok & (t <= t[i]) & (c <= c[i]) & ((t < t[i]) | (c < c[i]))
        on[i] = not better.any()
    return on
