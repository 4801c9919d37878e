"""PX4's own unit tests, ported: every case of PX4-Autopilot's ``PositionControlTest.cpp``,
``ControlMathTest.cpp``, ``AttitudeControlTest.cpp`` and ``rate_control_test.cpp`` that maps
onto :mod:`agriuav_jax.flight.px4`, with PX4's inputs and tolerances (docs/controllers.md
names the PX4 version these files come from).

**The frame change, written once.** PX4 works in North-East-Down with a front-right-down
body; this simulator in North-West-Up with a front-left-up body. The two are related by the
half-turn about x, ``F = diag(1, -1, -1)`` (its own inverse, a rotation), so a vector maps
as ``F v``, a quaternion ``(w, x, y, z)`` as ``(w, x, -y, -z)``, Euler angles ``(φ, θ, ψ)``
as ``(φ, -θ, -ψ)``, a thrust vector as ``F t`` (PX4's points up as ``-z``, ours as ``+z``),
and PX4's body ``z`` (down) as minus our ``b3`` (up, along the thrust).

**Setpoints.** PX4 marks an absent setpoint with NaN; our reference is always a full
``(p, v, a)``. A case maps when its absent entries have a value with the same effect: an
absent position is the vehicle's own (no position error), an absent velocity with a
position present is zero feed-forward, an absent position and velocity is the vehicle's
velocity (no velocity error), an absent acceleration is zero (:func:`_reference`).

**Cases that do not map**, with the reason:

- ``PositionControlTest``: ``EmptySetpoint`` (the outputs of a controller object before
  its first update: our loop is a pure function with no such object);
  ``SetpointValiditySimple``, ``SetpointValidityAllCombinations``, ``InvalidState``,
  ``IntegratorWindupWithInvalidSetpoint`` (what PX4 does with NaN-as-absent setpoints and
  states: our reference and state are always complete); the position echo of
  ``InputCombinationsPosition`` (we output no position setpoint; its finite-output part
  maps and is below).
- ``ControlMathTest``: ``CrossSphereLine`` (a flight task's waypoint logic: we hand the
  reference to the position controller), ``addIfNotNan`` (NaN-as-absent).
- ``AttitudeControlTest``: the ``AttitudeControlFeedforwardTest`` cases (the attitude
  reference model ``MC_REF_W_N`` came after v1.15 and is not modelled).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agriuav_jax import UAVParams
from agriuav_jax.flight import px4
from agriuav_jax.flight.base import PositionInput
from agriuav_jax.flight.px4 import Px4Gains

P = UAVParams()

# -- the frame change (NED/FRD <-> NWU/FLU) -------------------------------------------------------

_F = np.array([1.0, -1.0, -1.0])


def vec(v):
    """A vector either way (``F`` is its own inverse)."""
    return _F * np.asarray(v, float)


def quat(q):
    """A quaternion (scalar first) either way."""
    w, x, y, z = np.asarray(q, float)
    return np.array([w, x, -y, -z])


def euler(e):
    """Euler angles (roll, pitch, yaw) either way."""
    return _F * np.asarray(e, float)


def canonical(q):
    """matrix::Quaternion::canonical: the first component beyond FLT_EPSILON made positive."""
    q = np.asarray(q, float)
    for c in q:
        if abs(c) > np.finfo(np.float32).eps:
            return q * np.sign(c)
    return q


def qmul(a, b):
    return np.asarray(px4._qmul(jnp.asarray(a), jnp.asarray(b)))


def axis_angle(v):
    """matrix::AxisAnglef -> Quatf: rotation by |v| about v."""
    v = np.asarray(v, float)
    angle = np.linalg.norm(v)
    if angle < 1e-10:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * v / angle])


def body_z_ned(q_ours):
    """PX4's ``Quatf(q_d).dcm_z()`` (body z, down) of our attitude quaternion, in NED."""
    return vec(-np.asarray(px4._qz(jnp.asarray(q_ours))))


# -- PositionControlTest ---------------------------------------------------------------------------

