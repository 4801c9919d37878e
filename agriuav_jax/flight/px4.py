"""Controller ``"px4"``: PX4's multicopter cascade (v1.15: ``mc_pos_control``,
``mc_att_control``, ``mc_rate_control``) behind the flight-software interface
(docs/controllers.md). Its parameters are PX4's own, by name and in PX4's units, so a
gains file is a parameter set an autopilot loads (``agriuav export-params --format px4``).

Written in this simulator's frame (North-West-Up, body front-left-up) instead of PX4's NED
and FRD; every law below is frame-free except where PX4 names "up", which is turned here.

**Position loop** (``PositionControl``), at the position rate on the estimated state:

- ``v_sp = v_ref + P_pos ⊙ (p_ref − p)``, horizontal norm ≤ ``MPC_XY_VEL_MAX`` with the
  position-error part first (:func:`constrain_xy`), vertical in
  ``[−MPC_Z_VEL_MAX_DN, MPC_Z_VEL_MAX_UP]``;
- ``a_sp = a_ref + P_vel ⊙ e_v + ∫ − D_vel ⊙ v̇`` with ``e_v = v_sp − v`` and ``v̇`` the
  measured acceleration low-passed at ``MPC_VELD_LP`` (the derivative on the measurement);
- thrust direction ``normalize(a_x, a_y, g)`` within ``MPC_TILTMAX_AIR`` of vertical,
  collective ``h (1 + a_z / g) / cos(tilt)`` (``h`` the hover thrust: ``MPC_THR_HOVER``, or
  a hover-thrust estimate, whose changes move the vertical integral so that the thrust is
  continuous: :func:`update_hover_thrust`), at least ``MPC_THR_MIN``; vertical thrust ≤
  ``√(MPC_THR_MAX² − min(|t_xy|, MPC_THR_XY_MARG)²)``, then horizontal ≤ what is left;
- integral ``∫ += I_vel ⊙ e_v dt``: vertical frozen while the thrust saturates against
  ``e_v``, horizontal with PX4's tracking anti-windup (gain ``2 / MPC_XY_VEL_P_ACC``),
  vertical part clamped to ±g.

**Attitude loop** (``AttitudeControl``, P on the quaternion error with the yaw weight
``MC_YAW_WEIGHT``: the attitude asked for is the thrust-axis alignment ``q_red`` followed by
``MC_YAW_WEIGHT`` of the remaining yaw; rate setpoint ``2 imag(q⁻¹ q_d) ⊙ (MC_ROLL_P,
MC_PITCH_P, MC_YAW_P / MC_YAW_WEIGHT)``, clamped to ``MC_*RATE_MAX``) and **rate loop**
(``RateControl``: ``τ_n = K ⊙ (P ⊙ e_ω + ∫ − D ⊙ ω̇) + FF ⊙ ω_sp`` with ``ω̇`` the measured
rates' difference through PX4's second-order Butterworth low-pass at ``IMU_DGYRO_CUTOFF``;
integral with PX4's ``1 − (e / 400°/s)²`` weighting, clamped to ``MC_*_INT_LIM``), both at
the attitude rate.

**Scaling to this airframe** (PX4's normalised outputs, as its control allocation defines
them for this '+' quadrotor, ``ControlAllocationPseudoInverse``): thrust 1 is ``4 T_r``
(``T_r = b ω_max²``, each rotor's full thrust: 58.8 N), roll and pitch torque 1 is
``√2 l T_r`` (4.16 N m: the two rotors of the axis at ±1/√2), yaw torque 1 is
``4 k_m T_r`` (``k_m = d/b``: 1.47 N m). The default hover thrust is this airframe's,
``m̂ g / (4 T_r)`` = 0.187 (PX4's default 0.5 is another airframe's).

PX4's own unit tests of these laws are ported in ``tests/test_px4_ported.py``.

Not modelled (documented in docs/controllers.md): the trajectory generator and the
velocity/acceleration limits of the flight tasks (we hand the reference to the position
controller), the control allocator's saturation feedback to the rate integrators (the
allocation itself is PX4's, :mod:`~agriuav_jax.flight.allocation`), PX4 main's attitude
reference model (``MC_REF_W_N``, after v1.15).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from ..io import as_number
from ..model import _math
from ..model.dynamics import euler_from_matrix, quat_from_euler
from ..model.params import UAVParams
from . import belief, filters
from ._fields import allocation_field, check_keys
from ._vectors import against, cross, normalize
from .allocation import Allocation
from .base import Controller
from .hover_thrust import Px4Params, max_thrust

__all__ = [
    "Px4Gains",
    "Px4State",
    "Px4Setpoint",
    "Px4Local",
    "PX4_CASCADE",
    "PX4_RANGES",
    "GAIN_NAMES",
    "position_control",
    "attitude_control",
    "rate_control",
    "update_hover_thrust",
    "constrain_xy",
    "limit_tilt",
    "thrust_to_attitude",
    "quat_between",
]

#: PX4's documented range [min, max] of every parameter (None: unbounded), from the
#: parameter definitions (``*_params.yaml``) of mc_pos_control, mc_att_control,
#: mc_rate_control and sensors.
PX4_RANGES: dict[str, tuple[float | None, float | None]] = {
    "MPC_XY_P": (0.0, 2.0),
    "MPC_Z_P": (0.1, 1.5),
    "MPC_XY_VEL_P_ACC": (1.2, 5.0),
    "MPC_XY_VEL_I_ACC": (0.0, 60.0),
    "MPC_XY_VEL_D_ACC": (0.1, 2.0),
    "MPC_Z_VEL_P_ACC": (2.0, 15.0),
    "MPC_Z_VEL_I_ACC": (0.2, 3.0),
    "MPC_Z_VEL_D_ACC": (0.0, 2.0),
    "MC_ROLL_P": (0.0, 12.0),
    "MC_PITCH_P": (0.0, 12.0),
    "MC_YAW_P": (0.0, 5.0),
    "MC_ROLLRATE_P": (0.01, 0.5),
    "MC_ROLLRATE_I": (0.0, None),
    "MC_ROLLRATE_D": (0.0, 0.01),
    "MC_PITCHRATE_P": (0.01, 0.6),
    "MC_PITCHRATE_I": (0.0, None),
    "MC_PITCHRATE_D": (0.0, None),
    "MC_YAWRATE_P": (0.0, 0.6),
    "MC_YAWRATE_I": (0.0, None),
    "MC_YAWRATE_D": (0.0, None),
    # the settings (static fields: not tuned)
    "MPC_THR_HOVER": (0.1, 0.8),
    "MPC_THR_MIN": (0.05, 0.5),
    "MPC_THR_MAX": (0.0, 1.0),
    "MPC_THR_XY_MARG": (0.0, 0.5),
    "MPC_TILTMAX_AIR": (20.0, 89.0),
    "MPC_XY_VEL_MAX": (0.0, 20.0),
    "MPC_Z_VEL_MAX_UP": (0.5, 8.0),
    "MPC_Z_VEL_MAX_DN": (0.5, 4.0),
    "MPC_VELD_LP": (0.0, 50.0),
    "MC_YAW_WEIGHT": (0.0, 1.0),
    "MC_ROLLRATE_MAX": (0.0, 1800.0),
    "MC_PITCHRATE_MAX": (0.0, 1800.0),
    "MC_YAWRATE_MAX": (0.0, 1800.0),
    "MC_ROLLRATE_FF": (0.0, None),
    "MC_PITCHRATE_FF": (0.0, None),
    "MC_YAWRATE_FF": (0.0, None),
    "MC_ROLLRATE_K": (0.01, 5.0),
    "MC_PITCHRATE_K": (0.01, 5.0),
    "MC_YAWRATE_K": (0.01, 5.0),
    "MC_RR_INT_LIM": (0.0, None),
    "MC_PR_INT_LIM": (0.0, None),
    "MC_YR_INT_LIM": (0.0, None),
    "IMU_DGYRO_CUTOFF": (0.0, 1000.0),
    # PX4's hover-thrust estimator (mc_hover_thrust_estimator) and its use
    "MPC_USE_HTE": (0, 1),
    "HTE_HT_NOISE": (0.0001, 1.0),
    "HTE_ACC_GATE": (1.0, 10.0),
    "HTE_HT_ERR_INIT": (0.0, 1.0),
    "HTE_THR_RANGE": (0.01, 0.4),
    "MPC_TKO_RAMP_T": (0.0, 5.0),
    # the control allocator (control_allocator: ControlAllocationSequentialDesaturation)
    "MC_AIRMODE": (0, 2),
}

#: The hover-thrust estimator's parameters: PX4's name -> our Px4Params field.
HTE_FIELDS = {
    "HTE_HT_NOISE": "ht_noise",
    "HTE_ACC_GATE": "acc_gate",
    "HTE_HT_ERR_INIT": "ht_err_init",
    "HTE_THR_RANGE": "thr_range",
    "MPC_TKO_RAMP_T": "takeoff_time",
}

#: The integer parameters (MAVLink type INT32); every other one is REAL32.
INT_PARAMS = ("MPC_USE_HTE", "MC_AIRMODE")

#: The tuned parameters (pytree leaves); the others are static settings.
GAIN_NAMES = tuple(list(PX4_RANGES)[:20])

_G = 9.80665  # PX4's CONSTANTS_ONE_G [m/s²]


def _static(default):
    return dataclasses.field(default=default, metadata=dict(static=True))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Px4Gains:
    """PX4's parameters, by PX4's names and in PX4's units (v1.15 defaults): gains [1/s,
    1/s², normalised torque per rad/s ...] as leaves; limits and filters as static
    settings. ``MPC_THR_HOVER`` ``None``: this airframe's ``m̂ g / T_max``.
    ``MPC_USE_HTE`` 1 (PX4's default): the hover thrust is PX4's hover-thrust estimate
    (:mod:`~agriuav_jax.flight.hover_thrust`, parameters ``estimator``: ``HTE_*``,
    ``MPC_TKO_RAMP_T``), 0: ``MPC_THR_HOVER``. ``MC_AIRMODE`` (PX4's default 0) is the
    control allocation's (:mod:`~agriuav_jax.flight.allocation`, PX4's sequential
    desaturation: 1 and 2 may raise the thrust to keep roll and pitch, 2 yaw too)."""

    MPC_XY_P: Array = 0.95
    MPC_Z_P: Array = 1.0
    MPC_XY_VEL_P_ACC: Array = 1.8
    MPC_XY_VEL_I_ACC: Array = 0.4
    MPC_XY_VEL_D_ACC: Array = 0.2
    MPC_Z_VEL_P_ACC: Array = 4.0
    MPC_Z_VEL_I_ACC: Array = 2.0
    MPC_Z_VEL_D_ACC: Array = 0.0
    MC_ROLL_P: Array = 6.5
    MC_PITCH_P: Array = 6.5
    MC_YAW_P: Array = 2.8
    MC_ROLLRATE_P: Array = 0.15
    MC_ROLLRATE_I: Array = 0.2
    MC_ROLLRATE_D: Array = 0.003
    MC_PITCHRATE_P: Array = 0.15
    MC_PITCHRATE_I: Array = 0.2
    MC_PITCHRATE_D: Array = 0.003
    MC_YAWRATE_P: Array = 0.2
    MC_YAWRATE_I: Array = 0.1
    MC_YAWRATE_D: Array = 0.0
    MPC_THR_HOVER: float | None = _static(None)
    MPC_THR_MIN: float = _static(0.12)
    MPC_THR_MAX: float = _static(1.0)
    MPC_THR_XY_MARG: float = _static(0.3)
    MPC_TILTMAX_AIR: float = _static(45.0)
    MPC_XY_VEL_MAX: float = _static(12.0)
    MPC_Z_VEL_MAX_UP: float = _static(3.0)
    MPC_Z_VEL_MAX_DN: float = _static(1.5)
    MPC_VELD_LP: float = _static(5.0)
    MC_YAW_WEIGHT: float = _static(0.4)
    MC_ROLLRATE_MAX: float = _static(220.0)
    MC_PITCHRATE_MAX: float = _static(220.0)
    MC_YAWRATE_MAX: float = _static(200.0)
    MC_ROLLRATE_FF: float = _static(0.0)
    MC_PITCHRATE_FF: float = _static(0.0)
    MC_YAWRATE_FF: float = _static(0.0)
    MC_ROLLRATE_K: float = _static(1.0)
    MC_PITCHRATE_K: float = _static(1.0)
    MC_YAWRATE_K: float = _static(1.0)
    MC_RR_INT_LIM: float = _static(0.3)
    MC_PR_INT_LIM: float = _static(0.3)
    MC_YR_INT_LIM: float = _static(0.3)
    IMU_DGYRO_CUTOFF: float = _static(30.0)
    MPC_USE_HTE: int = _static(1)
    MC_AIRMODE: int = _static(0)
    estimator: Px4Params = dataclasses.field(default_factory=Px4Params)
    allocation: str | None = allocation_field()


class Px4State(NamedTuple):
    """The controller's state (batch last)."""

    vel_int: Array  # shape=(3, *batch), velocity integral [m/s²]
    veld: Array  # shape=(3, *batch), the low-passed measured acceleration [m/s²]
    rate_int: Array  # shape=(3, *batch), rate integrals [normalised torque]
    rate_prev: Array  # shape=(3, *batch), the rates of the last attitude update [rad/s]
    dgyro: Array  # shape=(4, 3, *batch), the Butterworth filter's last inputs and outputs
    belief: object = None  # the hover-thrust estimator's (belief.Belief), with MPC_USE_HTE
    acc_z: Array | None = None  # shape=(*batch), the last vertical acceleration setpoint [m/s²]
    # (PX4's hover-thrust update reads it), with MPC_USE_HTE


class Px4Setpoint(NamedTuple):
    """What the position loop hands the attitude loop (held between its updates)."""

    thrust: Array  # shape=(*batch), collective thrust, normalised (× 4 T_r for newtons)
    q_sp: Array  # shape=(4, *batch), the attitude asked for (scalar first)
    euler: Array  # shape=(3, *batch), the same as Euler angles [rad] (the metrics')


# --- quaternions, scalar first, batch last ----------------------------------------------------


def _qmul(a: Array, b: Array) -> Array:
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _qconj(q: Array) -> Array:
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype).reshape((4,) + (1,) * (q.ndim - 1))


