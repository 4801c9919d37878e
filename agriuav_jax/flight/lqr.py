"""Controller ``"lqr"``: a discrete LQR with integral action, designed on the plant linearised
at hover, whose tunable parameters are the weights Q and R, not the gain (docs/controllers.md).

**Design model.** The 12-state ODE of SPEC §2 (:func:`agriuav_jax.model.dynamics.state_derivative`)
with the wrench ``w = (U1, τx, τy, τz)`` as input (the mixer inverted, unsaturated), linearised
at a level hover of the nominal mass m̂ (``jax.jacfwd``: ``A`` (12, 12), ``B`` (12, 4)),
held over the attitude loop's period ``h`` (zero-order hold, ``expm`` of ``[[A, B], [0, 0]] h``)
and augmented with the position integral ``ξ_{k+1} = ξ_k + h e_k``: 15 states
``z = (e_p, e_v, Θ − Θ_ff, ω, ξ)``. The gain is python-control's ``dlqr`` for

    Q = diag(q_pos, q_vel, q_att, q_rate, q_int),  R = diag(r)       (each weight > 0)

computed once per rollout (:attr:`Controller.prepare`); its derivative with respect to the
weights (and the airframe's parameters) is the discrete algebraic Riccati equation's, by the
implicit function theorem (:func:`dlqr`): the tuner's gradients are exact.

**Law.** At a position update the errors ``e_p = p − p_ref``, ``e_v = v − v_ref`` (estimated
position and velocity), the integral and the feedforward are held; at each attitude update

    w = (m̂ ‖a_ref + g e3‖, 0, 0, 0) − K z,   Θ_ff the level-yaw attitude of a_ref + g e3

(yaw error wrapped; with a mass estimator in ``estimator``,
:mod:`~agriuav_jax.flight.belief`, its estimate replaces m̂ in the feedforward).
**Seed** (Bryson's rule, 1 / the largest acceptable value²): 0.2 m, 0.5 m/s, 0.1 rad,
0.5 rad/s, 0.2 m s; 5 N of thrust and 0.5 N m of torque.

**With the payload's states** (``slosh``, issue 52 §3): on a vehicle whose tank sloshes the
gain is the LQR of the model with the slosh states at a design mass (or a schedule of
them on the mass estimate), and a Kalman predictor in the controller's state estimates them
(:mod:`~agriuav_jax.flight.slosh_design`).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..model import _math
from ..model.dynamics import mixer_inverse, state_derivative
from ..model.params import UAVParams
from ..model.payload import n_states
from . import belief, slosh_design
from ._fields import allocation_field, array_field, check_keys, check_shape
from .base import Controller
from .laws import _wrap_angle, integrate_position

__all__ = ["LQRGains", "LQRState", "LQRSetpoint", "LQR", "dlqr", "design_model", "lqr_gain"]

_FIELDS = {"q_pos": 3, "q_vel": 3, "q_att": 3, "q_rate": 3, "q_int": 3, "r": 4}


def _bryson(limit: float, n: int):
    return dataclasses.field(default_factory=lambda: jnp.full(n, 1.0 / limit**2))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LQRGains:
    """Parameters of ``lqr``: the diagonal weights (each entry > 0).

    - ``q_pos`` (3,) [1/m²], ``q_vel`` (3,) [s²/m²], ``q_att`` (3,) [1/rad²],
      ``q_rate`` (3,) [s²/rad²], ``q_int`` (3,) [1/(m s)²]: the state weights of x, y, z
      (roll, pitch, yaw);
    - ``r`` (4,): the input weights of U1 [1/N²] and τx, τy, τz [1/(N m)²];
    - ``estimator``: a mass estimator's parameters, whose estimate replaces m̂ in the thrust
      feedforward (``None``, default: m̂; the gain stays the one designed at m̂);
    - ``slosh``: a :class:`~agriuav_jax.flight.slosh_design.SloshDesign` (``None``, default:
      the rigid design above): the gain of the model with the vehicle's moving payload
      states at its design mass, and the Kalman predictor of those states
      (:mod:`~agriuav_jax.flight.slosh_design`; issue 52 §3).
    """

    q_pos: Array = _bryson(0.2, 3)
    q_vel: Array = _bryson(0.5, 3)
    q_att: Array = _bryson(0.1, 3)
    q_rate: Array = _bryson(0.5, 3)
    q_int: Array = _bryson(0.2, 3)
    r: Array = dataclasses.field(
        default_factory=lambda: jnp.array([1 / 5.0**2, 1 / 0.5**2, 1 / 0.5**2, 1 / 0.5**2])
    )
    estimator: object = None
    slosh: object = None
    allocation: str | None = allocation_field()


class Observer(NamedTuple):
    """The augmented design's predictor (:mod:`~agriuav_jax.flight.slosh_design`) at each of
    its G design masses: ``A`` (G, n, n, *batch), ``B`` (G, n, 4, *batch), ``L``
    (G, n, 15, *batch) and the model's hover wrench ``w0`` (G, 4, *batch) [N, N m] (its
    thrust is the design mass × g: the schedule's grid)."""

    A: Array
    B: Array
    L: Array
    w0: Array


