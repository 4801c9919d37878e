"""``lqr`` designed on the model with the payload's states (issue 52 §3): the LQR of the
augmented linearisation and the steady-state Kalman predictor that estimates the states it
cannot measure (docs/controllers.md, "lqr with the slosh states").

**Design model.** The plant of :func:`agriuav_jax.model.payload.with_moving_mass` (the 12-state
rigid body of SPEC §2 and 4 states per moving part, ``(ξx, ξy, ξ̇x, ξ̇y)`` [m, m/s]: a tank's
slosh mass on its paraboloid, issue 21) with the wrench ``w`` as input, linearised at a level
hover at a design mass ``m`` [kg] (the slosh's frequency and moving mass are the fill's,
``m − m̂``), held over the attitude period ``h`` and augmented with the position integral
as :func:`agriuav_jax.flight.lqr.design_model` does. The states are

    z = (e_p, e_v, Θ − Θ_ff, ω, ξ, s)      (15 + 4P,  P moving parts)

and the gain ``K`` (4, 15 + 4P) is ``dlqr`` of ``Q = diag(q_pos, …, q_int, q (per part))``,
``R = diag(r)``: the rigid weights of :class:`~agriuav_jax.flight.lqr.LQRGains` and this
design's ``q``.

**Estimator.** The first 15 states are measured (the flight software's estimates, as plain
``lqr`` reads them); the parts' are not. A predictor on the design model,

    ẑ⁺ = A ẑ + B (w − w₀) + L (y − C ẑ),    C = [I₁₅  0],  w₀ = (m g, 0, 0, 0),

with ``L`` the steady-state Kalman gain for process noise ``diag(noise·1₁₅, process (per
part))`` and measurement noise ``noise·I₁₅`` (the dual ``dlqr``: ``L = dlqr(Aᵀ, Cᵀ, W, V)ᵀ``,
``A − LC`` Schur-stable), differentiable in every weight like ``K``. The law applies
``w = w_ff − K (y, ŝ)``: the measured states as they are and the parts' estimate. On the
design model the loop's eigenvalues are those of ``A − BK`` and of ``A − LC``
(separation), which the tests check on the simulator's own linearised loop.

**Schedule.** One design holds only near its fill (docs/controllers.md). With several design
masses ``masses`` (ascending) the designs are made at each, and ``K``, ``A``, ``B``, ``L``
and ``w₀`` are interpolated linearly in the mass the controller believes (its mass
estimator's estimate; clipped to the grid): a gain schedule on the fill. At a grid mass the
loop is that mass's design exactly.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..model.dynamics import mixer_inverse, state_layout
from ..model.params import UAVParams
from ..model.payload import n_states, with_moving_mass
from ._fields import array_field, check_keys, check_shape

__all__ = [
    "SloshDesign",
    "check_masses",
    "augmented_model",
    "schedule_weights",
    "scheduled",
    "weights",
    "measured",
    "check",
    "slosh_design_dict",
    "slosh_field",
]

#: Rows of ``z`` that are measured (``e_p, e_v, Θ − Θ_ff, ω, ξ``): plain ``lqr``'s states.
measured = 15

_FIELDS = {"q": 4, "process": 4, "noise": 1}


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class SloshDesign:
    """The augmented design's parameters (``LQRGains.slosh``), each entry > 0:

    - ``masses`` [kg]: the total masses the model is designed at (static, ascending, each
      above ``m̂``: a tank with liquid; its fill sets the slosh's frequency and moving mass);
      one mass: a fixed design; several: scheduled on the mass estimate (module docstring),
      which needs the gains' ``estimator``;
    - ``q`` (4,): the weights of each part's ``(ξx, ξy, ξ̇x, ξ̇y)`` [1/m², s²/m²];
    - ``process`` (4,): the predictor's process-noise variances of the same states
      [m², m²/s²] per attitude period;
    - ``noise`` (1,): the variance of the measured states' noise, and the rigid states'
      process noise (the rigid model trusted as the measurement).

    The seed (:meth:`seed`): Bryson's 5 cm and 0.2 m/s for ``q``; the process noise of the
    displacement 1e-4 of the measurement's, of the velocity 1e-2 (the liquid is pushed by
    forces the model does not know: the velocity is where they enter)."""

    #: The weights the tuner's ``log`` parametrization scales (``tuning.parametrization``).
    LOG_FIELDS = ("q", "process", "noise")

    masses: tuple = dataclasses.field(metadata=dict(static=True))
    q: Array = dataclasses.field(default_factory=lambda: jnp.array([400.0, 400.0, 25.0, 25.0]))
    process: Array = dataclasses.field(default_factory=lambda: jnp.array([1e-8, 1e-8, 1e-6, 1e-6]))
    noise: Array = dataclasses.field(default_factory=lambda: jnp.array([1e-4]))

    @classmethod
    def seed(cls, *masses: float) -> SloshDesign:
        """The seed weights at the design masses ``masses`` [kg]."""
        return cls(masses=tuple(float(m) for m in masses))


def check_masses(uav: UAVParams, masses: tuple) -> None:
    """**Raises:** ``ValueError`` naming ``slosh.masses`` unless they ascend above ``m̂``
    (that a schedule has a mass estimator is the gains' own check, ``lqr._check_schedule``)."""
    m = np.asarray(masses, dtype=float)
    if m.ndim != 1 or m.size < 1 or not np.all(np.isfinite(m)):
        raise ValueError(f"lqr: field 'slosh.masses' must be one or more masses [kg], got {masses}")
    if not np.all(m > float(uav.m_hat)):
        raise ValueError(
            f"lqr: field 'slosh.masses' must exceed the airframe's m_hat ({float(uav.m_hat):g}"
            f" kg: an empty tank has no slosh to design on), got {list(m)}"
        )
    if np.any(np.diff(m) <= 0.0):
        raise ValueError(f"lqr: field 'slosh.masses' must ascend, got {list(m)}")


def schedule_weights(masses, mass: Array) -> Array:
    """The linear interpolation's weights (G, *shape) of ``mass`` (*shape) [kg] on the grid
    ``masses`` (G,) (numbers or an array), clipped to its ends: each column sums to 1."""
    grid = jnp.asarray(masses, dtype=jnp.result_type(mass, float))
    eye = jnp.eye(len(masses), dtype=grid.dtype)
    return jnp.stack([jnp.interp(mass, grid, eye[g]) for g in range(len(masses))])


def scheduled(M: Array, weights: Array, core: int) -> Array:
    """``Σ_g weights[g] M[g]`` (*core, *batch): M (G, *core) or (G, *core, *batch) (the
    gains' batch), weights (G, *batch) (:func:`schedule_weights`); ``core`` the rank of one
    design's array (2 for a matrix, 1 for ``w₀``)."""
    if M.ndim == 1 + core:  # one parameter set for every rollout of the batch
        return jnp.tensordot(jnp.moveaxis(M, 0, -1), weights, axes=1)
    w = weights.reshape(weights.shape[:1] + (1,) * core + weights.shape[1:])
    return jnp.sum(M * w, axis=0)


def augmented_model(uav: UAVParams, mass, period: float) -> tuple[Array, Array]:
    """``(A (n, n), B (n, 4))``, ``n = 15 + 4P``: the hover model of the module docstring at
    total mass ``mass`` [kg] (a number, or traced), the wrench held over ``period`` [s].
    **Raises:** ``ValueError`` when ``uav`` has no moving payload part, or for a number
    ``mass`` at or below ``m̂``."""
    if uav.payload is None:
        raise ValueError(
            "lqr: field 'slosh' needs a vehicle with a moving payload ([tank] slosh = true or "
            "[slung]); this airframe has none"
        )
    if isinstance(mass, int | float):
        check_masses(uav, (mass,))
    dtype = jnp.result_type(float)
    layout = state_layout("euler")
    k = n_states(uav.payload)
    plant = with_moving_mass(uav, uav.payload, layout.deriv, layout.frame, 12, layout.rates)
    minv = mixer_inverse(uav)
    mass = jnp.asarray(mass, dtype)
    x0 = jnp.zeros(12 + k, dtype)
    w0 = jnp.stack([mass * uav.g, 0.0 * mass, 0.0 * mass, 0.0 * mass])

    def f(x, w):
        return plant(x, jnp.sqrt(minv @ w), mass, None)

    Ac = jax.jacfwd(f, argnums=0)(x0, w0)
    Bc = jax.jacfwd(f, argnums=1)(x0, w0)
    n = 12 + k
    M = jnp.zeros((n + 4, n + 4), dtype).at[:n, :n].set(Ac).at[:n, n:].set(Bc)
    E = jax.scipy.linalg.expm(M * period)
    Ad, Bd = E[:n, :n], E[:n, n:]
    # reorder to (rigid 12, integral 3, parts k) and add ξ⁺ = ξ + h e_p
    order = np.r_[0:12, n : n + 3, 12:n]
    A = jnp.zeros((n + 3, n + 3), dtype).at[:n, :n].set(Ad).at[n:, n:].set(jnp.eye(3, dtype=dtype))
    A = A.at[n:, 0:3].set(period * jnp.eye(3, dtype=dtype))[np.ix_(order, order)]
    B = jnp.zeros((n + 3, 4), dtype).at[:n].set(Bd)[order]
    return A, B


def weights(design: SloshDesign, rigid_q: Array, uav: UAVParams) -> tuple[Array, Array, Array]:
    """``(Q (n, n), W (n, n), V (15, 15))``: the LQR's state weight with the parts' ``q``, and
    the predictor's process and measurement noise."""
    parts = n_states(uav.payload) // 4
    q = jnp.concatenate([rigid_q] + [design.q] * parts)
    w = jnp.concatenate([jnp.full(measured, design.noise[0])] + [design.process] * parts)
    v = jnp.full(measured, design.noise[0])
    return jnp.diag(q), jnp.diag(w), jnp.diag(v)


def check(design, lead: tuple[int, ...]) -> None:
    """Shapes of a design's fields (``lead`` the parameters' leading batch axes)."""
    if design is None:
        return
    for name, n in _FIELDS.items():
        check_shape(f"slosh.{name}", getattr(design, name), lead + (n,))


def slosh_design_dict(design) -> dict:
    """A gains file's ``slosh`` field (none without the augmented design)."""
    if design is None:
        return {}
    out = {n: np.asarray(getattr(design, n), dtype=float).tolist() for n in _FIELDS}
    return {"slosh": {"masses": [float(m) for m in design.masses], **out}}


def slosh_field(data: dict, where: str):
    """The :class:`SloshDesign` of a gains file's optional ``slosh`` field, or None.
    **Raises:** ``ValueError`` naming the field for a missing, misshaped or non-positive one."""
    value = data.get("slosh")
    if value is None:
        return None
    where = f"{where}: slosh"
    if not isinstance(value, dict):
        raise ValueError(f"{where} must be a table of masses, q, process and noise")
    check_keys(value, set(_FIELDS) | {"masses"}, where, "lqr")
    if not isinstance(value.get("masses"), list) or not value["masses"]:
        raise ValueError(f"{where}: field 'masses' must be a list of one or more masses [kg]")
    masses = array_field(value, "masses", (len(value["masses"]),), where)
    if not np.all(masses > 0.0) or np.any(np.diff(masses) <= 0.0):
        raise ValueError(f"{where}: field 'masses' must be > 0 [kg] and ascend, got {masses}")
    arrays = {n: array_field(value, n, (k,), where) for n, k in _FIELDS.items()}
    for n, v in arrays.items():
        if np.any(v <= 0.0):
            raise ValueError(f"{where}: field {n!r} must be > 0, got {v}")
    design = {n: jnp.asarray(v) for n, v in arrays.items()}
    return SloshDesign(masses=tuple(float(m) for m in masses), **design)