def _qz(q: Array) -> Array:
    """The body z axis in the world (third column of the rotation)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def _canonical(q: Array) -> Array:
    return jnp.where(q[0:1] < 0.0, -q, q)


def quat_between(src: Array, dst: Array, eps: float = 1e-5) -> Array:
    """PX4's ``Quaternion(src, dst)`` (matrix library): the shortest rotation (4, *batch) of
    ``src`` onto ``dst`` (3, *batch), ``(src·dst + |src||dst|, src × dst)`` normalised; for
    opposite vectors (``|src × dst| < eps`` and ``src·dst < 0``) a half-turn about
    ``src × e_k``, ``e_k`` the axis of ``src``'s smallest component. Both branches are
    finite, so the law's gradient is finite at and near the corner case."""
    cr = cross(src, dst)
    dot = jnp.sum(src * dst, axis=0)
    normal = jnp.concatenate(
        [(dot + jnp.sqrt(jnp.sum(src * src, 0) * jnp.sum(dst * dst, 0)))[None], cr]
    )
    a = jnp.abs(src)
    pick_x = (a[0] < a[1]) & (a[0] < a[2])
    pick_y = ~(a[0] < a[1]) & (a[1] < a[2])
    axis = jnp.stack([pick_x, pick_y, ~(pick_x | pick_y)]).astype(src.dtype)
    corner = jnp.concatenate([jnp.zeros_like(dot)[None], cross(src, axis)])
    opposite = (jnp.sum(cr * cr, axis=0) < eps * eps) & (dot < 0.0)
    return normalize(jnp.where(opposite[None], corner, normal))