class Prepared(NamedTuple):
    """What :func:`_prepare` hands the loops: the gain ``K`` (4, 15, *batch), or with a
    slosh design (G, 4, n, *batch) at its G masses; the mass estimator's parameters (or
    None) and the payload states' predictor (or None)."""

    K: Array
    estimator: object = None
    observer: Observer | None = None


class LQRState(NamedTuple):
    """The controller's state (batch last)."""

    pos_integral: Array  # shape=(3, *batch), ξ = ∫(p − p_ref) dt [m s], clamped
    belief: object = None  # the mass estimator's (belief.Belief), or None
    zhat: Array | None = None  # shape=(15, *batch), the predictor's measured states (slosh)
    payload_hat: Array | None = None  # shape=(4P, *batch), its estimate of the payload's


class LQRSetpoint(NamedTuple):
    """What the position loop hands the attitude loop (held between its updates)."""

    error: Array  # shape=(9, *batch), (e_p [m], e_v [m/s], ξ [m s])
    thrust: Array  # shape=(*batch), feedforward m̂ ‖a_ref + g e3‖ [N]
    attitude: Array  # shape=(3, *batch), Θ_ff (ψ = 0) [rad]


# --- dlqr with the Riccati equation's derivative ----------------------------------------------


def _dlqr_host(A, B, Q, R):
    import control

    # scipy's solver: slycot's (python-control's default) fails on some of these
    # near-continuous models (h = 1 ms: SlycotArithmeticError) and leaves 1e-12 residuals
    # where scipy's leaves 1e-14 (docs/decisions.md)
    args = (np.asarray(A), np.asarray(B), np.asarray(Q), np.asarray(R))
    K, S, _ = control.dlqr(*args, method="scipy")
    return np.asarray(K, A.dtype), np.asarray(S, A.dtype)


def _dlqr_primal(A, B, Q, R):
    n, m = B.shape
    out = (jax.ShapeDtypeStruct((m, n), A.dtype), jax.ShapeDtypeStruct((n, n), A.dtype))
    return jax.pure_callback(_dlqr_host, out, A, B, Q, R, vmap_method="sequential")


@jax.custom_jvp
def dlqr(A: Array, B: Array, Q: Array, R: Array) -> Array:
    """The discrete LQR gain ``K`` (m, n) of ``x⁺ = A x + B u`` (A (n, n), B (n, m)) for the
    cost ``Σ xᵀQx + uᵀRu`` (Q (n, n), R (m, m)), ``u = −K x``: python-control's ``dlqr``
    (a host callback; jit and vmap work), differentiable in all four arguments by the
    implicit derivative of the Riccati equation (forward and reverse mode)."""
    return _dlqr_primal(A, B, Q, R)[0]


def _dlyap(F: Array, C: Array) -> Array:
    """X with ``X = Fᵀ X F + C`` (F Schur-stable), by the Kronecker form (n ≤ 15 here)."""
    n = F.shape[0]
    lhs = jnp.eye(n * n, dtype=F.dtype) - jnp.kron(F.T, F.T)
    return jnp.linalg.solve(lhs, C.reshape(-1)).reshape(n, n)


@dlqr.defjvp
def _dlqr_jvp(primals, tangents):
    A, B, Q, R = primals
    dA, dB, dQ, dR = tangents
    K, P = _dlqr_primal(A, B, Q, R)
    # P = Q + KᵀRK + A_clᵀ P A_cl with A_cl = A − BK; the dK terms cancel (BᵀP A_cl = RK)
    A_cl = A - B @ K
    dF = dA - dB @ K
    M = A_cl.T @ P @ dF
    dP = _dlyap(A_cl, dQ + K.T @ dR @ K + M + M.T)
    # G K = BᵀPA with G = R + BᵀPB
    G = R + B.T @ P @ B
    dG = dR + dB.T @ P @ B + B.T @ dP @ B + B.T @ P @ dB
    dK = jnp.linalg.solve(G, dB.T @ P @ A + B.T @ dP @ A + B.T @ P @ dA - dG @ K)
    return K, dK


