"""Closed-loop rollouts: plant + PID position loop + T-S fuzzy attitude loop (SPEC §2, §6, §7).

The step is the pipeline of :mod:`agriuav_jax.sim.pipeline` (environment → sense → estimate →
control → allocate → actuate → integrate → record), wired by :func:`make_stepper`.
A rollout is one ``lax.scan`` over fixed steps (RK4 by default, dt = 1 ms, zero-order hold on
the rotor speeds and the mass over each step). It is nested: the outer scan emits one saved
sample every ``save_every`` steps, the inner scan (wrapped in ``jax.checkpoint``) runs those
steps, so reverse-mode memory grows with the number of saved samples, not with the per-step
intermediates. Metrics (SPEC §7) are accumulated at every step in the carry.

Gains, mass profiles, references' numbers and initial states are traced arguments: a new
value does not recompile. :class:`SimConfig` is static.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ..field.conditions import IDEAL, Conditions, Schedule, schedule, with_mean_wind
from ..field.noise import rollout_keys
from ..flight import controller_of
from ..flight.laws import ControllerConfig, Gains
from ..model.dynamics import euler, rk4, state_layout
from ..model.mass import MassProfile, evaluate_kfirst
from ..model.params import UAVParams
from . import pipeline
from .metrics import Accumulator, Metrics, MetricsConfig, finalize, init_accumulator

__all__ = [
    "SimConfig",
    "Solution",
    "initial_state",
    "simulate",
    "simulate_batch",
    "batch_rollout",
    "batch_rollout_in_winds",
    "check_gains_shape",
    "INTEGRATORS",
]

INTEGRATORS = {"rk4": rk4, "euler": euler}


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Static rollout settings (hashable; changing one recompiles).

    - ``T`` [s] horizon, a positive multiple of ``dt``; ``dt`` [s] step (> 0).
    - ``save_every``: keep one sample every ``save_every`` steps (``T/dt`` must be a multiple).
      It is also the checkpoint block length of the reverse pass.
    - ``integrator``: ``"rk4"`` (default) or ``"euler"``.
    - ``attitude``: internal attitude coordinates, ``"quaternion"`` (default: no trigonometric
      calls in the ODE, normalised after each step) or ``"euler"`` (the 12-state of SPEC §2
      integrated as is). Outputs are Euler angles either way (SPEC §2, "Integration").
    - ``control_every``: the controller runs every ``control_every`` steps (ZOH between).
    - ``controller``: :class:`ControllerConfig`; ``metrics``: :class:`MetricsConfig`.
    - ``checkpoint``: rematerialise each block in the reverse pass (memory ∝ samples).
    - ``guidance``: what the flight software does to the reference before its position
      loop (:mod:`agriuav_jax.sim.pipeline.guide`): ``None`` (default) nothing, or a
      :class:`~agriuav_jax.flight.drift_guidance.DriftGuidance` (drift compensation).
    """

    T: float = 50.0
    dt: float = 1e-3
    save_every: int = 10
    integrator: str = "rk4"
    attitude: str = "quaternion"
    control_every: int = 1
    controller: ControllerConfig = ControllerConfig()
    metrics: MetricsConfig = MetricsConfig()
    checkpoint: bool = True
    guidance: object = None

    def __post_init__(self):
        if not (isinstance(self.dt, int | float) and math.isfinite(self.dt) and self.dt > 0.0):
            raise ValueError(f"dt must be a finite number > 0 s, got {self.dt!r}")
        if not (isinstance(self.T, int | float) and math.isfinite(self.T) and self.T > 0.0):
            raise ValueError(f"T must be a finite number > 0 s, got {self.T!r}")
        n = self.T / self.dt
        if abs(n - round(n)) > 1e-6 * max(1.0, n) or round(n) < 1:
            raise ValueError(f"T ({self.T} s) must be a positive multiple of dt ({self.dt} s)")
        if not (isinstance(self.save_every, int) and self.save_every >= 1):
            raise ValueError(f"save_every must be an integer >= 1, got {self.save_every!r}")
        if round(n) % self.save_every:
            raise ValueError(
                f"save_every ({self.save_every}) must divide the number of steps T/dt = {round(n)}"
            )
        if not (isinstance(self.control_every, int) and self.control_every >= 1):
            raise ValueError(f"control_every must be an integer >= 1, got {self.control_every!r}")
        if self.attitude not in ("quaternion", "euler"):
            raise ValueError(f"attitude must be 'quaternion' or 'euler', got {self.attitude!r}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(
                f"integrator must be one of {sorted(INTEGRATORS)}, got {self.integrator!r}"
            )

    @property
    def n_steps(self) -> int:
        """Number of integration steps ``T / dt``."""
        return round(self.T / self.dt)

    @property
    def n_saved(self) -> int:
        """Number of saved samples, both ends included: ``n_steps / save_every + 1``."""
        return self.n_steps // self.save_every + 1