def _vec3(a, b, c, like: Array) -> Array:
    """Three per-axis parameters as a (3, *batch)-broadcastable column."""
    return jnp.stack([against(a, like[0]), against(b, like[0]), against(c, like[0])])


# --- the loops ---------------------------------------------------------------------------------


def hover_thrust(gains: Px4Gains, uav: UAVParams) -> float:
    """``MPC_THR_HOVER``, or this airframe's ``m̂ g / T_max`` [normalised]."""
    if gains.MPC_THR_HOVER is not None:
        return gains.MPC_THR_HOVER
    return uav.m_hat * uav.g / max_thrust(uav)


def _estimator(gains: Px4Gains):
    return gains.estimator if gains.MPC_USE_HTE else None


def _init(gains: Px4Gains, uav: UAVParams, batch_shape, dtype) -> Px4State:
    z = jnp.zeros((3,) + tuple(batch_shape), dtype)
    b = belief.optional_init(_estimator(gains), uav, batch_shape, dtype)
    acc_z = jnp.zeros(tuple(batch_shape), dtype) if gains.MPC_USE_HTE else None
    return Px4State(z, z, z, z, filters.biquad_init(z), b, acc_z)


# --- ControlMath and the hover-thrust update, as PX4 names them ------------------------------

#: float32's machine epsilon: PX4's ``FLT_EPSILON`` in ControlMath's corner cases.
_FLT_EPSILON = float(np.finfo(np.float32).eps)