# --- the design -------------------------------------------------------------------------------


def design_model(uav: UAVParams, period: float) -> tuple[Array, Array]:
    """The augmented discrete hover model ``(A_d (15, 15), B_d (15, 4))`` of the module
    docstring, for the wrench held over ``period`` [s]."""
    dtype = jnp.result_type(float)
    x0 = jnp.zeros(12, dtype)
    w0 = jnp.array([uav.m_hat * uav.g, 0.0, 0.0, 0.0], dtype)
    minv = mixer_inverse(uav)

    def f(x, w):
        speeds = jnp.sqrt(minv @ w)  # unsaturated allocation around hover
        return state_derivative(uav, x, speeds, jnp.asarray(uav.m_hat, dtype))

    A = jax.jacfwd(f, argnums=0)(x0, w0)
    B = jax.jacfwd(f, argnums=1)(x0, w0)
    M = jnp.zeros((16, 16), dtype).at[:12, :12].set(A).at[:12, 12:].set(B)
    E = jax.scipy.linalg.expm(M * period)
    Ad, Bd = E[:12, :12], E[:12, 12:]
    Aa = jnp.zeros((15, 15), dtype).at[:12, :12].set(Ad).at[12:, 12:].set(jnp.eye(3, dtype=dtype))
    Aa = Aa.at[12:, 0:3].set(period * jnp.eye(3, dtype=dtype))
    Ba = jnp.zeros((15, 4), dtype).at[:12].set(Bd)
    return Aa, Ba


def lqr_gain(gains: LQRGains, uav: UAVParams, period: float) -> Array:
    """The gain ``K`` (4, 15) of one parameter set for the attitude period ``period`` [s];
    with ``gains.slosh``, the augmented design's at each design mass (G, 4, 15 + 4P)."""
    return _design(gains, uav, period)[0]


def _design(gains: LQRGains, uav: UAVParams, period: float) -> tuple[Array, Observer | None]:
    """``(K, observer)`` of one parameter set: the rigid design (4, 15) (no observer) or,
    with ``gains.slosh``, the augmented one and its predictor at each of its G design masses
    (K (G, 4, n), the observer's arrays with the same leading G; module
    :mod:`~agriuav_jax.flight.slosh_design`)."""
    q = jnp.concatenate([gains.q_pos, gains.q_vel, gains.q_att, gains.q_rate, gains.q_int])
    design = gains.slosh
    if design is None:
        A, B = design_model(uav, period)
        return dlqr(A, B, jnp.diag(q).astype(A.dtype), jnp.diag(gains.r).astype(A.dtype)), None
    slosh_design.check_masses(uav, design.masses)
    dtype = jnp.result_type(float)
    Q, W, V = (x.astype(dtype) for x in slosh_design.weights(design, q, uav))
    R = jnp.diag(gains.r).astype(dtype)

    def at(mass):  # the design at one mass of the grid (the weights are every mass's)
        A, B = slosh_design.augmented_model(uav, mass, period)
        K = dlqr(A, B, Q, R)
        C = jnp.eye(slosh_design.measured, A.shape[0], dtype=A.dtype)
        L = dlqr(A.T, C.T, W, V).T  # the Kalman predictor's gain, by duality
        w0 = jnp.zeros(4, A.dtype).at[0].set(mass * uav.g)
        return K, Observer(A, B, L, w0)

    return jax.vmap(at)(jnp.asarray(design.masses, dtype))


def _prepare(gains: LQRGains, uav: UAVParams, period: float) -> Prepared:
    """``K`` (4, n, *batch) (and the predictor's matrices) from weights with trailing batch
    axes (or none)."""
    design = lambda g: _design(g, uav, period)  # noqa: E731
    weights = dataclasses.replace(gains, estimator=None)
    axes = (2, None) if gains.slosh is None else (3, Observer(3, 3, 3, 2))
    for _ in jnp.shape(gains.q_pos)[1:]:
        design = jax.vmap(design, in_axes=1, out_axes=axes)
    K, observer = design(weights)
    return Prepared(K, gains.estimator, observer)


