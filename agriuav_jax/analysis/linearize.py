"""The exact discrete-time closed loop of the simulator, linearised at a hover trim.

The map is the simulator's own step (:func:`agriuav_jax.sim.rollout.make_stepper`: plant,
motor lag, both controllers, sensors, estimator, delays and multi-rate holds), in Euler
coordinates, with noise and turbulence off (the mean wind and gusts stay), composed over
one hyperperiod of the loops (``H`` steps, the least common multiple of the loop and fix
periods). Its state ``z`` is every floating-point number the step carries forward (plant
state, integrals, held commands, sensor and estimator states, rotor speeds); the metrics'
accumulators are outputs, not state.

- :func:`closed_loop` returns the hyperperiod map ``Φ(z)`` and its state names.
- :func:`trim` finds the fixed point ``Φ(z*) = z*`` at a constant mass by Newton's method
  from the hover guess (the fixed point exists whether or not it is stable).
- :func:`jacobian` is ``∂Φ/∂z`` at the trim by ``jax.jacfwd``; its eigenvalues say whether
  the vehicle returns to hover and how fast: spectral radius ρ, decay rate ``−ln ρ / T_h``.
- ``wrench_map`` breaks the loop at the plant input (the four wrench channels U1, τx, τy,
  τz): :mod:`agriuav_jax.analysis.certificate` scales a channel there for gain margins, and
  overrides it for the loop transfer of the disk margins.

Everything is a JAX function of the gains, so a decay rate has an exact gradient.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from ..field.conditions import IDEAL, Conditions, schedule
from ..flight import controller_of, get_controller
from ..flight.base import LoopTiming
from ..flight.laws import Gains
from ..model.mass import MassProfile
from ..model.params import UAVParams
from ..model.payload import PART_STATES
from ..sim.metrics import MetricsConfig
from ..sim.rollout import SimConfig, initial_state, make_stepper

__all__ = [
    "ClosedLoop",
    "analysis_conditions",
    "hyperperiod",
    "closed_loop",
    "trim",
    "jacobian",
    "input_matrix",
    "trim_wrench",
    "next_speeds",
    "channel_radius",
    "decay_rate",
    "lifted_matrices",
    "lifted_sensitivity",
    "disk_margin_at",
    "CHANNELS",
]

#: The wrench channels where the loop is broken (plant input), in mixer order.
CHANNELS = ("U1", "tau_x", "tau_y", "tau_z")


class ClosedLoop(NamedTuple):
    """The hyperperiod map of the closed loop (:func:`closed_loop`).

    - ``phi(z, mass, gains, scale, brk, offset) -> z'``: ``H`` simulator steps from step 0;
      ``z`` (n,) float, ``mass`` [kg], ``gains`` a :class:`Gains`; at the plant input the
      wrench channel j receives ``offset[j] + scale[j] (u_j − offset[j])`` of the
      controllers' wanted wrench u (a gain on the deviation from the operating point), or
      ``offset[j]`` where ``brk[j]`` is 1 (the loop broken there). Nominal: ``scale`` ones,
      ``brk`` zeros. Jitted: every mass, gain set and perturbation runs one compiled program.
    - ``guess(mass, gains) -> z0`` (n,): the hover guess (position at the reference, level,
      at rest, hover speeds for the mass, integrals that carry its weight).
    - ``names``: n state names (``state.vx``, ``ctrl.pos_integral.z``, ``field.est.P[4]``
      ...); ``period`` T_h = H dt [s]; ``steps`` H.
    - ``lifted(z, mass, gains, w) -> (z', u)``: the lifted loop at the plant input, for the
      margins of a periodic loop (:func:`lifted_sensitivity`). The hyperperiod holds
      N = H / ``update_every`` updates of the wrench (the attitude loop's rate); ``w``
      (N, 4) [N, N m] is added to the controllers' wanted wrench at each update, ``u``
      (N, 4) is the wrench the mixer then produces (``M ω²`` of the commanded speeds).
    """

    phi: Callable
    guess: Callable
    names: list[str]
    period: float
    steps: int
    lifted: Callable
    update_every: int


def analysis_conditions(cond: Conditions) -> Conditions:
    """``cond`` with sensor noise and turbulence off (what the linearisation sees); the mean
    wind, gusts, rates, delays, estimator and motor lag stay."""
    wind = dataclasses.replace(cond.wind, turbulence="none")
    wind = dataclasses.replace(
        wind,
        on=bool(wind.gusts) or any(float(x) != 0.0 for x in np.ravel(wind.mean)),
    )
    return dataclasses.replace(cond, noise=False, wind=wind)


def hyperperiod(cond: Conditions, dt: float) -> int:
    """Steps of one period of every loop and the GNSS fixes together (their lcm)."""
    s = schedule(cond, dt)
    return math.lcm(s.position, s.attitude, s.gnss)


_STATE = ("x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r")


def _names(tree) -> list[str]:
    """A name per element of the flattened state: ``state.vx``, ``ctrl.pos_integral.z``,
    ``field.est.P[4]`` ..."""
    out = []
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        base = ".".join(
            str(getattr(k, "name", getattr(k, "key", getattr(k, "idx", k)))) for k in path
        )
        n = int(np.size(leaf))
        if base == "state" and n == len(_STATE):
            out += [f"state.{s}" for s in _STATE]
        elif base == "payload" and n == len(PART_STATES):
            out += [f"payload.{s}" for s in PART_STATES]
        elif base == "payload" and n % len(PART_STATES) == 0:  # several parts, in order
            k = n // len(PART_STATES)
            out += [f"payload[{i}].{s}" for i in range(k) for s in PART_STATES]
        elif n == 1:
            out.append(base)
        elif n == 3:
            out += [f"{base}.{a}" for a in "xyz"]
        else:
            out += [f"{base}[{i}]" for i in range(n)]
    return out


def closed_loop(
    *,
    conditions: Conditions = IDEAL,
    params: UAVParams = UAVParams(),
    reference=None,
    dt: float = 1e-3,
    periods: int = 1,
    controller: str = "paper",
    gains=None,
) -> ClosedLoop:
    """The hyperperiod map of the closed loop under ``conditions`` (noise and turbulence
    removed, :func:`analysis_conditions`), hovering at ``reference`` (default ``Hover()``)
    at constant mass, integration step ``dt`` [s], composed over ``periods`` hyperperiods
    (default 1; more only to check that lifting a loop does not change its margins), with
    the registered ``controller`` (its state, estimators included, is part of ``z``; the
    loop's functions then take that controller's parameters as ``gains``). ``gains``: a
    parameter set whose controller and pytree structure the loop takes instead (a
    controller's state can depend on which optional parameters it has, e.g. ``se3``'s
    integral exists only with ``ki_pos``); its values do not matter.
    Cached: one compiled program per setting.

    **Raises:** ``ValueError`` for conditions whose rates do not fit ``dt``.
    """
    from ..model.reference import Hover

    if not (isinstance(periods, int) and periods >= 1):
        raise ValueError(f"periods must be an integer >= 1, got {periods!r}")
    fsw = get_controller(controller) if gains is None else controller_of(gains)
    seed = fsw.seed(Gains(jnp.zeros((3, 9)), jnp.zeros((8, 3, 9))))
    probe = _Probe.of(seed if gains is None else gains, fallback=seed)
    cond = analysis_conditions(conditions)
    return _closed_loop(cond, params, reference or Hover(), dt, periods, fsw, probe)


class _Probe:
    """A parameter set that keys the cache by its structure and shapes only."""

    def __init__(self, key, gains):
        self.key, self.gains = key, gains

    @classmethod
    def of(cls, gains, fallback=None):
        """The probe of ``gains`` (their values copied; under a transformation, where they
        are traced, ``fallback``'s, which must have the same structure)."""
        leaves, tree = jax.tree.flatten(gains)
        key = (tree, tuple(jnp.shape(x) for x in leaves))
        if any(isinstance(x, jax.core.Tracer) for x in leaves):
            if fallback is None or cls.of(fallback).key != key:
                raise ValueError(
                    "closed_loop(gains=...) needs concrete parameters (or pass the loop)"
                )
            return cls.of(fallback)
        return cls(key, jax.tree.map(np.asarray, gains))

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, _Probe) and self.key == other.key


#: The closed loop's map is the loop's own, not the simulator's divergence guard: a rollout
#: judged diverged (position error beyond ``max_position_error``, tilt beyond ``max_tilt``)
#: is frozen, and every frozen state would be a fixed point of Φ with Φ' = I, a "trim"
#: thousands of metres from the reference that Newton's method can walk into (px4 at 2.8 kg
#: on the paper airframe did: z = −3057 m). Only a non-finite state is still frozen.
_NO_FREEZE = MetricsConfig(max_position_error=math.inf, max_tilt=math.pi * (1.0 - 1e-9))


@functools.lru_cache(maxsize=32)
def _closed_loop(cond, params, reference, dt, periods, fsw, probe: _Probe) -> ClosedLoop:
    from ..model.dynamics import mixer_matrix

    H = hyperperiod(cond, dt) * periods
    sched = schedule(cond, dt)
    every = sched.attitude if not cond.ideal else 1
    timing = LoopTiming(sched.position * dt, sched.position // sched.attitude)
    config = SimConfig(
        T=H * dt, dt=dt, save_every=H, attitude="euler", checkpoint=False, metrics=_NO_FREEZE
    )
    mixer = jnp.asarray(mixer_matrix(params))

    def carry(mass, gains, scale, brk=None, offset=None, inject=None):
        dtype = jnp.result_type(float)
        mass = jnp.asarray(mass, dtype)
        prof = MassProfile(jnp.zeros((2,), dtype), jnp.stack([mass, mass]))
        st = make_stepper(
            params,
            gains,
            prof.times,
            prof.masses,
            reference,
            initial_state(reference, dtype),
            config,
            cond,
            jax.random.key(0),
            _wrench_map(scale, brk, offset, inject, H),
        )
        return st

    def guess_tree(mass, gains):
        st = carry(mass, gains, jnp.ones(4))
        c0 = st.carry0
        dtype = c0.state.dtype
        # speeds that carry the mass, a controller state that asks for that thrust
        hover = jnp.sqrt(mass * params.g / (4.0 * params.b)).astype(dtype)
        c0 = c0._replace(
            ctrl=fsw.trim_guess(gains, params, mass, c0.ctrl, timing),
            speeds=jnp.full((4,), hover, dtype),
        )
        f = c0.field
        if f.hold is not None:
            f = f._replace(hold=(fsw.hover_setpoint(gains, params, mass, (), dtype), f.hold[1]))
        if f.rotor is not None:
            f = f._replace(rotor=jnp.full((4,), hover, dtype))
        return c0._replace(field=f)

    def dynamic(c):
        return _split(c._replace(k=None, acc=None))

    floats0, _ = dynamic(guess_tree(1.0, probe.gains))
    _, unravel = ravel_pytree(floats0)

    def guess(mass, gains):
        return ravel_pytree(dynamic(guess_tree(mass, gains))[0])[0]

    def phi(z, mass, gains, scale, brk=None, offset=None):
        st = carry(mass, gains, scale, brk, offset)
        c0 = st.carry0  # its non-float leaves, step 0 and empty metrics; z holds the rest
        c = _join(unravel(z), dynamic(c0)[1])._replace(k=c0.k, acc=c0.acc)
        c, _ = jax.lax.scan(st.step, c, None, length=H)
        return ravel_pytree(dynamic(c)[0])[0]

    def lifted(z, mass, gains, w):
        inject = jnp.zeros((H, 4), w.dtype).at[::every].set(w)
        st = carry(mass, gains, jnp.ones(4), inject=inject)
        c0 = st.carry0
        c = _join(unravel(z), dynamic(c0)[1])._replace(k=c0.k, acc=c0.acc)

        def step(c, _):
            c, _ = st.step(c, None)
            return c, c.speeds  # the speeds commanded over the step just taken

        c, speeds = jax.lax.scan(step, c, None, length=H)
        u = (mixer @ (speeds[::every] ** 2).T).T  # (N, 4) at the updates
        return ravel_pytree(dynamic(c)[0])[0], u

    return ClosedLoop(
        phi=jax.jit(phi),
        guess=jax.jit(guess),
        names=_names(floats0),
        period=H * dt,
        steps=H,
        lifted=jax.jit(lifted),
        update_every=every,
    )


def _wrench_map(scale, brk, offset, inject=None, H=1):
    """``(u, k) ↦ offset + scale ⊙ (u − offset)``, or ``offset`` where ``brk``: a gain on
    each channel's deviation from the operating point ``offset``, or the loop broken there;
    plus ``inject[k mod H]`` (H, 4) when given."""

    def wrench(u, k):
        if brk is None:
            out = u * scale
        else:
            out = jnp.where(brk > 0, offset, offset + scale * (u - offset))
        return out if inject is None else out + inject[k % H]

    return wrench


def _split(tree):
    """Floating leaves (the state) and the rest (booleans), as two trees of one structure."""
    is_float = lambda x: jnp.issubdtype(jnp.result_type(x), jnp.floating)  # noqa: E731
    floats = jax.tree.map(lambda x: x if is_float(x) else None, tree)
    rest = jax.tree.map(lambda x: None if is_float(x) else x, tree)
    return floats, rest


def _join(floats, rest):
    return jax.tree.map(
        lambda a, b: a if b is None else b, floats, rest, is_leaf=lambda x: x is None
    )


def trim(
    loop: ClosedLoop, mass, gains: Gains, scale=None, iterations: int = 30
) -> tuple[jax.Array, jax.Array]:
    """The fixed point ``Φ(z*) = z*`` at ``mass`` [kg] near the hover guess, by Newton's
    method (least-squares steps, so a neutral direction does not stop it), at most
    ``iterations`` steps, fewer once the residual is at rounding level (most trims take
    3–6; px4 with its hover-thrust estimate on its bound, whose test-ratio filter starts
    far from its fixed value, about 15). **Returns:**
    ``(z*, residual)`` with the residual ``max |Φ(z*) − z*|``."""
    scale = jnp.ones(4) if scale is None else jnp.asarray(scale)
    z = loop.guess(mass, gains)
    eye = jnp.eye(z.shape[0], dtype=z.dtype)
    r = loop.phi(z, mass, gains, scale) - z
    for _ in range(iterations):
        concrete = not isinstance(r, jax.core.Tracer)
        if concrete and float(jnp.max(jnp.abs(r))) <= 1e-13 * float(jnp.max(jnp.abs(z))):
            break  # converged to rounding (not under a transformation: the steps unroll there)
        J = jacobian(loop, z, mass, gains, scale)
        dz = jnp.linalg.lstsq(J - eye, r)[0]
        if not concrete:
            z = z - dz
            r = loop.phi(z, mass, gains, scale) - z
            continue
        z, r = _backtrack(loop, z, r, dz, mass, gains, scale)
    return z, jnp.max(jnp.abs(r))


def _backtrack(loop: ClosedLoop, z, r, dz, mass, gains: Gains, scale, halvings: int = 30):
    """Newton's step ``z − t dz`` with ``t`` halved from 1 until the residual falls (a
    saturation or a neutral direction can make the full step overshoot far; near the
    fixed point the full step is taken and the convergence stays quadratic); the last
    step tried where none lowers it. **Returns:** ``(z, Φ(z) − z)``."""
    now, t = float(jnp.max(jnp.abs(r))), 1.0
    for _ in range(halvings):
        z_try = z - t * dz
        r_try = loop.phi(z_try, mass, gains, scale) - z_try
        if float(jnp.max(jnp.abs(r_try))) < now:
            break
        t *= 0.5
    return z_try, r_try


def jacobian(loop: ClosedLoop, z, mass, gains: Gains, scale=None, brk=None, offset=None):
    """``∂Φ/∂z`` (n, n) at ``z``: the closed loop's one-hyperperiod transition matrix (with
    the plant-input perturbation of :class:`ClosedLoop`)."""
    scale = jnp.ones(4) if scale is None else jnp.asarray(scale)
    if brk is None:
        return _jac(loop.phi)(z, mass, gains, scale)
    return _jac(loop.phi)(z, mass, gains, scale, jnp.asarray(brk), jnp.asarray(offset))


@functools.lru_cache(maxsize=32)
def _jac(phi, argnums=0):
    return jax.jit(jax.jacfwd(phi, argnums=argnums))


def input_matrix(loop: ClosedLoop, z, mass, gains: Gains, brk, offset) -> jax.Array:
    """``∂Φ/∂offset`` (n, 4): how the broken channels' inputs move the state."""
    return _jac(loop.phi, 5)(z, mass, gains, jnp.ones(4), jnp.asarray(brk), jnp.asarray(offset))


def next_speeds(loop: ClosedLoop, z, mass, gains: Gains) -> tuple[list[int], np.ndarray]:
    """The indices of the held rotor-speed commands in ``z`` and the speeds (4,) [rad/s] the
    step from ``z`` commands."""
    idx = [loop.names.index(f"speeds[{k}]") for k in range(4)]
    return idx, np.asarray(loop.phi(z, mass, gains, jnp.ones(4)))[idx]


def trim_wrench(loop: ClosedLoop, z, mass, gains: Gains, params: UAVParams = UAVParams()):
    """The wrench (4,) [N, N m] the mixer receives at the trim ``z`` (``M ω²`` of the rotor
    speeds the next step commands): a JAX function of ``z`` and the gains."""
    from ..model.dynamics import mixer_matrix

    idx = jnp.asarray([loop.names.index(f"speeds[{k}]") for k in range(4)])
    speeds = loop.phi(z, mass, gains, jnp.ones(4))[idx]
    return jnp.asarray(mixer_matrix(params)) @ speeds**2


def channel_radius(loop: ClosedLoop, z, mass, gains: Gains, offset, channel: int, factor: float):
    """Spectral radius of the hyperperiod matrix at ``z`` with wrench ``channel``'s deviation
    from the trim wrench ``offset`` (4,) multiplied by ``factor`` (a gain at the plant input)."""
    scale = np.ones(4)
    scale[channel] = factor
    A = np.asarray(jacobian(loop, z, mass, gains, scale, np.zeros(4), jnp.asarray(offset)))
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def decay_rate(gains: Gains, mass, loop: ClosedLoop | None = None) -> jax.Array:
    """``−ln ρ(∂Φ/∂z) / T_h`` [1/s] at the hover trim with ``mass`` [kg] (default loop:
    the ideal plant), negative when the closed loop is unstable: a differentiable function
    of the gains, with an exact gradient.

    The trim is found by Newton's method without derivatives; one more Newton step from it,
    differentiated, carries the trim's dependence on the gains (:func:`_trim_step`).
    Forward mode (``jax.jacfwd``) is the quicker here for a few tuned parameters.
    """
    loop = closed_loop(gains=gains) if loop is None else loop
    return -jnp.log(jnp.max(jnp.abs(_eigenvalues(loop, mass, gains)))) / loop.period


def _eigenvalues(loop: ClosedLoop, mass, gains: Gains) -> jax.Array:
    """The eigenvalues of ``∂Φ/∂z`` at the hover trim with ``mass`` [kg], differentiable in
    the gains (the trim's dependence carried by :func:`_trim_step`)."""
    z = _trim_step(loop, mass, gains)
    return jnp.linalg.eigvals(jacobian(loop, z, mass, gains))


def mode_decay_rate(gains: Gains, mass, loop: ClosedLoop, near: complex) -> jax.Array:
    """``−ln |λ| / T_h`` [1/s] of the eigenvalue ``λ`` of ``∂Φ/∂z`` nearest to ``near`` at
    the hover trim with ``mass`` [kg]: one mode's decay (a payload mode, or the slowest of
    the others: :func:`agriuav_jax.analysis.certificate.split_payload_modes`), differentiable in
    the gains as :func:`decay_rate` is (the choice of the eigenvalue is not differentiated:
    it is the same mode on a neighbourhood of the gains)."""
    lam = _eigenvalues(loop, mass, gains)
    k = jnp.argmin(jnp.abs(jax.lax.stop_gradient(lam) - near))
    return -jnp.log(jnp.abs(lam[k])) / loop.period


def lifted_matrices(loop: ClosedLoop, z, mass, gains: Gains):
    """The realisation ``(A, B, C, D)`` of :func:`lifted_sensitivity` as JAX arrays: a JAX
    function of ``z`` and the gains (channel-major, see there)."""
    w0 = jnp.zeros((loop.steps // loop.update_every, 4), z.dtype)
    f = lambda z, w: loop.lifted(z, mass, gains, w)  # noqa: E731
    (A, B), (C, D) = jax.jacfwd(f, argnums=(0, 1))(z, w0)
    n, N = z.shape[0], w0.shape[0]
    # (.., N, 4) → channel-major (.., 4N)
    B = B.reshape(n, N, 4).transpose(0, 2, 1).reshape(n, 4 * N)
    C = C.reshape(N, 4, n).transpose(1, 0, 2).reshape(4 * N, n)
    D = D.reshape(N, 4, N, 4).transpose(1, 0, 3, 2).reshape(4 * N, 4 * N)
    return A, B, C, D


def lifted_sensitivity(loop: ClosedLoop, z, mass, gains: Gains):
    """The input sensitivity of the lifted loop at the plant input, as a state-space
    realisation over one hyperperiod (numpy, float64).

    Over a hyperperiod the wrench is updated N = H / ``update_every`` times. A wrench ``w``
    (4N,) [N, N m] added to the controllers' wanted wrench at the updates (channel-major:
    index ``j N + i`` is channel j at update i) moves the state and the wrench ``u`` the
    mixer produces::

        z' = A z + B w,   u = C z + D w,   S(ζ) = C (ζ I − A)⁻¹ B + D

    with A (n, n) the closed-loop hyperperiod matrix, B (n, 4N), C (4N, n), D (4N, 4N)
    (identity plus the strictly causal response within the period). S maps the injected
    wrench to the plant's input, ``(I − G)⁻¹`` for G the loop broken there: the lifted
    counterpart of a single-rate loop's ``S = (I + L)⁻¹``; :mod:`agriuav_jax.analysis.margins` takes
    the margins from it, and for a time-invariant loop they equal the usual ones
    (``tests/test_certify.py``).
    """
    return tuple(np.asarray(x) for x in lifted_matrices(loop, z, mass, gains))


def _trim_step(loop: ClosedLoop, mass, gains: Gains):
    """The trim as a function of the gains: Newton's method without derivatives, then one
    differentiated Newton step from it (the implicit function theorem:
    ``dz*/dK = (I − ∂Φ/∂z)⁻¹ ∂Φ/∂K`` at the fixed point)."""
    ones = jnp.ones(4)
    fixed = jax.lax.stop_gradient(gains)
    z0, _ = trim(loop, mass, fixed)
    z0 = jax.lax.stop_gradient(z0)
    eye = jnp.eye(z0.shape[0], dtype=z0.dtype)
    J0 = jacobian(loop, z0, mass, fixed)
    return z0 - jnp.linalg.lstsq(J0 - eye, loop.phi(z0, mass, gains, ones) - z0)[0]


def disk_margin_at(gains: Gains, mass, loop: ClosedLoop, channel: int, omega) -> jax.Array:
    """The balanced loop-at-a-time disk margin α of wrench ``channel`` (0..3) at the
    lifted frequency ``omega`` [rad/s], ``1 / ρ(S_jj(exp(iΩT_h)) − I/2)``, hovering with
    ``mass`` [kg]: a JAX function of the gains with an exact gradient (the trim's
    dependence by :func:`_trim_step`).

    At the frequency where the margin is smallest (found by
    :func:`agriuav_jax.analysis.margins.disk_margin`, held fixed) its gradient is the gradient of
    the disk margin itself (the envelope theorem, while that minimum is unique).
    """
    z = _trim_step(loop, mass, gains)
    A, B, C, D = lifted_matrices(loop, z, mass, gains)
    N = B.shape[1] // 4
    sl = slice(channel * N, (channel + 1) * N)
    zeta = jnp.exp(1j * omega * loop.period)
    eye = jnp.eye(A.shape[0], dtype=complex)
    S = C[sl] @ jnp.linalg.solve(zeta * eye - A, B[:, sl].astype(complex)) + D[sl, sl]
    rho = jnp.max(jnp.abs(jnp.linalg.eigvals(S - 0.5 * jnp.eye(N))))
    return 1.0 / rho