def constrain_xy(v0: Array, v1: Array, vmax) -> Array:
    """PX4's ``ControlMath::constrainXY``: ``v0 + v1`` (2, *batch) limited to norm ``vmax``,
    ``v0`` (the position-error part) kept whole before any of ``v1`` (the feed-forward):
    the sum when it fits; ``v0`` scaled to ``vmax`` when ``v0`` alone reaches it (or
    ``v1 ≈ v0``); ``v1`` scaled when ``v0 ≈ 0``; else ``v0 + s u1`` with ``s ≥ 0`` the root
    of ``|v0 + s u1| = vmax``. Written with safe norms so that the gradient is finite."""
    tiny = 1e-30
    n0_sq, n1_sq = jnp.sum(v0 * v0, axis=0), jnp.sum(v1 * v1, axis=0)
    s = v0 + v1
    d = v1 - v0
    n0 = jnp.sqrt(jnp.maximum(n0_sq, tiny))
    u1 = v1 / jnp.sqrt(jnp.maximum(n1_sq, tiny))[None]
    m = jnp.sum(u1 * v0, axis=0)
    c = n0_sq - vmax * vmax
    root = v0 + u1 * (-m + jnp.sqrt(jnp.maximum(m * m - c, tiny)))[None]
    along_v0 = v0 * (vmax / n0)[None]
    out = jnp.where((n0_sq < 1e-6)[None], u1 * vmax, root)
    out = jnp.where((jnp.sum(d * d, axis=0) < 1e-6)[None], along_v0, out)
    out = jnp.where((n0_sq >= vmax * vmax)[None], along_v0, out)
    return jnp.where((jnp.sum(s * s, axis=0) <= vmax * vmax)[None], s, out)