class Solution(NamedTuple):
    """Result of a rollout (leading batch axis under :func:`simulate_batch`).

    - ``t``: (S,) sample times [s], ``0 .. T`` every ``save_every * dt``.
    - ``state``: (S, 12) states (SPEC §2 order); ``ref``: (S, 3) reference positions [m].
    - ``mass``: (S,) true mass [kg]; ``mass_estimate``: (S,) the mass the flight software
      believes [kg] (its online estimate, or m̂ for a controller without one), as a
      position-loop update left it; ``rotor_speeds``: (S, 4) rotor speeds at t [rad/s]:
      under motor lag the rotors' own state, else the command held over the step before t
      (hover at t = 0).
    - ``metrics``: :class:`~agriuav_jax.sim.metrics.Metrics` (SPEC §7).
    - ``final_state``: (12,).
    - ``payload``: (S, 4K) the K moving payload parts' states, ``(ξx, ξy, ξ̇x, ξ̇y)`` [m,
      m/s] each, in the order of ``UAVParams.payload`` (:mod:`agriuav_jax.model.payload`: a
      tank's slosh, a slung load, or :class:`~agriuav_jax.model.payload.Parts` of both) for a
      vehicle with any, else ``None``.
    - ``saturation``: (S,) the share of the ``save_every`` steps before each sample in which
      the allocation was saturated (the request did not fit the rotors; 0 at t = 0): the
      series whose mean is ``metrics.saturation_fraction``.
    """

    t: Array
    state: Array
    ref: Array
    mass: Array
    rotor_speeds: Array
    metrics: Metrics
    final_state: Array
    mass_estimate: Array
    payload: Array | None = None
    saturation: Array | None = None


class _Field(NamedTuple):
    """The carry of the stages besides the plant and the controller (absent parts are
    ``None``: all of them under the paper's ideal conditions)."""

    hold: tuple | None  # (setpoint pytree, saturated (*batch) bool) held between updates
    wind: Array | None  # shape=(5, *batch), Dryden filter states
    sens: object  # field.sensors.SensorState or None
    est: object  # flight.state_estimator.KalmanState or None
    rotor: Array | None  # shape=(4, *batch), rotor speeds under motor lag [rad/s]
    guide: object = None  # flight.drift_guidance.GuidanceState or None


class _Carry(NamedTuple):
    k: Array  # shape=(), dtype=int32, step index
    state: Array  # shape=(n, *batch), the rigid state in the layout's coordinates
    ctrl: object  # the controller's state pytree (flight.Controller.init), batch last
    speeds: Array  # shape=(4, *batch), held rotor speed commands [rad/s]
    acc: Accumulator
    field: _Field
    payload: Array | None = None  # shape=(4K, *batch), K moving payload parts (None: rigid)


def initial_state(reference, dtype=None) -> Array:
    """At rest and level at ``p_ref(0)`` (SPEC §5), (12,)."""
    p0, _, _ = reference(jnp.zeros((), dtype or jnp.result_type(float)))
    return jnp.concatenate([p0, jnp.zeros(9, p0.dtype)])


class Stepper(NamedTuple):
    """The pieces of a rollout (:func:`make_stepper`): its initial carry, the one-step map
    ``step(carry, None) -> (carry, None)``, and the conversions the outputs need."""

    carry0: _Carry
    step: Callable
    to_public: Callable  # internal state -> (12, *batch) Euler state
    applied_speeds: Callable  # carry -> (4, *batch) rotor speeds at its time [rad/s]
    ref_at: Callable  # t -> (p_ref, v_ref, a_ref), each (3, *batch)
    mass_belief: Callable  # carry -> (*batch) the mass the flight software believes [kg]