def _at_belief(gains: Prepared, uav: UAVParams, state: LQRState) -> tuple[Array, Observer]:
    """The augmented design's ``K`` and predictor at the mass the controller believes: the
    one design, or the schedule interpolated at the mass estimate
    (:func:`~agriuav_jax.flight.slosh_design.schedule_weights`)."""
    K, obs = gains.K, gains.observer
    if K.shape[0] == 1:
        return K[0], Observer(*(x[0] for x in obs))
    grid = obs.w0[:, 0].reshape(K.shape[0], -1)[:, 0] / uav.g  # the design masses [kg]
    weights = slosh_design.schedule_weights(grid, _mass_belief(gains, uav, state))
    core = (2, 2, 2, 1)
    return slosh_design.scheduled(K, weights, 2), Observer(
        *(slosh_design.scheduled(x, weights, c) for x, c in zip(obs, core, strict=True))
    )


def _matvec(M: Array, x: Array) -> Array:
    """``M x`` with M (i, j) or (i, j, *batch) and x (j, *batch)."""
    return jnp.einsum("ij...,j...->i...", M, x) if M.ndim > 2 else jnp.tensordot(M, x, 1)


def _feedforward(uav: UAVParams, a_ref: Array, mass) -> tuple[Array, Array]:
    """Thrust ``m ‖a_ref + g e3‖`` (*batch) [N] and the level-yaw attitude (3, *batch) whose
    thrust axis is along ``a_ref + g e3`` (``R e3 = (sθ cφ, −sφ, cθ cφ)`` at ψ = 0)."""
    f = a_ref.at[2].add(uav.g)
    norm = jnp.sqrt(jnp.sum(f * f, axis=0))
    phi = _math.atan2(-f[1], jnp.sqrt(f[0] ** 2 + f[2] ** 2))
    theta = _math.atan2(f[0], f[2])
    return mass * norm, jnp.stack([phi, theta, jnp.zeros_like(phi)])


def _init(gains, uav: UAVParams, batch_shape, dtype) -> LQRState:
    b = belief.optional_init(gains.estimator, uav, batch_shape, dtype)
    zhat = payload_hat = None
    # the parameters or their prepared form: either says whether there is a predictor
    if getattr(gains, "slosh", None) is not None or getattr(gains, "observer", None) is not None:
        n = slosh_design.measured + n_states(uav.payload)
        zhat = jnp.zeros((slosh_design.measured,) + tuple(batch_shape), dtype)
        payload_hat = jnp.zeros((n - slosh_design.measured,) + tuple(batch_shape), dtype)
    return LQRState(jnp.zeros((3,) + tuple(batch_shape), dtype), b, zhat, payload_hat)


def hover_setpoint(gains, uav: UAVParams, mass, batch_shape, dtype) -> LQRSetpoint:
    """Hover at the reference, the feedforward of m̂ (the integral carries the rest)."""
    shape = tuple(batch_shape)
    return LQRSetpoint(
        error=jnp.zeros((9,) + shape, dtype),
        thrust=jnp.full(shape, uav.m_hat * uav.g, dtype),
        attitude=jnp.zeros((3,) + shape, dtype),
    )


def _position(gains: Prepared, uav: UAVParams, cfg, state: LQRState, inp, ref, dt):
    p_ref, v_ref, a_ref = ref
    e, ev = inp.pos - p_ref, inp.vel - v_ref
    mass = uav.m_hat
    if gains.estimator is not None:
        b, _, mass = belief.update(gains.estimator, uav, state.belief, inp.accel, inp.vel, dt)
        state = state._replace(belief=b)
    thrust, att = _feedforward(uav, jnp.broadcast_to(a_ref, e.shape), mass)
    sp = LQRSetpoint(jnp.concatenate([e, ev, state.pos_integral]), thrust, att)
    return state._replace(pos_integral=integrate_position(cfg, state.pos_integral, e, dt)), sp


def _attitude(gains: Prepared, uav: UAVParams, cfg, state: LQRState, sp: LQRSetpoint, inp, dt):
    e_att = (inp.ang - sp.attitude).at[2].set(_wrap_angle(inp.ang[2] - sp.attitude[2]))
    z = jnp.concatenate([sp.error[0:6], e_att, inp.rates, sp.error[6:9]])  # (15, *batch)
    K, obs = gains.K, gains.observer
    if obs is not None:  # the design at the believed mass (one design: itself)
        K, obs = _at_belief(gains, uav, state)
    full = z if obs is None else jnp.concatenate([z, state.payload_hat])
    u = -_matvec(K, full)
    u = u.at[0].add(sp.thrust)
    if obs is not None:  # ẑ⁺ = A ẑ + B (w − w₀) + L (y − C ẑ)
        w0 = obs.w0.reshape(obs.w0.shape + (1,) * (u.ndim - obs.w0.ndim))
        zhat = jnp.concatenate([state.zhat, state.payload_hat])
        zhat = _matvec(obs.A, zhat) + _matvec(obs.B, u - w0) + _matvec(obs.L, z - state.zhat)
        m = slosh_design.measured
        state = state._replace(zhat=zhat[:m], payload_hat=zhat[m:])
    if state.belief is not None:
        state = state._replace(belief=belief.record(state.belief, u[0], inp.ang))
    return state, u