#: PositionControlBasicTest's settings: thrust limits [0.1, 0.9], margin 0.3, tilt 1 rad.
MAXIMUM_THRUST = 0.9
HORIZONTAL_THRUST_MARGIN = 0.3


def _basic(tilt=1.0, hover=0.5):
    """PositionControlBasicTest's controller: position gains 1, velocity P, I and D 20,
    velocity limits 1, thrust in [0.1, 0.9], margin 0.3, tilt ``tilt`` rad, hover thrust
    ``hover`` (no hover-thrust estimator: PX4's test sets it)."""
    return dataclasses.replace(
        Px4Gains(),
        MPC_XY_P=1.0,
        MPC_Z_P=1.0,
        MPC_XY_VEL_P_ACC=20.0,
        MPC_XY_VEL_I_ACC=20.0,
        MPC_XY_VEL_D_ACC=20.0,
        MPC_Z_VEL_P_ACC=20.0,
        MPC_Z_VEL_I_ACC=20.0,
        MPC_Z_VEL_D_ACC=20.0,
        MPC_XY_VEL_MAX=1.0,
        MPC_Z_VEL_MAX_UP=1.0,
        MPC_Z_VEL_MAX_DN=1.0,
        MPC_THR_MIN=0.1,
        MPC_THR_MAX=MAXIMUM_THRUST,
        MPC_THR_XY_MARG=HORIZONTAL_THRUST_MARGIN,
        MPC_TILTMAX_AIR=math.degrees(tilt),
        MPC_THR_HOVER=hover,
        MPC_USE_HTE=0,
    )


def _reference(pos=(None,) * 3, vel=(None,) * 3, acc=(None,) * 3, state_pos=0.0, state_vel=0.0):
    """PX4's setpoint (NED, None for NaN) as our (p, v, a) reference (NWU), per axis (module
    docstring): absent position -> the vehicle's; absent velocity -> 0 with a position, the
    vehicle's without; absent acceleration -> 0."""
    p, v, a = np.zeros(3), np.zeros(3), np.zeros(3)
    sp, sv = np.broadcast_to(state_pos, 3), np.broadcast_to(state_vel, 3)
    for i in range(3):
        p[i] = sp[i] if pos[i] is None else pos[i]
        v[i] = (sv[i] if pos[i] is None else 0.0) if vel[i] is None else vel[i]
        a[i] = 0.0 if acc[i] is None else acc[i]
    return tuple(jnp.asarray(vec(x)) for x in (p, v, a))


def _run(gains, ref, state=None, dt=0.1):
    """PositionControl::update(dt) from rest at the origin: (state, local setpoints (NWU),
    attitude setpoint)."""
    if state is None:
        state = px4._init(gains, P, (), jnp.float64)
    z = jnp.zeros(3)
    inp = PositionInput(z, z, z)
    return px4.position_control(gains, P, state, inp, ref, dt)


def _check_direction(local, sp):
    thrust = vec(local.thrust)  # NED
    assert thrust[0] > 0 and thrust[1] > 0 and thrust[2] < 0
    body_z = body_z_ned(sp.q_sp)
    assert body_z[0] < 0 and body_z[1] < 0 and body_z[2] > 0


def test_position_direction():
    _, local, sp = _run(_basic(), _reference(pos=(0.1, 0.1, -0.1)))
    _check_direction(local, sp)


def test_velocity_direction():
    _, local, sp = _run(_basic(), _reference(vel=(0.1, 0.1, -0.1)))
    _check_direction(local, sp)


def _tilt(sp):
    return math.acos(float(body_z_ned(sp.q_sp) @ np.array([0.0, 0.0, 1.0])))


def test_tilt_limit():
    ref = _reference(pos=(10.0, 10.0, -0.0))
    _, _, sp = _run(_basic(tilt=1.0), ref)
    assert 0.0 < _tilt(sp) <= 1.0 + 1e-12
    _, _, sp = _run(_basic(tilt=0.5), ref)
    assert 0.0 < _tilt(sp) <= 0.50001


def test_velocity_limit():
    _, local, _ = _run(_basic(), _reference(pos=(10.0, 10.0, -10.0)))
    v = vec(local.vel_sp)
    assert np.hypot(v[0], v[1]) <= 1.0 + 1e-12
    assert abs(v[2]) <= 1.0