def make_stepper(
    params: UAVParams,
    gains,
    times: Array,
    masses: Array,
    reference,
    x0: Array,
    config: SimConfig,
    cond: Conditions = IDEAL,
    keys: Array | None = None,
    wrench_map: Callable | None = None,
) -> Stepper:
    """The simulator's closed-loop step, batch last: ``x0`` (12, *batch), ``times``/``masses``
    (K, *batch), gains (any registered controller's parameters,
    :func:`agriuav_jax.flight.controller_of`) shared or with trailing batch axes, ``keys``
    (*batch) PRNG keys (for noise and turbulence).

    One step is the pipeline of :mod:`agriuav_jax.sim.pipeline`: environment → sense →
    estimate → control → allocate (the flight software at its loop rates) → actuate →
    integrate → record. An effect that is off is its stage's identity, so the paper's
    ideal plant is the same pipeline as the field plant. The controller is a
    :class:`~agriuav_jax.flight.Controller`, called through its interface: the stepper
    never branches on which one runs. ``wrench_map(u, k)`` (default none) maps the
    controller's wanted wrench (4, *batch) at step ``k`` (int32 scalar) to the one the mixer
    receives: the point where :mod:`agriuav_jax.analysis.linearize` breaks the loop (and
    injects a step-indexed wrench).
    """
    dtype, batch_shape, dt = x0.dtype, x0.shape[1:], config.dt
    col = (1,) * len(batch_shape)  # reference vectors broadcast against (3, *batch)
    fsw = controller_of(gains)
    layout = state_layout(config.attitude)
    sched = _loop_schedule(cond, config)
    if keys is None:
        keys = jax.random.key(0) if not batch_shape else rollout_keys(0, range(batch_shape[0]))
    # what the controller computes once from its parameters (an LQR's gain matrix)
    gains = fsw.prepare(gains, params, dt * sched.attitude)
    guide = pipeline.make_guidance(config.guidance, params)
    needs_accel = fsw.reads_accel(gains) or guide.reads_accel  # an accelerometer is read

    def ref_at(t):
        return tuple(x.astype(dtype).reshape((3,) + col) for x in reference(t))

    environment = pipeline.make_environment(cond, dt, dtype)
    observe = pipeline.make_observer(params, layout, needs_accel)
    sense = pipeline.make_sensors(
        cond, sched, dt, keys, needs_accel or cond.estimator.kind == "kalman"
    )
    estimate = pipeline.make_estimator(cond, sched, dt)
    allocate = pipeline.make_allocation(params, wrench_map, fsw.allocation_of(gains))
    flight = pipeline.make_flight_software(
        fsw, gains, params, config.controller, sched, dt, sense, estimate, allocate, guide
    )
    actuators = pipeline.make_actuators(cond)
    plant = pipeline.make_plant(params, layout, INTEGRATORS[config.integrator], dt)
    record = pipeline.make_recorder(fsw, params, config.controller, config.metrics, ref_at, dt)

    def applied_speeds(c: _Carry) -> Array:
        return actuators.applied(c.field.rotor, c.speeds)

    def step(c: _Carry, _) -> tuple[_Carry, None]:
        t = c.k.astype(dtype) * dt
        mass = evaluate_kfirst(times, masses, t)  # ZOH over the step (SPEC §2)
        wind, wind_state = environment.step(c.field.wind, keys, c.k, t)
        f = c.field._replace(wind=wind_state)
        truth = observe(c.state, ref_at(t), applied_speeds(c), mass, wind)
        speeds, saturated, sp, ctrl, f = flight.step(c.ctrl, c.speeds, f, truth, c.k)
        acc = record.accumulate(c.acc, t, truth, sp, speeds, saturated)
        x = plant.join(c.state, c.payload)
        ode, z, unpack = actuators.ode(
            lambda x, w: plant.derivative(x, w, mass, wind), speeds, x, f.rotor
        )
        x, rotor = unpack(plant.advance(ode, z))
        new, payload = plant.split(x)
        old = (c.state, f.rotor, c.payload)
        acc, (new, rotor, payload) = record.judge(
            acc, t, truth.tilt_cos, old, (new, rotor, payload)
        )
        return _Carry(c.k + 1, new, ctrl, speeds, acc, f._replace(rotor=rotor), payload), None

    hover = jnp.sqrt(params.m_hat * params.g / (4.0 * params.b))
    hover_speeds = jnp.full((4,) + batch_shape, hover, dtype)
    carry0 = _Carry(
        k=jnp.zeros((), jnp.int32),
        state=layout.to_internal(x0),
        ctrl=fsw.init(gains, params, batch_shape, dtype),
        speeds=hover_speeds,
        acc=init_accumulator(dtype, config.T, batch_shape),
        field=_Field(
            wind=environment.init(keys),
            rotor=actuators.init(hover_speeds),
            **flight.init(x0, batch_shape, dtype),
        ),
        payload=plant.init_payload(batch_shape, dtype),
    )

    def mass_belief(c: _Carry) -> Array:
        belief = fsw.mass_belief(gains, params, c.ctrl)  # (*batch), or shared: a scalar
        return jnp.broadcast_to(jnp.asarray(belief, dtype), batch_shape)

    return Stepper(carry0, step, layout.to_public, applied_speeds, ref_at, mass_belief)