def limit_tilt(body_unit: Array, world_unit: Array, max_angle: float) -> Array:
    """PX4's ``ControlMath::limitTilt``: the unit vector ``body_unit`` (3, *batch) within
    ``max_angle`` [rad] of ``world_unit``, turned towards it in their common plane (a
    vector opposite ``world_unit`` is turned about x, PX4's corner case)."""
    dot = jnp.sum(body_unit * world_unit, axis=0)
    rej = body_unit - dot[None] * world_unit
    rej_sq = jnp.sum(rej * rej, axis=0)
    rej = jnp.where((rej_sq < _FLT_EPSILON)[None], rej.at[0].set(1.0), rej)
    unit = rej / jnp.sqrt(jnp.sum(rej * rej, axis=0))[None]
    limited = math.cos(max_angle) * world_unit + math.sin(max_angle) * unit
    return jnp.where((dot >= math.cos(max_angle))[None], body_unit, limited)


def thrust_to_attitude(thrust_vec: Array, yaw: Array | None = None) -> tuple[Array, Array]:
    """PX4's ``thrustToAttitude`` (``bodyzToAttitude`` of minus the thrust in NED): ``b3``
    along the thrust vector (3, *batch) (level when it is zero), ``b1 = y_C × b3`` with
    ``y_C = (−sin ψ, cos ψ, 0)`` (``yaw`` ψ [rad], 0 when ``None``), reversed when inverted
    so that the nose stays in front, pointing down when the thrust is horizontal;
    ``b2 = b3 × b1``. **Returns:** the Euler angles (3, *batch) and quaternion (4, *batch)."""
    zero = jnp.sum(thrust_vec * thrust_vec, axis=0) < _FLT_EPSILON
    b3 = normalize(jnp.where(zero[None], thrust_vec.at[2].set(1.0), thrust_vec))
    if yaw is None:
        y_c = jnp.zeros_like(b3).at[1].set(1.0)
    else:
        yaw = jnp.broadcast_to(yaw, b3.shape[1:])
        y_c = jnp.stack([-jnp.sin(yaw), jnp.cos(yaw), jnp.zeros_like(yaw)])
    b1 = cross(y_c, b3)
    b1 = jnp.where((b3[2] < 0.0)[None], -b1, b1)
    down = jnp.zeros_like(b3).at[2].set(-1.0)
    b1 = normalize(jnp.where((jnp.abs(b3[2]) < 1e-6)[None], down, b1))
    b2 = cross(b3, b1)
    euler = euler_from_matrix(jnp.stack([b1, b2, b3], axis=1))
    return euler, quat_from_euler(euler)


def update_hover_thrust(vel_int: Array, acc_z: Array, ht_old, ht_new) -> Array:
    """PX4's ``PositionControl::updateHoverThrust``: the velocity integral (3, *batch)
    [m/s²] after the hover thrust changes from ``ht_old`` to ``ht_new`` [normalised], its
    vertical part moved so that the vertical thrust ``h (g + a_z) / g`` of the last
    acceleration setpoint ``acc_z`` (*batch) [m/s²] is unchanged (bumpless); the
    horizontal integrals are untouched."""
    shift = (acc_z + _G) * (ht_old / ht_new) - _G - acc_z
    return vel_int.at[2].add(shift)


class Px4Local(NamedTuple):
    """The position loop's local setpoints (PX4's ``vehicle_local_position_setpoint``), in
    this simulator's frame: ``vel_sp`` (3, *batch) [m/s], ``acc_sp`` (3, *batch) [m/s²],
    ``thrust`` (3, *batch) the thrust vector [normalised]."""

    vel_sp: Array
    acc_sp: Array
    thrust: Array