def test_position_control_max_thrust_limit():
    _, local, sp = _run(_basic(), _reference(pos=(10.0, 10.0, -10.0)))
    thrust = vec(local.thrust)
    # the thrust vector's length is the maximum, its horizontal part the margin
    np.testing.assert_allclose(np.linalg.norm(thrust), MAXIMUM_THRUST, rtol=1e-7)
    np.testing.assert_allclose(thrust[0], HORIZONTAL_THRUST_MARGIN / math.sqrt(2), rtol=1e-7)
    np.testing.assert_allclose(thrust[1], HORIZONTAL_THRUST_MARGIN / math.sqrt(2), rtol=1e-7)
    want_z = -math.sqrt(MAXIMUM_THRUST**2 - HORIZONTAL_THRUST_MARGIN**2)
    np.testing.assert_allclose(thrust[2], want_z, rtol=1e-7)
    # the collective thrust is the maximum; the tilt is margin / maximum
    np.testing.assert_allclose(float(sp.thrust), MAXIMUM_THRUST, rtol=1e-7)
    roll = euler(sp.euler)[0]
    want = math.asin((HORIZONTAL_THRUST_MARGIN / math.sqrt(2)) / MAXIMUM_THRUST)
    np.testing.assert_allclose(roll, want, rtol=1e-7)


def test_position_control_min_thrust_limit():
    _, local, sp = _run(_basic(), _reference(pos=(10.0, 0.0, 10.0)))
    np.testing.assert_allclose(np.linalg.norm(np.asarray(local.thrust)), 0.1, rtol=1e-7)
    np.testing.assert_allclose(float(sp.thrust), 0.1, rtol=1e-7)
    roll, pitch, _ = euler(sp.euler)
    np.testing.assert_allclose(roll, 0.0, atol=1e-7)
    np.testing.assert_allclose(pitch, -1.0, rtol=1e-7)


def test_failsafe_input():
    _, local, sp = _run(_basic(), _reference(vel=(None, None, 0.1), acc=(0.0, 0.0, None)))
    thrust = vec(local.thrust)
    # thrust_body's horizontal part is zero: the attitude is level
    np.testing.assert_allclose(np.asarray(sp.euler)[:2], 0.0, atol=1e-7)
    assert -0.5 < thrust[2] < -0.1
    assert 0.1 <= float(sp.thrust) < 0.5


def test_idle_thrust_input():
    # a high downward acceleration: no thrust beyond the minimum
    _, local, _ = _run(_basic(), _reference(acc=(0.0, 0.0, 100.0)))
    thrust = vec(local.thrust)
    np.testing.assert_allclose(thrust, [0.0, 0.0, -0.1], atol=1e-7)


def test_input_combinations_position():
    _, local, sp = _run(_basic(), _reference(pos=(0.1, 0.2, 0.3)))
    assert np.all(np.isfinite(np.asarray(local.vel_sp)))
    assert np.all(np.isfinite(np.asarray(local.thrust)))


def test_input_combinations_position_velocity():
    _, local, _ = _run(_basic(), _reference(pos=(None, None, 0.3), vel=(0.1, 0.2, None)))
    v = vec(local.vel_sp)
    np.testing.assert_allclose(v[:2], [0.1, 0.2], rtol=1e-7)
    assert np.isfinite(v[2]) and np.all(np.isfinite(np.asarray(local.thrust)))


def test_update_hover_thrust():
    """The hover-thrust update keeps the thrust continuous (PX4's ``updateHoverThrust``)."""
    ref = _reference(vel=(0.0, 0.0, -0.0))
    g = _basic(hover=0.6)
    state, local, _ = _run(g, ref)
    assert float(vec(local.thrust)[2]) == pytest.approx(-0.6, abs=1e-12)
    # a new hover thrust through the update: the integral absorbs it, the thrust is unchanged
    # (PX4 reads its last acceleration setpoint; without the estimator so do we, from `local`)
    vel_int = px4.update_hover_thrust(state.vel_int, local.acc_sp[2], 0.6, 0.7)
    state = state._replace(vel_int=vel_int)
    state, local, _ = _run(_basic(hover=0.7), ref, state)
    assert float(vec(local.thrust)[2]) == pytest.approx(-0.6, abs=1e-12)
    # only the vertical integral moves (PX4 leaves the horizontal ones alone)
    np.testing.assert_array_equal(np.asarray(state.vel_int)[:2], 0.0)


