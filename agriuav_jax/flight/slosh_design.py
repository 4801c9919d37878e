"""``lqr`` designed on the model with the payload's states (issue 52 §3): the LQR of the
augmented linearisation and the steady-state Kalman predictor that estimates the states it
cannot measure (docs/controllers.md, "lqr with the slosh states").

**Design model.** The plant of :func:`agriuav_jax.model.payload.with_moving_mass` (the 12-state
rigid body of SPEC §2 and 4 states per moving part, ``(ξx, ξy, ξ̇x, ξ̇y)`` [m, m/s]: a tank's
slosh mass on its paraboloid, issue 21) with the wrench ``w`` as input, linearised at a level
hover at the design mass ``mass`` [kg] (the slosh's frequency and moving mass are the fill's,
``mass − m̂``), held over the attitude period ``h`` and augmented with the position integral
as :func:`agriuav_jax.flight.lqr.design_model` does. The states are

    z = (e_p, e_v, Θ − Θ_ff, ω, ξ, s)      (15 + 4P,  P moving parts)

and the gain ``K`` (4, 15 + 4P) is ``dlqr`` of ``Q = diag(q_pos, …, q_int, q (per part))``,
``R = diag(r)``: the rigid weights of :class:`~agriuav_jax.flight.lqr.LQRGains` and this
design's ``q``.

**Estimator.** The first 15 states are measured (the flight software's estimates, as plain
``lqr`` reads them); the parts' are not. A predictor on the design model,

    ẑ⁺ = A ẑ + B (w − w₀) + L (y − C ẑ),    C = [I₁₅  0],  w₀ = (mass g, 0, 0, 0),

with ``L`` the steady-state Kalman gain for process noise ``diag(noise·1₁₅, process (per
part))`` and measurement noise ``noise·I₁₅`` (the dual ``dlqr``: ``L = dlqr(Aᵀ, Cᵀ, W, V)ᵀ``,
``A − LC`` Schur-stable), differentiable in every weight like ``K``. The law applies
``w = w_ff − K (y, ŝ)``: the measured states as they are and the parts' estimate. On the
design model the loop's eigenvalues are those of ``A − BK`` and of ``A − LC``
(separation), which the tests check on the simulator's own linearised loop.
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
    "augmented_model",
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

    - ``mass`` [kg]: the total mass the model is linearised at (static: its fill sets the
      slosh's frequency and moving mass); within the vehicle's range, above ``m̂`` (a tank's
      liquid);
    - ``q`` (4,): the weights of each part's ``(ξx, ξy, ξ̇x, ξ̇y)`` [1/m², s²/m²];
    - ``process`` (4,): the predictor's process-noise variances of the same states
      [m², m²/s²] per attitude period;
    - ``noise`` (1,): the variance of the measured states' noise, and the rigid states'
      process noise (the rigid model trusted as the measurement).

    The seed (:meth:`seed`): Bryson's 5 cm and 0.2 m/s for ``q``; the process noise of the
    displacement 1e-4 of the measurement's, of the velocity 1e-2 (the liquid is pushed by
    forces the model does not know: the velocity is where they enter)."""

    mass: float = dataclasses.field(metadata=dict(static=True))
    q: Array = dataclasses.field(default_factory=lambda: jnp.array([400.0, 400.0, 25.0, 25.0]))
    process: Array = dataclasses.field(default_factory=lambda: jnp.array([1e-8, 1e-8, 1e-6, 1e-6]))
    noise: Array = dataclasses.field(default_factory=lambda: jnp.array([1e-4]))

    @classmethod
    def seed(cls, mass: float) -> SloshDesign:
        """The seed weights at design mass ``mass`` [kg]."""
        return cls(mass=float(mass))


def augmented_model(uav: UAVParams, mass, period: float) -> tuple[Array, Array]:
    """``(A (n, n), B (n, 4))``, ``n = 15 + 4P``: the hover model of the module docstring at
    total mass ``mass`` [kg], the wrench held over ``period`` [s]. **Raises:** ``ValueError``
    when ``uav`` has no moving payload part."""
    if uav.payload is None:
        raise ValueError(
            "lqr: field 'slosh' needs a vehicle with a moving payload ([tank] slosh = true or "
            "[slung]); this airframe has none"
        )
    if not float(mass) > float(uav.m_hat):
        raise ValueError(
            f"lqr: field 'slosh.mass' must exceed the airframe's m_hat ({float(uav.m_hat):g} kg:"
            f" an empty tank has no slosh to design on), got {float(mass):g}"
        )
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
    return {"slosh": {"mass": float(design.mass), **out}}


def slosh_field(data: dict, where: str):
    """The :class:`SloshDesign` of a gains file's optional ``slosh`` field, or None.
    **Raises:** ``ValueError`` naming the field for a missing, misshaped or non-positive one."""
    value = data.get("slosh")
    if value is None:
        return None
    where = f"{where}: slosh"
    if not isinstance(value, dict):
        raise ValueError(f"{where} must be a table of mass, q, process and noise")
    check_keys(value, set(_FIELDS) | {"mass"}, where, "lqr")
    mass = array_field(value, "mass", (), where)
    if not float(mass) > 0.0:
        raise ValueError(f"{where}: field 'mass' must be > 0 [kg], got {float(mass)}")
    arrays = {n: array_field(value, n, (k,), where) for n, k in _FIELDS.items()}
    for n, v in arrays.items():
        if np.any(v <= 0.0):
            raise ValueError(f"{where}: field {n!r} must be > 0, got {v}")
    return SloshDesign(mass=float(mass), **{n: jnp.asarray(v) for n, v in arrays.items()})