def position_control(gains: Px4Gains, uav: UAVParams, state: Px4State, inp, ref, dt):
    """One update of PX4's ``PositionControl`` (module docstring) on the estimate ``inp``
    (:class:`~agriuav_jax.flight.base.PositionInput`) and the reference ``ref = (p, v, a)``
    (3, *batch) each, ``dt`` [s]. **Returns:** ``(state, Px4Local, Px4Setpoint)``."""
    p_ref, v_ref, a_ref = ref
    pos, vel = inp.pos, inp.vel
    ht, vel_int = hover_thrust(gains, uav), state.vel_int
    if gains.MPC_USE_HTE:  # the estimate's hover thrust, the thrust kept continuous (PX4)
        b, before, mass = belief.update(gains.estimator, uav, state.belief, inp.accel, vel, dt)
        ht_old, ht = (m * uav.g / max_thrust(uav) for m in (before, mass))
        vel_int = update_hover_thrust(vel_int, state.acc_z, ht_old, ht)
        state = state._replace(belief=b)
    # position P -> velocity setpoint: the position error's part before the feed-forward
    p_gain = _vec3(gains.MPC_XY_P, gains.MPC_XY_P, gains.MPC_Z_P, vel)
    v_pos = p_gain * (p_ref - pos)
    v_xy = constrain_xy(v_pos[0:2], v_ref[0:2], gains.MPC_XY_VEL_MAX)
    v_z = jnp.clip(v_ref[2] + v_pos[2], -gains.MPC_Z_VEL_MAX_DN, gains.MPC_Z_VEL_MAX_UP)
    v_sp = jnp.concatenate([v_xy, v_z[None]])
    # velocity PID, the derivative on the measured acceleration (first-order low-pass)
    alpha = filters.lowpass_alpha(gains.MPC_VELD_LP, dt)
    veld = state.veld + alpha * (inp.accel - state.veld)
    e_v = v_sp - vel
    kp = _vec3(gains.MPC_XY_VEL_P_ACC, gains.MPC_XY_VEL_P_ACC, gains.MPC_Z_VEL_P_ACC, vel)
    ki = _vec3(gains.MPC_XY_VEL_I_ACC, gains.MPC_XY_VEL_I_ACC, gains.MPC_Z_VEL_I_ACC, vel)
    kd = _vec3(gains.MPC_XY_VEL_D_ACC, gains.MPC_XY_VEL_D_ACC, gains.MPC_Z_VEL_D_ACC, vel)
    vel_int = vel_int.at[2].set(jnp.clip(vel_int[2], -_G, _G))
    a_sp = a_ref + kp * e_v + vel_int - kd * veld
    # acceleration -> thrust vector (normalised), tilt-limited
    body = normalize(jnp.stack([a_sp[0], a_sp[1], jnp.full_like(a_sp[2], _G)]))
    up = jnp.zeros_like(body).at[2].set(1.0)
    body = limit_tilt(body, up, math.radians(gains.MPC_TILTMAX_AIR))
    collective = ht * (1.0 + a_sp[2] / _G) / body[2]
    collective = jnp.maximum(collective, gains.MPC_THR_MIN)
    thr = body * collective[None]
    # vertical anti-windup, thrust saturation (vertical first, a horizontal margin kept)
    e_z = jnp.where(
        ((thr[2] <= gains.MPC_THR_MIN) & (e_v[2] <= 0.0))
        | ((thr[2] >= gains.MPC_THR_MAX) & (e_v[2] >= 0.0)),
        0.0,
        e_v[2],
    )
    t_xy = jnp.sqrt(thr[0] ** 2 + thr[1] ** 2 + 1e-30)
    margin = jnp.minimum(t_xy, gains.MPC_THR_XY_MARG)
    t_z = jnp.minimum(thr[2], jnp.sqrt(gains.MPC_THR_MAX**2 - margin**2))
    t_xy_max = jnp.sqrt(jnp.maximum(gains.MPC_THR_MAX**2 - t_z**2, 1e-30))
    scale = jnp.minimum(1.0, t_xy_max / t_xy)
    thr = jnp.stack([thr[0] * scale, thr[1] * scale, t_z])
    # tracking anti-windup on the horizontal integral (Rundqwist 1990, PX4's gain 2 / P)
    produced = thr[0:2] * jnp.broadcast_to(_G / ht, thr.shape[1:])[None]
    want = a_sp[0:2]
    saturated = jnp.sum(want * want, axis=0) > jnp.sum(produced * produced, axis=0)
    arw = 2.0 / against(gains.MPC_XY_VEL_P_ACC, vel[0])[None]
    e_xy = jnp.where(saturated[None], e_v[0:2] - arw * (want - produced), e_v[0:2])
    e_i = jnp.concatenate([e_xy, e_z[None]])
    vel_int = vel_int + ki * e_i * dt
    euler, q_sp = thrust_to_attitude(thr)
    sp = Px4Setpoint(jnp.sqrt(jnp.sum(thr * thr, axis=0)), q_sp, euler)
    state = state._replace(vel_int=vel_int, veld=veld)
    if state.acc_z is not None:
        state = state._replace(acc_z=a_sp[2])
    return state, Px4Local(v_sp, a_sp, thr), sp


def _position(gains: Px4Gains, uav: UAVParams, cfg, state: Px4State, inp, ref, dt):
    state, _, sp = position_control(gains, uav, state, inp, ref, dt)
    return state, sp