# -- ControlMathTest ------------------------------------------------------------------------------

_UP_NED = np.array([0.0, 0.0, 1.0])  # PX4's ``world_unit`` in these tests (NED)


def _limit_tilt(body_ned, max_angle):
    """ControlMath::limitTilt(body, (0, 0, 1), max) in NED, through our frame."""
    out = px4.limit_tilt(jnp.asarray(vec(body_ned)), jnp.asarray(vec(_UP_NED)), max_angle)
    return vec(out)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _angle(body):
    return math.degrees(math.acos(float(np.clip(body @ _UP_NED, -1.0, 1.0))))


def test_limit_tilt_unchanged():
    for body in (_unit([0.0, 0.0, 1.0]), _unit([0.0, 0.1, 1.0])):
        np.testing.assert_array_equal(_limit_tilt(body, math.radians(45.0)), body)


def test_limit_tilt_opposite():
    body = _limit_tilt(_unit([0.0, 0.0, -1.0]), math.radians(45.0))
    assert _angle(body) == pytest.approx(45.0, abs=1e-4)
    assert np.linalg.norm(body) == pytest.approx(1.0, rel=1e-7)


def test_limit_tilt_almost_opposite():
    # close to the corner case without triggering its handling
    body = _limit_tilt(_unit([0.001, 0.0, -1.0]), math.radians(45.0))
    assert _angle(body) == pytest.approx(45.0, abs=1e-4)
    assert np.linalg.norm(body) == pytest.approx(1.0, rel=1e-7)


def test_limit_tilt_45_degree():
    s = math.sqrt(0.5)
    np.testing.assert_allclose(_limit_tilt([1.0, 0.0, 0.0], math.radians(45)), [s, 0, s], atol=1e-7)
    np.testing.assert_allclose(_limit_tilt([0.0, 1.0, 0.0], math.radians(45)), [0, s, s], atol=1e-7)


def test_limit_tilt_10_degree():
    body = _limit_tilt(_unit([1.0, 1.0, 0.1]), math.radians(10.0))
    assert _angle(body) == pytest.approx(10.0, abs=1e-4)
    assert np.linalg.norm(body) == pytest.approx(1.0, rel=1e-7)
    assert body[0] == pytest.approx(body[1], rel=1e-7)
    body = _limit_tilt(np.array([1.0, 2.0, 0.2]), math.radians(10.0))
    assert _angle(body) == pytest.approx(10.0, abs=1e-4)
    assert np.linalg.norm(body) == pytest.approx(1.0, rel=1e-7)
    assert 2.0 * body[0] == pytest.approx(body[1], rel=1e-7)


def _thrust_to_attitude(thr_ned, yaw_ned):
    """ControlMath::thrustToAttitude: (Euler angles in NED, quaternion in NED, collective)."""
    thr = jnp.asarray(vec(thr_ned))
    e, q = px4.thrust_to_attitude(thr, jnp.asarray(-yaw_ned))
    return euler(e), quat(q), float(jnp.linalg.norm(thr))


def test_throttle_attitude_mapping():
    # thrust straight up: level, full thrust
    _, q, t = _thrust_to_attitude([0.0, 0.0, -1.0], 0.0)
    np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0], atol=1e-7)
    assert t == pytest.approx(1.0)
    # the same with 90° of yaw: only yaw changes
    e, _, t = _thrust_to_attitude([0.0, 0.0, -1.0], math.pi / 2)
    np.testing.assert_allclose(e, [0.0, 0.0, math.pi / 2], atol=1e-7)
    # thrust straight down: roll 180° (Euler order roll, pitch, yaw), the yaw kept
    e, _, t = _thrust_to_attitude([0.0, 0.0, 1.0], math.pi / 2)
    assert abs(e[0]) == pytest.approx(math.pi, rel=1e-7)
    np.testing.assert_allclose(e[1:], [0.0, math.pi / 2], atol=1e-7)
    assert t == pytest.approx(1.0)