def _mass_belief(gains, uav: UAVParams, state: LQRState) -> Array:
    if state.belief is None:
        return jnp.asarray(uav.m_hat)
    return belief.mass(gains.estimator, uav, state.belief)


def _trim_guess(gains: LQRGains, uav: UAVParams, mass, state: LQRState, timing):
    """The integral whose thrust carries ``mass`` [kg] (least squares on K's integral
    columns)."""
    period = timing.position_period / timing.attitude_per_position
    if gains.slosh is None:
        K = lqr_gain(gains, uav, period)
    else:  # the schedule's gain at the trim's mass (the estimate's, below)
        Ks = lqr_gain(gains, uav, period)
        K = slosh_design.scheduled(Ks, slosh_design.schedule_weights(gains.slosh.masses, mass), 2)
    believed = uav.m_hat
    if gains.estimator is not None:  # the estimate at the mass: the feedforward carries it
        state = state._replace(belief=belief.trim(gains.estimator, uav, mass, state.belief, timing))
        believed = mass
    need = jnp.stack([(mass - believed) * uav.g, 0.0 * mass, 0.0 * mass, 0.0 * mass])
    xi = jnp.linalg.lstsq(-K[:, 12:15], need.astype(K.dtype))[0]
    return state._replace(pos_integral=xi.astype(state.pos_integral.dtype))


def _seed(lmi, uav: UAVParams = UAVParams()) -> LQRGains:
    """Bryson's seed (:class:`LQRGains`) for airframe ``uav``: the state weights as they are
    (metres, radians: any airframe's), the acceptable inputs scaled to it, the thrust's by
    ``m̂ / m̂₀`` (5 N is 45 % of the paper's weight) and each torque's by ``J / J₀`` (the same
    angular acceleration; the attitude LMI's weighting for another inertia,
    docs/vehicles.md). The paper's airframe gets :class:`LQRGains` exactly."""
    del lmi
    p0 = UAVParams()
    limits = [5.0 * (float(uav.m_hat) / p0.m_hat)] + [
        0.5 * (float(getattr(uav, a)) / getattr(p0, a)) for a in ("Ixx", "Iyy", "Izz")
    ]
    return LQRGains(r=jnp.array([1 / x**2 for x in limits]))


def _check(gains: LQRGains, lead: tuple[int, ...]) -> None:
    for name, n in _FIELDS.items():
        check_shape(name, getattr(gains, name), lead + (n,))
    belief.check_estimator(gains.estimator, lead)
    slosh_design.check(gains.slosh, lead)
    _check_schedule(gains)


def _check_schedule(gains: LQRGains) -> None:
    """A schedule (several design masses) reads the mass estimate: **raises**
    ``ValueError`` naming the field without an estimator."""
    if gains.slosh is not None and len(gains.slosh.masses) > 1 and gains.estimator is None:
        raise ValueError(
            "lqr: field 'slosh.masses' with several masses schedules the design on the mass "
            "estimate: give the gains an 'estimator'"
        )


def _to_dict(gains: LQRGains) -> dict:
    out = {n: np.asarray(getattr(gains, n), dtype=float).tolist() for n in _FIELDS}
    return {
        **out,
        **belief.estimator_dict(gains.estimator),
        **slosh_design.slosh_design_dict(gains.slosh),
    }


def _from_dict(data: dict, where: str) -> LQRGains:
    check_keys(data, set(_FIELDS) | {"estimator", "slosh"}, where, "lqr")
    values = {n: array_field(data, n, (k,), where) for n, k in _FIELDS.items()}
    for n, v in values.items():
        if np.any(v <= 0.0):
            raise ValueError(f"{where}: field {n!r} must be > 0 (an LQR weight), got {v}")
    gains = LQRGains(
        **values,
        estimator=belief.estimator_field(data, where),
        slosh=slosh_design.slosh_field(data, where),
    )
    _check_schedule(gains)
    return gains


LQR = Controller.from_hooks(
    globals(),
    name="lqr",
    params_type=LQRGains,
    lead_shape=lambda gains: tuple(jnp.shape(gains.q_pos)[:-1]),
    needs_accel=lambda gains: gains.estimator is not None,
    doc="discrete LQR with integral action on the hover linearisation (python-control dlqr)",
)
