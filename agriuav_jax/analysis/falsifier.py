"""Worst payload histories by gradient: falsification over a family's parameters (issue 10).

A mass-profile family (SPEC §4, :mod:`agriuav_jax.ensemble.montecarlo`) is a box of parameters: the
step's time and size, the ramp's times and peak, the spray's fill, flow rate and start, the
drop's time and payload, each within the range the Monte-Carlo sampler draws it from
(:func:`family_box`). :func:`breakpoints` turns a parameter vector into the profile's
breakpoints as a JAX function, so the simulator's objective is differentiable in them, and
:func:`falsify` climbs it: multi-start projected gradient ascent in the box (normalised to
[0, 1] per parameter, clipped after every step, so the bounds always hold), all starts in
one vectorised rollout, forward-mode gradients (a few parameters), a per-start step size
that halves when a step does not raise the objective.

What is maximised: the z tracking error (``z_rmse`` [m], ``max_abs_z`` [m]) or the violation
of an STL requirement (:mod:`agriuav_jax.analysis.stl`: the smooth robustness is descended,
the exact robustness reported). The budget counts rollouts: a value costs one per start, a
value-and-gradient its measured cost in rollouts (timed on the first iteration, as the
tuner's baselines count it).

Under conditions with wind (``field``) the search also takes the **mean wind**: its
horizontal speed in [0, ``wind_speed_max``] [m/s] (default :data:`WIND_SPEED_MAX`) and the
heading it blows toward in [0, 2π] [rad] (from +x, counterclockwise), its vertical part
as the conditions give it; the turbulence is advected by that mean wind (its filters
follow the speed). Every start then rolls out under its own conditions (``vmap``), and a
worst case comes with its conditions (:func:`agriuav_jax.field.conditions.with_mean_wind`).

Events that the sampler makes instantaneous (a step, a drop) take ``EVENT_S`` = 20 ms here
(a linear change), so that their time has a derivative; the written profile is the one that
was simulated, so ``agriuav simulate --mass-file`` reproduces its value.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..field.conditions import IDEAL, Conditions, with_mean_wind
from ..flight.laws import Gains
from ..model.families import _BASE_FAMILIES, K_MAX, FamilyConfig
from ..model.mass import MassProfile
from ..model.params import UAVParams
from ..sim.rollout import SimConfig, batch_rollout, batch_rollout_in_winds, initial_state

__all__ = [
    "EVENT_S",
    "WIND_SPEED_MAX",
    "OBJECTIVES",
    "Box",
    "Search",
    "family_box",
    "breakpoints",
    "make_search",
    "Ascent",
    "falsify",
]

#: Duration of a step or a drop in the falsifier's profiles [s].
EVENT_S = 0.02
#: Upper bound of the searched mean wind speed [m/s]: 6 m/s (Beaufort 4, the top of
#: what spraying operations fly in); ``falsify(..., wind_speed_max=...)`` changes it.
WIND_SPEED_MAX = 6.0
#: The objectives (maximised), besides ``--requirement``.
OBJECTIVES = ("z_rmse", "max_abs_z")


@dataclasses.dataclass(frozen=True)
class Box:
    """A family's parameters: ``names``, bounds ``lo`` and ``hi`` (SI units), and the
    discrete choice each start keeps (``up``: the step's direction)."""

    family: str
    names: tuple[str, ...]
    lo: np.ndarray
    hi: np.ndarray

    def to_params(self, s):
        """Parameters from normalised coordinates ``s`` in [0, 1] (..., P)."""
        s = jnp.asarray(s)
        lo = jnp.broadcast_to(jnp.asarray(self.lo, s.dtype), s.shape)
        hi = jnp.broadcast_to(jnp.asarray(self.hi, s.dtype), s.shape)
        return lo + (hi - lo) * s


def family_box(family: str, T: float, config: FamilyConfig = FamilyConfig()) -> Box:
    """The parameter box of ``family`` for a horizon ``T`` [s]: the ranges
    :func:`agriuav_jax.ensemble.montecarlo.sample_profiles` draws from (the spray without its
    refill: a discrete choice the gradient cannot take). **Raises:** ``ValueError`` for ``mixed`` or
    an unknown family."""
    fc, pay = config, (config.min_payload, config.m_max - config.m_hat)
    boxes = {
        "step": (("step_time", 0.1 * T, 0.7 * T), ("step_size", *pay)),
        "ramp": (
            ("ramp_start", 0.05 * T, 0.3 * T),
            ("ramp_rise", 0.05 * T, 0.2 * T),
            ("ramp_hold", 0.05 * T, 0.2 * T),
            ("ramp_fall", 0.05 * T, 0.2 * T),
            ("ramp_peak", fc.m_hat + fc.min_payload, fc.m_max),
        ),
        "spray": (
            ("spray_fill", *pay),
            ("spray_rate", *fc.spray_rate),
            ("spray_start", 0.0, 0.1 * T),
        ),
        "drop": (("drop_time", 0.1 * T, 0.8 * T), ("drop_payload", *pay)),
    }
    if family not in boxes:
        raise ValueError(
            f"family must be one of {list(_BASE_FAMILIES)} (falsify searches one family's "
            f"parameters), got {family!r}"
        )
    rows = boxes[family]
    return Box(
        family,
        tuple(r[0] for r in rows),
        np.array([r[1] for r in rows], float),
        np.array([r[2] for r in rows], float),
    )


def breakpoints(box: Box, u, up, config: FamilyConfig = FamilyConfig()):
    """Breakpoints ``(times, masses)``, each (..., K_MAX), of the profiles with parameters
    ``u`` (..., P) [SI]; ``up`` (...,) bool: the step's direction (step family only). Where
    the box holds ``airframe_mass`` [kg] (:func:`make_search`'s ``airframe_min``) every mass
    of the profile is shifted by ``airframe_mass − m_hat``: the same payload history on an
    airframe lighter than the controller's m̂ believes."""
    m_hat = config.m_hat
    u = jnp.asarray(u)
    zero = jnp.zeros(u.shape[:-1], u.dtype)
    if box.family == "step":
        t, size = u[..., 0], u[..., 1]
        lo, hi = zero + m_hat, m_hat + size
        m0, m1 = jnp.where(up, lo, hi), jnp.where(up, hi, lo)
        times, masses = [zero, t, t + EVENT_S], [m0, m0, m1]
    elif box.family == "drop":
        t, p = u[..., 0], u[..., 1]
        times, masses = [zero, t, t + EVENT_S], [m_hat + p, m_hat + p, zero + m_hat]
    elif box.family == "ramp":
        t1, rise, hold, fall, peak = (u[..., i] for i in range(5))
        times = [zero, t1, t1 + rise, t1 + rise + hold, t1 + rise + hold + fall]
        masses = [zero + m_hat, zero + m_hat, peak, peak, zero + m_hat]
    else:  # spray
        fill, rate, t0 = u[..., 0], u[..., 1], u[..., 2]
        times, masses = [zero, t0, t0 + fill / rate], [m_hat + fill, m_hat + fill, zero + m_hat]
    if "airframe_mass" in box.names:  # a lighter airframe than the controller's m̂
        shift = u[..., box.names.index("airframe_mass")] - m_hat
        masses = [m + shift for m in masses]
    k = len(times)
    times = times + [times[-1]] * (K_MAX - k)
    masses = masses + [masses[-1]] * (K_MAX - k)
    return jnp.stack(times, axis=-1), jnp.stack(masses, axis=-1)


def _objective_fn(objective: str | None, requirement, tau: float, h: float, params) -> Callable:
    """``f(solution) -> (smooth value to maximise (B,), exact value (B,))``."""
    if requirement is not None:
        from . import stl

        def f(sol):
            sig = stl.signals(sol, params, h)
            return -stl.smooth_robustness(requirement, sig, tau), -stl.robustness(requirement, sig)

        return f
    if objective == "z_rmse":
        return lambda sol: (sol.metrics.rmse[:, 2], sol.metrics.rmse[:, 2])
    if objective == "max_abs_z":
        return lambda sol: (sol.metrics.max_abs_error[:, 2], sol.metrics.max_abs_error[:, 2])
    raise ValueError(f"objective must be one of {list(OBJECTIVES)}, got {objective!r}")


@dataclasses.dataclass(frozen=True)
class Search:
    """The compiled objective of a falsification, the gains an argument (so a tuner can
    call it at every step without recompiling).

    - ``value(gains, s) -> (smooth (K,), exact (K,))``: the objective of the K starts at
      normalised parameters ``s`` (K, P) in [0, 1];
    - ``value_and_grad(gains, s) -> ((smooth, exact), d smooth / d s (K, P))``: forward
      mode, one tangent per parameter, all starts at once;
    - ``box``, ``up`` (K,) (the step's direction per start), ``keys`` (one noise
      realisation, ``jax.random.key(0)``, for every start), ``dtype``.
    """

    box: Box
    up: jax.Array
    keys: jax.Array
    dtype: object
    value: Callable
    value_and_grad: Callable
    family_config: FamilyConfig

    def profiles(self, s):
        """Breakpoints ``(times, masses)`` (K, K_MAX) of the starts at ``s`` (K, P)."""
        return breakpoints(self.box, self.box.to_params(s), self.up, self.family_config)

    def measure(self, gains: Gains, s, repeat: int = 3):
        """The cost of a value-and-gradient in values (≥ 1), measured at ``s`` (K, P): both
        compiled and run once, then each timed ``repeat`` times, interleaved, and the best
        times compared (what the budget charges; the best of a few, as benchmarks time, so
        that a moment of another process's load does not set the price).
        **Returns:** ``(cost, value_and_grad(gains, s))``."""
        s = jnp.asarray(s, self.dtype)
        jax.block_until_ready(self.value(gains, s))
        out = jax.block_until_ready(self.value_and_grad(gains, s))
        t_value = t_grad = math.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            jax.block_until_ready(self.value(gains, s))
            t1 = time.perf_counter()
            out = jax.block_until_ready(self.value_and_grad(gains, s))
            t2 = time.perf_counter()
            t_value, t_grad = min(t_value, t1 - t0), min(t_grad, t2 - t1)
        return max(1.0, t_grad / max(t_value, 1e-9)), out


def make_search(
    family: str,
    starts: int,
    *,
    objective: str | None = "z_rmse",
    requirement=None,
    reference=None,
    config: SimConfig = SimConfig(T=50.0, save_every=10),
    conditions: Conditions = IDEAL,
    params: UAVParams = UAVParams(),
    family_config: FamilyConfig = FamilyConfig(),
    tau: float = 0.01,
    wind_speed_max: float = WIND_SPEED_MAX,
    airframe_min: float | None = None,
) -> Search:
    """The :class:`Search` of ``family``'s box over ``config.T`` with ``starts`` starts
    (arguments as :func:`falsify`), with the airframe mass in [``airframe_min``, m_hat]
    appended where ``airframe_min`` is below m_hat, and the mean wind's speed and heading
    last where ``conditions`` have wind. **Raises:** ``ValueError`` for a bad family or
    objective, a ``wind_speed_max`` outside [0, 30] m/s or an ``airframe_min`` outside
    (0, m_hat] kg."""
    from ..model.reference import Helix

    box = family_box(family, config.T, family_config)
    if airframe_min is not None:
        m_hat = family_config.m_hat
        if not (math.isfinite(airframe_min) and 0.0 < airframe_min <= m_hat):
            raise ValueError(
                f"airframe_min must lie in (0, m_hat = {m_hat:g}] kg, got {airframe_min!r}"
            )
        if airframe_min < m_hat:
            box = Box(
                box.family,
                box.names + ("airframe_mass",),
                np.concatenate([box.lo, [airframe_min]]),
                np.concatenate([box.hi, [m_hat]]),
            )
    windy = conditions.wind.on
    if windy:
        if not (math.isfinite(wind_speed_max) and 0.0 <= wind_speed_max <= 30.0):
            raise ValueError(f"wind_speed_max must lie in [0, 30] m/s, got {wind_speed_max!r}")
        box = Box(
            box.family,
            box.names + ("wind_speed", "wind_heading"),
            np.concatenate([box.lo, [0.0, 0.0]]),
            np.concatenate([box.hi, [wind_speed_max, 2.0 * math.pi]]),
        )
    f_obj = _objective_fn(objective, requirement, tau, config.dt * config.save_every, params)
    reference = reference or Helix()
    dtype = jnp.result_type(float)
    x0 = initial_state(reference, dtype)
    key_data = jax.random.key_data(jax.random.key(0))  # one noise realisation, every start
    keys = jax.random.wrap_key_data(jnp.broadcast_to(key_data, (starts, *key_data.shape)))
    up = jnp.asarray(np.arange(starts) % 2 == 0)  # steps alternate up and down
    P = len(box.names)

    def rollout(gains, s):
        u = box.to_params(s)
        times, masses = breakpoints(box, u, up, family_config)
        if not windy:
            sol = batch_rollout(
                params, gains, MassProfile(times, masses), reference, x0, config, conditions, keys
            )
            return f_obj(sol)

        sol = batch_rollout_in_winds(  # each start under its own mean wind
            params,
            gains,
            MassProfile(times, masses),
            reference,
            x0,
            config,
            conditions,
            keys,
            u[:, -2:],
        )
        return f_obj(sol)

    @jax.jit
    def value_and_grad(gains, s):
        basis = jnp.eye(P, dtype=s.dtype)[:, None, :] * jnp.ones_like(s)[None]  # (P, K, P)
        # one jvp per parameter direction, all starts at once (each start's objective
        # depends on its own parameters only); the primal comes with each
        (smooth, exact), (tangent, _) = jax.vmap(
            lambda v: jax.jvp(lambda s_: rollout(gains, s_), (s,), (v,))
        )(basis)
        return (smooth[0], exact[0]), tangent.T  # (K,), (K,), (K, P)

    return Search(box, up, keys, dtype, jax.jit(rollout), value_and_grad, family_config)


class Ascent:
    """Multi-start projected gradient ascent in a :class:`Search`'s normalised box: the
    state of every start (numpy), advanced by :meth:`step`.

    Each start moves ``eta`` along its normalised gradient, clipped to [0, 1] (so the
    bounds always hold); a move that raises the smooth objective is kept and its step grows
    1.5× (up to 0.5), else the start stays and its step halves. ``best_s`` and
    ``best_exact`` (K,) keep each start's largest exact value.
    """

    def __init__(self, search: Search, gains: Gains, s, first=None, grad=None, step=0.1):
        self.search = search
        if first is None:
            first, grad = search.value_and_grad(gains, jnp.asarray(s, search.dtype))
        smooth, exact = (np.asarray(x) for x in first)
        self.s = np.asarray(s, float)
        self.smooth, self.grad = smooth, np.asarray(grad)
        self.eta = np.full(len(self.s), float(step))
        self.best_s, self.best_exact = self.s.copy(), exact

    @property
    def best(self) -> float:
        """The largest exact value found so far."""
        return float(np.nanmax(self.best_exact))

    def step(self, gains: Gains) -> None:
        """One ascent iteration of every start (one value-and-gradient of all starts)."""
        g = np.nan_to_num(self.grad)
        norm = np.linalg.norm(g, axis=1, keepdims=True)
        d = np.where(norm > 0, g / np.maximum(norm, 1e-30), 0.0)
        cand = np.clip(self.s + self.eta[:, None] * d, 0.0, 1.0)
        (smooth, exact), grad = self.search.value_and_grad(
            gains, jnp.asarray(cand, self.search.dtype)
        )
        smooth, exact, grad = np.asarray(smooth), np.asarray(exact), np.asarray(grad)
        better = np.isfinite(smooth) & (smooth > self.smooth)
        self.s = np.where(better[:, None], cand, self.s)
        self.smooth = np.where(better, smooth, self.smooth)
        self.grad = np.where(better[:, None], grad, self.grad)
        self.eta = np.where(better, np.minimum(0.5, self.eta * 1.5), self.eta * 0.5)
        improved = np.isfinite(exact) & ~(exact <= self.best_exact)
        self.best_s = np.where(improved[:, None], cand, self.best_s)
        self.best_exact = np.where(improved, exact, self.best_exact)


def falsify(
    gains: Gains,
    family: str,
    *,
    objective: str | None = "z_rmse",
    requirement=None,
    budget: int = 200,
    starts: int = 8,
    seed: int = 0,
    reference=None,
    config: SimConfig = SimConfig(T=50.0, save_every=10),
    conditions: Conditions = IDEAL,
    params: UAVParams = UAVParams(),
    family_config: FamilyConfig = FamilyConfig(),
    tau: float = 0.01,
    step: float = 0.1,
    progress: Callable[[dict], None] | None = None,
    wind_speed_max: float = WIND_SPEED_MAX,
    airframe_min: float | None = None,
) -> dict:
    """Search ``family``'s parameter box for the payload histories that maximise
    ``objective`` (or most violate the STL ``requirement``) for ``gains``.

    **Arguments:** ``budget`` [rollouts] ≥ the cost of one value of all ``starts``
    (``rollouts_used`` never exceeds it: where one value-and-gradient of all starts costs
    more, the result is the starts' values alone);
    ``seed`` draws the starts (uniform in the box) and, under ``conditions`` with noise,
    every rollout shares the noise of ``jax.random.key(0)`` (what ``agriuav simulate``
    uses), so a written profile reproduces; ``tau``: the smooth robustness's temperature;
    ``step``: the first step length in normalised coordinates; ``wind_speed_max`` [m/s]:
    the top of the searched mean wind speed (conditions with wind only); ``airframe_min``
    [kg]: also search the airframe's mass in [``airframe_min``, m_hat] (default: the
    airframe is m_hat, as in the Monte-Carlo families), the controller still believing
    m_hat (SPEC §6: the position loop uses m̂); the certificate's range starts at 0.9 m_hat.

    **Returns:** a dict: ``values`` (K,) the best value of each start, worst first, with
    ``params`` (K dicts, SI units), ``times``/``masses`` (K, K_MAX) their breakpoints,
    ``up`` (K,), ``robustness`` (the exact robustness of each, requirement only),
    ``conditions`` (K :class:`Conditions`, each with its worst case's mean wind; conditions
    with wind only), ``trace``
    (per iteration: rollouts used, best value so far), ``rollouts_used``, ``grad_cost`` (a
    value-and-gradient in rollouts, measured), ``wall_s``.

    **Raises:** ``ValueError`` for a bad family, objective, budget or start count.
    """

    if not (isinstance(starts, int) and starts >= 1):
        raise ValueError(f"starts must be an integer >= 1, got {starts!r}")
    if not (isinstance(budget, int) and budget >= starts):
        raise ValueError(
            f"budget must be an integer >= starts ({starts}) [rollouts], got {budget!r}"
        )
    if not (math.isfinite(tau) and tau > 0):
        raise ValueError(f"tau must be > 0, got {tau!r}")
    search = make_search(
        family,
        starts,
        objective=objective,
        requirement=requirement,
        reference=reference,
        config=config,
        conditions=conditions,
        params=params,
        family_config=family_config,
        tau=tau,
        wind_speed_max=wind_speed_max,
        airframe_min=airframe_min,
    )
    box, up, P, dtype = search.box, search.up, len(search.box.names), search.dtype
    rng = np.random.default_rng(seed)

    t_start = time.perf_counter()
    s = jnp.asarray(rng.uniform(size=(starts, P)), dtype)
    grad_cost, (first, grad) = search.measure(gains, s)
    # the starts' values and gradients, at their measured price; where that price is
    # beyond the budget (a loaded machine can raise it), the starts' values alone, a
    # random search of ``starts`` rollouts, and no gradient step
    used = float(starts * grad_cost) if starts * grad_cost <= budget else float(starts)
    asc = Ascent(search, gains, s, first, grad, step)
    trace = [{"rollouts": used, "best": asc.best}]
    while used + starts * grad_cost <= budget:
        asc.step(gains)
        used += starts * grad_cost
        trace.append({"rollouts": used, "best": asc.best})
        if progress is not None:
            progress(trace[-1])
        if np.all(asc.eta < 1e-4):
            break
    best_s, best_exact = asc.best_s, asc.best_exact
    order = np.argsort(-np.nan_to_num(best_exact, nan=-np.inf))
    u = np.asarray(box.to_params(best_s))[order]
    times, masses = breakpoints(
        box, jnp.asarray(u), jnp.asarray(np.asarray(up)[order]), family_config
    )
    out = {
        "family": family,
        "objective": objective if requirement is None else "requirement",
        "values": best_exact[order].tolist(),
        "params": [dict(zip(box.names, map(float, row), strict=True)) for row in u],
        "up": np.asarray(up)[order].tolist(),
        "times": np.asarray(times).tolist(),
        "masses": np.asarray(masses).tolist(),
        "trace": trace,
        "rollouts_used": used,
        "grad_cost": grad_cost,
        "wall_s": time.perf_counter() - t_start,
        "bounds": {
            n: [float(a), float(b)] for n, a, b in zip(box.names, box.lo, box.hi, strict=True)
        },
    }
    if requirement is not None:
        out["robustness"] = [-v for v in out["values"]]
    if conditions.wind.on:  # each worst case's conditions: its own mean wind
        out["conditions"] = [with_mean_wind(conditions, row[-2], row[-1]) for row in u]
    return out