def _loop_schedule(cond: Conditions, config: SimConfig) -> Schedule:
    """The loops' and sensors' step counts: the conditions' (:func:`schedule`), or under
    ideal conditions both loops every ``config.control_every`` steps."""
    if cond.ideal:
        n = config.control_every
        return Schedule(position=n, attitude=n, gnss=1, delay=0, release=0)
    if config.control_every != 1:
        raise ValueError(
            "SimConfig.control_every must be 1 with field conditions: set the loop rates "
            "in the conditions' [rates] instead"
        )
    return schedule(cond, config.dt)


def _rollout(
    params: UAVParams,
    gains: Gains,
    times: Array,
    masses: Array,
    reference,
    x0: Array,
    config: SimConfig,
    cond: Conditions = IDEAL,
    keys: Array | None = None,
) -> Solution:
    """The rollout in the batch-last layout (:func:`make_stepper`); outputs keep it."""
    dtype, dt = x0.dtype, config.dt
    carry0, step, to_public, applied_speeds, ref_at, belief = make_stepper(
        params, gains, times, masses, reference, x0, config, cond, keys
    )

    def block(c: _Carry, _) -> tuple[_Carry, tuple]:
        t = c.k.astype(dtype) * dt
        sample = (
            to_public(c.state),
            evaluate_kfirst(times, masses, t),
            applied_speeds(c),
            belief(c),
            c.payload,
            c.acc.sat_steps,  # saturated steps so far: differenced into the series below
        )
        body = jax.checkpoint(step) if config.checkpoint else step
        run = lambda c0: jax.lax.scan(body, c0, None, length=config.save_every)[0]  # noqa: E731
        if config.checkpoint:
            run = jax.checkpoint(run)
        return run(c), sample

    n_blocks = config.n_steps // config.save_every
    last, (states, masses_s, speeds, beliefs, parts, sat_steps) = jax.lax.scan(
        block, carry0, None, length=n_blocks
    )
    t_s = jnp.arange(config.n_saved, dtype=dtype) * (config.save_every * dt)
    refs = jax.vmap(lambda t: reference(t)[0].astype(dtype))(t_s)  # (S, 3), shared
    t_end = jnp.asarray(config.T, dtype)
    append = lambda xs, x: jnp.concatenate([xs, x[None]])  # noqa: E731
    metrics = finalize(last.acc, config.n_steps, last.state[0:3] - ref_at(t_end)[0], dt)
    final = to_public(last.state)
    return Solution(
        t=t_s,
        state=append(states, final),
        ref=refs,
        mass=append(masses_s, evaluate_kfirst(times, masses, t_end)),
        rotor_speeds=append(speeds, applied_speeds(last)),
        metrics=metrics,
        final_state=final,
        mass_estimate=append(beliefs, belief(last)),
        payload=None if parts is None else append(parts, last.payload),
        saturation=jnp.diff(append(sat_steps, last.acc.sat_steps), axis=0, prepend=0.0)
        / config.save_every,
    )