def _constrain_xy(v0, v1, vmax):
    """ControlMath::constrainXY (2-D, NED's x and y mapped through F and back)."""
    f = _F[:2]
    out = px4.constrain_xy(jnp.asarray(f * np.asarray(v0)), jnp.asarray(f * np.asarray(v1)), vmax)
    return f * np.asarray(out)


def test_constrain_xy_priorities():
    vmax = 5.0
    # v0 already at the maximum
    v0 = np.array([vmax, 0.0])
    v1 = np.array([v0[1], -v0[0]])
    np.testing.assert_allclose(_constrain_xy(v0, v1, vmax), [vmax, 0.0], atol=1e-6)
    # v1's norm exceeds the maximum, v0 is zero
    np.testing.assert_allclose(_constrain_xy(np.zeros(2), v1, vmax), [0.0, -vmax], atol=1e-6)
    # within the maximum: the sum
    v0, v1 = np.array([0.5, 0.5]), np.array([0.5, -0.5])
    np.testing.assert_allclose(_constrain_xy(v0, v1, vmax), v0 + v1, atol=1e-7)
    # v0 and v1 exceed the maximum together and are perpendicular: v0 kept whole
    v0, v1 = np.array([4.0, 0.0]), np.array([0.0, -4.0])
    r = _constrain_xy(v0, v1, vmax)
    assert r[0] == pytest.approx(v0[0], rel=1e-7) and r[0] > 0
    assert r[1] == pytest.approx(-math.sqrt(vmax**2 - v0[0] ** 2), rel=1e-7)


# -- AttitudeControlTest and RateControlTest ------------------------------------------------------


def _attitude_gains(p, yaw_weight, rate_limit):
    """AttitudeControl's setProportionalGain(p, yaw_weight) and setRateLimit [rad/s]."""
    lim = math.degrees(rate_limit)
    return dataclasses.replace(
        Px4Gains(),
        MC_ROLL_P=p[0],
        MC_PITCH_P=p[1],
        MC_YAW_P=p[2],
        MC_YAW_WEIGHT=yaw_weight,
        MC_ROLLRATE_MAX=lim,
        MC_PITCHRATE_MAX=lim,
        MC_YAWRATE_MAX=lim,
    )


def _attitude_update(gains, q_ned, qd_ned):
    """AttitudeControl::update(q) with the setpoint ``qd``: the rate setpoint in FRD."""
    out = px4.attitude_control(gains, jnp.asarray(quat(q_ned)), jnp.asarray(quat(qd_ned)))
    return vec(out)


def test_attitude_all_zero_case():
    g = _attitude_gains((0.0, 0.0, 0.0), 0.0, 0.0)
    rate = _attitude_update(g, [1.0, 0, 0, 0], [1.0, 0, 0, 0])
    np.testing.assert_array_equal(rate, 0.0)


_QUATS = [
    (1.0, 0.0, 0.0, 0.0),
    (0.0, 1.0, 0.0, 0.0),
    (0.0, 0.0, 1.0, 0.0),
    (0.0, 0.0, 0.0, 1.0),
    (0.698, 0.024, -0.681, -0.220),
    (-0.820, -0.313, 0.225, -0.423),
    (0.599, -0.172, 0.755, -0.204),
    (0.216, -0.662, 0.290, -0.656),
]