def attitude_control(gains: Px4Gains, q: Array, qd: Array) -> Array:
    """PX4's ``AttitudeControl::update`` (v1.15): the body-rate setpoint (3, *batch) [rad/s]
    taking the attitude ``q`` to ``qd`` (4, *batch, unit, scalar first): P on the quaternion
    error, the thrust-axis alignment first and ``MC_YAW_WEIGHT`` of the remaining yaw
    (PX4's fallback to the full attitude when the two thrust axes are opposite), clamped to
    ``MC_*RATE_MAX``."""
    yaw_w = gains.MC_YAW_WEIGHT
    tilt = quat_between(_qz(q), _qz(qd))
    degenerate = (jnp.abs(tilt[1]) > 1.0 - 1e-5) | (jnp.abs(tilt[2]) > 1.0 - 1e-5)
    qd_red = jnp.where(degenerate[None], qd, _qmul(tilt, q))
    dyaw = _canonical(_qmul(_qconj(qd_red), qd))
    half = _math.atan2(dyaw[3], dyaw[0])  # = acos(w) = asin(z) of this pure yaw rotation
    z = jnp.zeros_like(half)
    qd = _qmul(qd_red, jnp.stack([jnp.cos(yaw_w * half), z, z, jnp.sin(yaw_w * half)]))
    eq = 2.0 * _canonical(_qmul(_qconj(q), qd))[1:]
    yaw_p = gains.MC_YAW_P / yaw_w if yaw_w > 1e-4 else gains.MC_YAW_P
    rate_sp = eq * _vec3(gains.MC_ROLL_P, gains.MC_PITCH_P, yaw_p, eq)
    lim = np.radians([gains.MC_ROLLRATE_MAX, gains.MC_PITCHRATE_MAX, gains.MC_YAWRATE_MAX])
    lim = jnp.asarray(lim, eq.dtype).reshape((3,) + (1,) * (eq.ndim - 1))
    return jnp.clip(rate_sp, -lim, lim)


def _axes(values, like: Array) -> Array:
    """Three static per-axis settings as a (3, 1, ...) column in ``like``'s dtype."""
    return jnp.asarray(values, like.dtype).reshape((3,) + (1,) * (like.ndim - 1))


def rate_control(gains: Px4Gains, rate_int: Array, rate: Array, rate_sp: Array, w_dot, dt):
    """PX4's ``RateControl::update``: the normalised torque (3, *batch) ``K ⊙ (P ⊙ e + ∫ −
    D ⊙ ω̇) + FF ⊙ ω_sp`` of the rate error ``e = rate_sp − rate`` [rad/s], ``w_dot`` the
    filtered angular acceleration [rad/s²], and the integral after ``dt`` [s] (PX4's
    ``1 − (e / 400°/s)²`` weighting, clamped to ``MC_*_INT_LIM``). **Returns:**
    ``(torque, rate_int)``."""
    k = (gains.MC_ROLLRATE_K, gains.MC_PITCHRATE_K, gains.MC_YAWRATE_K)
    p = (gains.MC_ROLLRATE_P, gains.MC_PITCHRATE_P, gains.MC_YAWRATE_P)
    i = (gains.MC_ROLLRATE_I, gains.MC_PITCHRATE_I, gains.MC_YAWRATE_I)
    d = (gains.MC_ROLLRATE_D, gains.MC_PITCHRATE_D, gains.MC_YAWRATE_D)
    kp, ki, kd = (_vec3(*(a * b for a, b in zip(k, g, strict=True)), rate) for g in (p, i, d))
    ff = _axes([gains.MC_ROLLRATE_FF, gains.MC_PITCHRATE_FF, gains.MC_YAWRATE_FF], rate)
    e_w = rate_sp - rate
    torque = kp * e_w + rate_int - kd * w_dot + ff * rate_sp
    i_factor = jnp.maximum(0.0, 1.0 - (e_w / math.radians(400.0)) ** 2)
    lim = _axes([gains.MC_RR_INT_LIM, gains.MC_PR_INT_LIM, gains.MC_YR_INT_LIM], rate)
    return torque, jnp.clip(rate_int + i_factor * ki * e_w * dt, -lim, lim)


def _attitude(gains: Px4Gains, uav: UAVParams, cfg, state: Px4State, sp: Px4Setpoint, inp, dt):
    w = inp.rates
    rate_sp = attitude_control(gains, quat_from_euler(inp.ang), sp.q_sp)
    # the measured angular acceleration: the rates' difference, low-passed (IMU_DGYRO_CUTOFF)
    raw = (w - state.rate_prev) / dt
    w_dot, dgyro = filters.biquad(
        filters.butterworth2(gains.IMU_DGYRO_CUTOFF, dt), state.dgyro, raw
    )
    torque_n, rate_int = rate_control(gains, state.rate_int, w, rate_sp, w_dot, dt)
    # PX4's normalised thrust and torque on this airframe (module docstring)
    t_r = uav.b * uav.omega_max**2
    r = math.sqrt(2.0) * uav.arm * t_r
    scale = _axes([r, r, 4.0 * uav.d / uav.b * t_r], w)
    wrench = jnp.concatenate([(sp.thrust * 4.0 * t_r)[None], torque_n * scale])
    state = state._replace(rate_int=rate_int, rate_prev=w, dgyro=dgyro)
    if state.belief is not None:
        state = state._replace(belief=belief.record(state.belief, wrench[0], inp.ang))
    return state, wrench