def _batch_first(sol: Solution, batch: int) -> Solution:
    """Move the trailing batch axis of every output to the front (the public layout)."""
    move = lambda x: jnp.moveaxis(x, -1, 0)  # noqa: E731
    return Solution(
        t=jnp.broadcast_to(sol.t, (batch,) + sol.t.shape),
        state=move(sol.state),
        ref=jnp.broadcast_to(sol.ref, (batch,) + sol.ref.shape),
        mass=move(sol.mass),
        rotor_speeds=move(sol.rotor_speeds),
        metrics=jax.tree.map(move, sol.metrics),
        final_state=move(sol.final_state),
        mass_estimate=move(sol.mass_estimate),
        payload=None if sol.payload is None else move(sol.payload),
        saturation=move(sol.saturation),
    )


@functools.partial(jax.jit, static_argnames=("config",))
def _simulate(params, gains, profile, reference, x0, config, conditions, key):
    return _rollout(
        params, gains, profile.times, profile.masses, reference, x0, config, conditions, key
    )


def batch_rollout(
    params,
    gains,
    profiles,
    reference,
    x0,
    config: SimConfig,
    conditions: Conditions = IDEAL,
    keys: Array | None = None,
) -> Solution:
    """The un-jitted batched rollout (for ``jit``, ``shard_map`` or ``grad`` by the caller).

    Inputs are batch-first (the public layout: ``profiles`` (B, K), ``x0`` (12,) or (B, 12),
    gains shared or (B, ...), ``keys`` (B,) PRNG keys, default those of
    ``rollout_keys(0, range(B))``); the computation runs batch-last (SoA); the returned
    :class:`Solution` is batch-first again. No input checks: see :func:`simulate_batch`.
    """
    batch = profiles.times.shape[0]
    last = lambda x: jnp.moveaxis(x, 0, -1)  # noqa: E731
    if x0.ndim == 1:
        x0 = jnp.broadcast_to(x0[:, None], (12, batch))
    else:
        x0 = last(x0)
    if controller_of(gains).lead_shape(gains):  # per-rollout parameters: batch last
        gains = jax.tree.map(last, gains)
    sol = _rollout(
        params,
        gains,
        last(profiles.times),
        last(profiles.masses),
        reference,
        x0,
        config,
        conditions,
        keys,
    )
    return _batch_first(sol, batch)


def batch_rollout_in_winds(
    params, gains, profiles, reference, x0, config: SimConfig, conditions, keys, wind
) -> Solution:
    """:func:`batch_rollout` with each rollout under its own horizontal mean wind:
    ``wind`` (B, 2) is (speed [m/s], heading [rad] toward, from +x counterclockwise) per
    rollout (:func:`agriuav_jax.field.conditions.with_mean_wind`; the turbulence is advected by
    it). ``gains`` shared, ``x0`` (12,), ``keys`` (B,). Traceable in ``wind`` (the searched
    mean wind of :mod:`agriuav_jax.analysis.falsifier` and of min–max tuning)."""

    def one(t_i, m_i, w_i, key):
        cond = with_mean_wind(conditions, w_i[0], w_i[1])
        prof = MassProfile(t_i[None], m_i[None])
        sol = batch_rollout(params, gains, prof, reference, x0, config, cond, key[None])
        return jax.tree.map(lambda x: x[0], sol)

    return jax.vmap(one)(profiles.times, profiles.masses, wind, keys)


_simulate_batch = jax.jit(batch_rollout, static_argnames=("config",))


def _as_gains(gains, dtype):
    """Every leaf of a controller's parameters as an array of ``dtype``."""
    return jax.tree.map(lambda x: jnp.asarray(x, dtype), gains)