def test_attitude_control_convergence():
    """Every pair of PX4's eight attitudes, opposite thrust axes included: the rate setpoint
    shrinks at every step, with the state flipped to its antipode every step (no unwinding),
    and the state reaches the goal within 100 steps. PX4's loop over the pairs, run for the
    64 pairs at once (each pair stops at its own step, as PX4's does)."""
    g = _attitude_gains((0.5, 0.6, 0.3), 0.4, 100.0)
    update = jax.jit(jax.vmap(lambda q, qd: px4.attitude_control(g, q, qd)))
    mul = jax.jit(jax.vmap(px4._qmul))
    pairs = [(a, b) for a in _QUATS for b in _QUATS]
    state = np.array([_unit(a) for a, _ in pairs])
    goal = np.array([_unit(b) for _, b in pairs])
    prev = np.full((len(pairs), 3), 1000.0)
    active = np.ones(len(pairs), bool)
    for _ in range(100):  # PX4's iteration timeout
        ours = [jnp.asarray(np.array([quat(q) for q in qs])) for qs in (state, goal)]
        new = vec(np.asarray(update(*ours)))
        assert np.all(np.isfinite(new[active])), [pairs[i] for i in np.flatnonzero(active)]
        turn = np.array([axis_angle(v) for v in new])
        moved = -np.asarray(mul(jnp.asarray(state), jnp.asarray(turn)))  # the antipode
        state = np.where(active[:, None], moved, state)
        # the rate setpoint stopped shrinking: that pair converged
        stop = active & (np.linalg.norm(new, axis=1) >= np.linalg.norm(prev, axis=1))
        prev = np.where((active & ~stop)[:, None], new, prev)
        active &= ~stop
        if not active.any():
            break
    else:
        pytest.fail(
            f"no convergence within 100 steps: {[pairs[i] for i in np.flatnonzero(active)]}"
        )
    for (a, b), q, qd in zip(pairs, state, goal, strict=True):
        np.testing.assert_allclose(canonical(q), canonical(qd), atol=1e-4, err_msg=f"{a} -> {b}")


def test_attitude_yaw_weight_scaling():
    yaw_gain, yaw_sp = 2.8, 0.1
    pure_yaw = [math.cos(yaw_sp / 2), 0.0, 0.0, math.sin(yaw_sp / 2)]
    g = _attitude_gains((6.5, 6.5, yaw_gain), 0.4, 1000.0)
    rate = _attitude_update(g, [1.0, 0, 0, 0], pure_yaw)
    np.testing.assert_array_equal(rate[:2], 0.0)  # no roll or pitch
    assert rate[2] == pytest.approx(yaw_sp * yaw_gain, abs=1e-4)
    # the corner case of a zero yaw weight: nothing at all, and no NaN
    g = dataclasses.replace(g, MC_YAW_WEIGHT=0.0)
    np.testing.assert_array_equal(_attitude_update(g, [1.0, 0, 0, 0], pure_yaw), 0.0)


def test_rate_all_zero_case():
    zero = dataclasses.replace(
        Px4Gains(), **{n: 0.0 for n in px4.GAIN_NAMES if n.startswith("MC_") and "RATE" in n}
    )
    z = jnp.zeros(3)
    torque, _ = px4.rate_control(zero, z, z, z, z, 0.0)
    np.testing.assert_array_equal(np.asarray(torque), 0.0)


# -- beyond PX4's tests: the corner cases differentiate ---------------------------------------


def test_quat_between_opposite_vectors_is_a_half_turn_with_finite_gradients():
    """PX4's ``Quaternion(src, dst)``: opposite vectors give a half-turn about the axis of
    src's smallest component (not NaN), and the attitude law's gradient is finite there."""
    src = jnp.array([0.0, 0.0, 1.0])
    q = np.asarray(px4.quat_between(src, -src))
    np.testing.assert_allclose(q, [0.0, -1.0, 0.0, 0.0], atol=1e-15)
    g = _attitude_gains((6.5, 6.5, 2.8), 0.4, 1000.0)
    flip = jnp.array([0.0, 1.0, 0.0, 0.0])

    def roll_rate(qd):
        return px4.attitude_control(g, jnp.array([1.0, 0.0, 0.0, 0.0]), qd)[0]

    grad = jax.grad(roll_rate)(flip)
    assert np.all(np.isfinite(np.asarray(grad)))
    # and between the branches (just outside the corner case) the law is finite too
    near = _unit([1e-7, 1.0, 0.0, 0.0])
    assert np.all(np.isfinite(np.asarray(jax.grad(roll_rate)(jnp.asarray(near)))))