def hover_setpoint(gains, uav: UAVParams, mass, batch_shape, dtype) -> Px4Setpoint:
    """Hover with ``mass`` [kg]: the thrust ``m g / T_max``, level."""
    shape = tuple(batch_shape)
    t = jnp.full(shape, mass * uav.g / max_thrust(uav), dtype)
    q = jnp.zeros((4,) + shape, dtype).at[0].set(1.0)
    return Px4Setpoint(t, q, jnp.zeros((3,) + shape, dtype))


def _mass_belief(gains, uav: UAVParams, state: Px4State) -> Array:
    """The mass its hover thrust means: ``h T_max / g`` (the estimate's with MPC_USE_HTE)."""
    if state.belief is None:
        return jnp.asarray(hover_thrust(gains, uav) * max_thrust(uav) / uav.g)
    return belief.mass(gains.estimator, uav, state.belief)


def _trim_guess(gains: Px4Gains, uav: UAVParams, mass, state: Px4State, timing):
    """The vertical velocity integral whose thrust carries ``mass`` [kg] (at most 1 g, PX4's
    clamp: beyond ``2 h T_max / g`` the loop holds height only with a position error)."""
    ht = hover_thrust(gains, uav)
    if gains.MPC_USE_HTE:  # the estimate at the mass, within its range: the integral the rest
        state = state._replace(belief=belief.trim(gains.estimator, uav, mass, state.belief, timing))
        ht = belief.mass(gains.estimator, uav, state.belief) * uav.g / max_thrust(uav)
    need = _G * (mass * uav.g / (max_thrust(uav) * ht) - 1.0)
    vz = jnp.clip(jnp.asarray(need, state.vel_int.dtype), -_G, _G)
    state = state._replace(vel_int=state.vel_int.at[2].set(vz))
    if state.acc_z is not None:  # at rest the acceleration setpoint is the integral
        state = state._replace(acc_z=jnp.broadcast_to(state.vel_int[2], state.acc_z.shape))
    return state


def _check(gains: Px4Gains, lead: tuple[int, ...]) -> None:
    for name in GAIN_NAMES:
        if np.shape(getattr(gains, name)) != lead:
            raise ValueError(f"{name} must have shape {lead}, got {np.shape(getattr(gains, name))}")


def check_range(name: str, value: float, where: str) -> None:
    """``ValueError`` naming the parameter, its value and PX4's range when it is outside."""
    lo, hi = PX4_RANGES[name]
    if (
        not math.isfinite(value)
        or (lo is not None and value < lo)
        or (hi is not None and value > hi)
    ):
        rng = f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
        raise ValueError(f"{where}: {name} = {value!r} is outside PX4's range {rng}")


def _value(gains: Px4Gains, name: str):
    if name in HTE_FIELDS:
        return float(np.asarray(getattr(gains.estimator, HTE_FIELDS[name])))
    if name in INT_PARAMS:
        return int(getattr(gains, name))
    v = getattr(gains, name)
    return None if v is None else float(np.asarray(v))


def resolved(gains: Px4Gains, uav: UAVParams = UAVParams()) -> dict[str, float]:
    """Every parameter's value (the hover thrust resolved for ``uav``), PX4's names."""
    out = {n: _value(gains, n) for n in PX4_RANGES if n != "MPC_THR_HOVER"}
    return {**out, "MPC_THR_HOVER": float(hover_thrust(gains, uav))}


def _to_dict(gains: Px4Gains) -> dict:
    # MPC_THR_HOVER left out when it is this airframe's (None: m̂ g / T_max)
    values = {n: _value(gains, n) for n in PX4_RANGES}
    return {n: v for n, v in values.items() if v is not None}


def from_values(data: dict, where: str) -> Px4Gains:
    """Parameters from PX4's names (a gains file's fields or a .params file's rows): every
    name known, every value finite and in PX4's range; absent ones take the defaults."""
    check_keys(data, set(PX4_RANGES), where, "px4")
    values, hte = {}, {}
    for name, v in data.items():
        v = as_number(v, f"{where}: {name}")
        check_range(name, v, where)
        if name in INT_PARAMS:
            if v != int(v):
                raise ValueError(f"{where}: {name} must be an integer, got {v!r}")
            v = int(v)
        (hte if name in HTE_FIELDS else values)[name] = v
    est = Px4Params(**{HTE_FIELDS[n]: v for n, v in hte.items()})
    return Px4Gains(**values, estimator=est)


PX4_CASCADE = Controller.from_hooks(
    globals(),
    name="px4",
    params_type=Px4Gains,
    attitude_reference=lambda sp: sp.euler,
    from_dict=from_values,
    seed=lambda lmi, uav=UAVParams(): Px4Gains(),  # any airframe's (their docstrings)
    lead_shape=lambda gains: tuple(jnp.shape(gains.MPC_XY_P)),
    needs_accel=True,
    allocation=lambda gains: Allocation("px4", gains.MC_AIRMODE),
    doc="PX4's multicopter cascade (v1.15 defaults, PX4's parameter names and units)",
)