def simulate(
    params: UAVParams,
    gains: Gains,
    profile: MassProfile,
    reference,
    x0: Array | None = None,
    *,
    config: SimConfig = SimConfig(),
    conditions: Conditions = IDEAL,
    key: Array | None = None,
) -> Solution:
    """One jitted closed-loop rollout.

    **Arguments:**

    - ``params``: :class:`UAVParams`;
      ``gains``: a registered controller's parameters, which pick the controller
      (:class:`Gains`, ``K_pid`` (3, 9) and ``K_ts`` (8, 3, 9), for the paper's ``paper``;
      :class:`~agriuav_jax.flight.AdaptiveGains` for ``paper-adaptive``; docs/controllers.md).
    - ``profile``: unbatched :class:`MassProfile`; ``reference``: a reference pytree
      (``Helix``, ``Hover``, ``Lawnmower``).
    - ``x0``: (12,) initial state; default at rest at ``p_ref(0)``.
    - ``config``: :class:`SimConfig` (static).
    - ``conditions``: :class:`~agriuav_jax.field.conditions.Conditions` (default ideal: the
      paper's plant); ``key``: the PRNG key of its noise and turbulence (default
      ``jax.random.key(0)``).

    **Returns:** :class:`Solution`. A rollout that diverges is frozen and flagged
    (``metrics.diverged``), never raised.
    **Raises:** ``ValueError`` for bad shapes or conditions whose rates do not fit ``dt``.
    """
    if profile.times.ndim != 1:
        raise ValueError(
            f"simulate takes one mass profile; got times of shape {profile.times.shape}"
        )
    gains, x0 = _checked_inputs(gains, reference, x0, conditions, config)
    key = jax.random.key(0) if key is None else key
    return _simulate(params, gains, profile, reference, x0, config, conditions, key)


def simulate_batch(
    params: UAVParams,
    gains: Gains,
    profiles: MassProfile,
    reference,
    x0: Array | None = None,
    *,
    config: SimConfig = SimConfig(),
    conditions: Conditions = IDEAL,
    keys: Array | None = None,
) -> Solution:
    """:func:`simulate` ``vmap``ped over a batch of mass profiles (B, K).

    ``gains`` (any controller's) may be one set or a batch with a leading axis B on every
    leaf (``K_pid`` (B, 3, 9), ``K_ts`` (B, 8, 3, 9) ...);
    ``x0`` may be (12,) or (B, 12); ``keys`` (B,) PRNG keys of the rollouts' noise
    (default ``rollout_keys(0, range(B))``). **Returns:** a :class:`Solution` with leading
    axis B.
    """
    if profiles.times.ndim != 2:
        raise ValueError(
            f"profiles must be batched (B, K); got times of shape {profiles.times.shape}"
        )
    batch = profiles.times.shape[0]
    gains, x0 = _checked_inputs(gains, reference, x0, conditions, config, batch)
    keys = rollout_keys(0, range(batch)) if keys is None else keys
    return _simulate_batch(params, gains, profiles, reference, x0, config, conditions, keys)


def _checked_inputs(gains, reference, x0, conditions, config, batch: int | None = None):
    """The gains' leaves as arrays of the default float and ``x0`` (default at rest at
    ``p_ref(0)``), checked for one rollout (``batch`` None) or ``batch`` of them, and the
    conditions' rates against ``dt``, before tracing. **Raises:** ``ValueError`` naming the
    field."""
    dtype = jnp.result_type(float)
    x0 = initial_state(reference, dtype) if x0 is None else jnp.asarray(x0, dtype)
    shapes = ((12,),) if batch is None else ((12,), (batch, 12))
    if x0.shape not in shapes:
        raise ValueError(f"x0 must have shape {' or '.join(map(str, shapes))}, got {x0.shape}")
    batched = batch is not None and bool(controller_of(gains).lead_shape(gains))
    check_gains_shape(gains, batched=batched, batch=batch)
    schedule(conditions, config.dt)
    return _as_gains(gains, dtype), x0


def check_gains_shape(gains, *, batched: bool, batch: int | None = None) -> None:
    """Raise ``ValueError`` naming the field unless ``gains`` are a registered controller's
    parameters with its shapes (``K_pid`` (3, 9), ``K_ts`` (8, 3, 9) ...), with a leading
    batch axis of size ``batch`` when ``batched``."""
    controller_of(gains).check(gains, (batch,) if batched else ())
