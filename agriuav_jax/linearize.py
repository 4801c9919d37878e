"""The exact discrete-time closed loop of the simulator, linearised at a hover trim.

The map is the simulator's own step (:func:`agriuav_jax.simulate.make_stepper`: plant,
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
  τz): :mod:`agriuav_jax.certify` scales a channel there for gain margins, and overrides it
  for the loop transfer of the disk margins.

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

from .conditions import IDEAL, Conditions, schedule
from .controllers import Gains
from .mass import MassProfile
from .params import UAVParams
from .simulate import SimConfig, initial_state, make_stepper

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
    """

    phi: Callable
    guess: Callable
    names: list[str]
    period: float
    steps: int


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
) -> ClosedLoop:
    """The hyperperiod map of the closed loop under ``conditions`` (noise and turbulence
    removed, :func:`analysis_conditions`), hovering at ``reference`` (default ``Hover()``)
    at constant mass, integration step ``dt`` [s]. Cached: one compiled program per setting.

    **Raises:** ``ValueError`` for conditions whose rates do not fit ``dt``.
    """
    from .reference import Hover

    return _closed_loop(analysis_conditions(conditions), params, reference or Hover(), dt)


@functools.lru_cache(maxsize=32)
def _closed_loop(cond, params, reference, dt) -> ClosedLoop:
    H = hyperperiod(cond, dt)
    config = SimConfig(T=H * dt, dt=dt, save_every=H, attitude="euler", checkpoint=False)

    def carry(mass, gains, scale, brk=None, offset=None):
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
            _wrench_map(scale, brk, offset),
        )
        return st

    def guess_tree(mass, gains):
        st = carry(mass, gains, jnp.ones(4))
        c0 = st.carry0
        dtype = c0.state.dtype
        # speeds that carry the mass, integrals that ask the controller for that thrust
        hover = jnp.sqrt(mass * params.g / (4.0 * params.b)).astype(dtype)
        a_z = params.g * (mass / params.m_hat - 1.0)
        K_i = jnp.asarray(gains.K_pid)[:, 6:9]
        integral = jnp.linalg.lstsq(K_i, jnp.stack([0.0 * a_z, 0.0 * a_z, a_z]))[0]
        c0 = c0._replace(
            ctrl=c0.ctrl._replace(pos_integral=integral.astype(dtype)),
            speeds=jnp.full((4,), hover, dtype),
        )
        if c0.field is not None:
            f = c0.field
            hold = (jnp.asarray(mass * params.g, dtype), f.hold[1], f.hold[2])
            rotor = None if f.rotor is None else jnp.full((4,), hover, dtype)
            c0 = c0._replace(field=f._replace(hold=hold, rotor=rotor))
        return c0

    def dynamic(c):
        return _split(c._replace(k=None, acc=None))

    probe = guess_tree(1.0, Gains(jnp.zeros((3, 9)), jnp.zeros((8, 3, 9))))
    floats0, _ = dynamic(probe)
    _, unravel = ravel_pytree(floats0)

    def guess(mass, gains):
        return ravel_pytree(dynamic(guess_tree(mass, gains))[0])[0]

    def phi(z, mass, gains, scale, brk=None, offset=None):
        st = carry(mass, gains, scale, brk, offset)
        c0 = st.carry0  # its non-float leaves, step 0 and empty metrics; z holds the rest
        c = _join(unravel(z), dynamic(c0)[1])._replace(k=c0.k, acc=c0.acc)
        c, _ = jax.lax.scan(st.step, c, None, length=H)
        return ravel_pytree(dynamic(c)[0])[0]

    return ClosedLoop(
        phi=jax.jit(phi), guess=jax.jit(guess), names=_names(floats0), period=H * dt, steps=H
    )


def _wrench_map(scale, brk, offset):
    """``u ↦ offset + scale ⊙ (u − offset)``, or ``offset`` where ``brk``: a gain on each
    channel's deviation from the operating point ``offset``, or the loop broken there."""

    def wrench(u):
        if brk is None:
            return u * scale
        return jnp.where(brk > 0, offset, offset + scale * (u - offset))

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
    loop: ClosedLoop, mass, gains: Gains, scale=None, iterations: int = 10
) -> tuple[jax.Array, jax.Array]:
    """The fixed point ``Φ(z*) = z*`` at ``mass`` [kg] near the hover guess, by Newton's
    method (least-squares steps, so a neutral direction does not stop it), at most
    ``iterations`` steps, fewer once the residual is at rounding level. **Returns:**
    ``(z*, residual)`` with the residual ``max |Φ(z*) − z*|``."""
    scale = jnp.ones(4) if scale is None else jnp.asarray(scale)
    z = loop.guess(mass, gains)
    eye = jnp.eye(z.shape[0], dtype=z.dtype)
    for _ in range(iterations):
        r = loop.phi(z, mass, gains, scale) - z
        if not isinstance(r, jax.core.Tracer) and float(jnp.max(jnp.abs(r))) <= 1e-13 * float(
            jnp.max(jnp.abs(z))
        ):
            break  # converged to rounding (not under a transformation: the steps unroll there)
        J = jacobian(loop, z, mass, gains, scale)
        z = z - jnp.linalg.lstsq(J - eye, r)[0]
    return z, jnp.max(jnp.abs(loop.phi(z, mass, gains, scale) - z))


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
    from .dynamics import mixer_matrix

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


def decay_rate(
    gains: Gains,
    mass,
    loop: ClosedLoop | None = None,
    *,
    channel: int | None = None,
    factor=1.0,
    params: UAVParams = UAVParams(),
) -> jax.Array:
    """``−ln ρ(∂Φ/∂z) / T_h`` [1/s] at the hover trim with ``mass`` [kg] (default loop:
    the ideal plant), negative when the closed loop is unstable: a differentiable function
    of the gains, with an exact gradient.

    With ``channel`` (0..3, :data:`CHANNELS`), the wrench channel's deviation from the trim
    wrench is multiplied by ``factor`` at the plant input (as in :func:`channel_radius`): the
    loop keeps a gain margin of ``factor`` on that channel exactly when this is > 0, so a
    margin requirement is a smooth constraint too.

    The trim is found by Newton's method without derivatives; one more Newton step from it,
    differentiated, carries the trim's dependence on the gains (the implicit function
    theorem: ``dz*/dK = (I − ∂Φ/∂z)⁻¹ ∂Φ/∂K`` at the fixed point). Forward mode
    (``jax.jacfwd``) is the quicker here for a few tuned parameters.
    """
    loop = closed_loop() if loop is None else loop
    ones = jnp.ones(4)
    fixed = jax.lax.stop_gradient(gains)
    z0, _ = trim(loop, mass, fixed)
    z0 = jax.lax.stop_gradient(z0)
    eye = jnp.eye(z0.shape[0], dtype=z0.dtype)
    J0 = jacobian(loop, z0, mass, fixed)
    z = z0 - jnp.linalg.lstsq(J0 - eye, loop.phi(z0, mass, gains, ones) - z0)[0]
    if channel is None:
        A = jacobian(loop, z, mass, gains)
    else:
        offset = trim_wrench(loop, z, mass, gains, params)
        A = jacobian(loop, z, mass, gains, ones.at[channel].set(factor), jnp.zeros(4), offset)
    return -jnp.log(jnp.max(jnp.abs(jnp.linalg.eigvals(A)))) / loop.period
