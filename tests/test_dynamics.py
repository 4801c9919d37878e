"""Physics of the plant (SPEC §2, §8): equilibria, analytic cases, invariants."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agriuav_jax import UAVParams
from agriuav_jax.model.dynamics import (
    allocate,
    drag_force,
    euler,
    euler_rate_matrix,
    gyroscopic_torque,
    mixer_inverse,
    mixer_matrix,
    rk4,
    rotation_matrix,
    rotor_wrench,
    state_derivative,
)

P = UAVParams()


def hover_speeds(mass=P.m_hat):
    return jnp.full(4, np.sqrt(mass * P.g / (4 * P.b)))


def test_hover_is_an_equilibrium():
    state = jnp.zeros(12).at[2].set(1.0)
    ds = state_derivative(P, state, hover_speeds(), P.m_hat)
    np.testing.assert_allclose(ds, 0.0, atol=1e-12)


def test_free_fall_from_rest():
    state = jnp.zeros(12).at[6:9].set(jnp.array([0.3, -0.2, 1.0]))
    ds = state_derivative(P, state, jnp.zeros(4), 2.0)
    np.testing.assert_allclose(ds[3:6], [0.0, 0.0, -P.g], atol=1e-12)
    np.testing.assert_allclose(ds[9:12], 0.0, atol=1e-12)


@pytest.mark.parametrize("seed", range(5))
def test_rotation_is_orthogonal_with_det_one(seed):
    ang = np.random.default_rng(seed).uniform(-1.4, 1.4, 3)
    r = rotation_matrix(jnp.asarray(ang))
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    f, t, s = ang
    spec_r_e3 = [
        np.cos(f) * np.sin(t) * np.cos(s) + np.sin(f) * np.sin(s),
        np.cos(f) * np.sin(t) * np.sin(s) - np.sin(f) * np.cos(s),
        np.cos(f) * np.cos(t),
    ]  # SPEC §1
    np.testing.assert_allclose(r[:, 2], spec_r_e3, atol=1e-12)


def test_rotation_sign_conventions():
    # SPEC §1: positive pitch tilts thrust towards +x; positive roll towards -y.
    assert rotation_matrix(jnp.array([0.0, 0.1, 0.0]))[0, 2] > 0
    assert rotation_matrix(jnp.array([0.1, 0.0, 0.0]))[1, 2] < 0


def test_euler_rate_matrix_inverts_eq10():
    f, t = 0.4, -0.3
    e10 = np.array(
        [
            [1, 0, -np.sin(t)],
            [0, np.cos(f), np.cos(t) * np.sin(f)],
            [0, -np.sin(f), np.cos(f) * np.cos(t)],
        ]
    )
    np.testing.assert_allclose(
        euler_rate_matrix(jnp.array([f, t, 0.7])) @ e10, np.eye(3), atol=1e-12
    )


def test_drag_opposes_velocity():
    rng = np.random.default_rng(0)
    for _ in range(10):
        v = jnp.asarray(rng.normal(size=3) * 5)
        d = drag_force(P, v)
        assert np.all(np.asarray(d) * np.asarray(v) >= 0)  # -D/m points against v per axis
        state = jnp.zeros(12).at[3:6].set(v)
        # level, thrust = weight: the only acceleration left is drag, which slows the UAV
        acc = state_derivative(P, state, hover_speeds(), P.m_hat)[3:6]
        assert float(jnp.dot(acc, v)) < 0.0


def test_mixer_inverts_the_wrench():
    np.testing.assert_allclose(mixer_inverse(P) @ mixer_matrix(P), np.eye(4), atol=1e-9)
    wanted = jnp.array([15.0, 0.3, -0.2, 0.05])
    speeds, sat = allocate(P, wanted)
    assert not bool(sat)
    np.testing.assert_allclose(rotor_wrench(P, speeds), wanted, rtol=1e-9, atol=1e-9)


def test_mixer_saturates_and_clips():
    speeds, sat = allocate(P, jnp.array([200.0, 0.0, 0.0, 0.0]))
    assert bool(sat)
    np.testing.assert_allclose(speeds, P.omega_max, rtol=1e-12)
    speeds, sat = allocate(P, jnp.array([1.0, 5.0, 0.0, 0.0]))
    assert bool(sat) and float(jnp.min(speeds)) < 1e-3


def test_gyroscopic_torque_is_minus_omega_cross_h():
    w = jnp.array([0.3, -0.5, 0.2])
    speeds = jnp.array([300.0, 310.0, 320.0, 290.0])
    omega_r = 300.0 - 310.0 + 320.0 - 290.0
    h = jnp.array([0.0, 0.0, P.J_rp * omega_r])
    np.testing.assert_allclose(gyroscopic_torque(P, w, speeds), -jnp.cross(w, h), atol=1e-15)


def test_state_derivative_jit_equals_eager():
    state = jnp.asarray(np.random.default_rng(1).normal(size=12) * 0.3)
    speeds = hover_speeds() * 1.05
    eager = state_derivative(P, state, speeds, 1.7)
    jitted = jax.jit(state_derivative)(P, state, speeds, 1.7)
    np.testing.assert_allclose(jitted, eager, rtol=1e-12, atol=1e-15)


def test_integrator_orders():
    """RK4 is 4th order, Euler 1st, on v' = -k v|v| (v(t) = v0 / (1 + k v0 t))."""
    k, v0, t_end = 0.8, 2.0, 1.0
    f = lambda v: -k * v * jnp.abs(v)  # noqa: E731
    exact = v0 / (1 + k * v0 * t_end)

    def err(method, n):
        step = method(f, t_end / n)
        v = jnp.asarray(v0)
        for _ in range(n):
            v = step(v)
        return abs(float(v) - exact)

    assert np.log2(err(rk4, 20) / err(rk4, 40)) == pytest.approx(4.0, abs=0.3)
    assert np.log2(err(euler, 200) / err(euler, 400)) == pytest.approx(1.0, abs=0.1)


def test_float32_atan2_and_asin_are_accurate():
    from agriuav_jax.model import _math

    rng = np.random.default_rng(0)
    y = np.concatenate(
        [
            rng.normal(size=20000) * 10.0 ** rng.uniform(-6, 3, 20000),
            [0.0, 1.0, -1.0, 0.0, 3.0, -3.0],
        ]
    )
    x = np.concatenate(
        [
            rng.normal(size=20000) * 10.0 ** rng.uniform(-6, 3, 20000),
            [1.0, 0.0, 0.0, -1.0, -3.0, -3.0],
        ]
    )
    got = np.asarray(_math.atan2(jnp.asarray(y, jnp.float32), jnp.asarray(x, jnp.float32)))
    exact = np.arctan2(y.astype(np.float32).astype(float), x.astype(np.float32).astype(float))
    err = np.abs(got - exact)
    err = np.minimum(err, 2 * np.pi - err)  # +pi and -pi are the same angle
    assert err.max() < 4e-7
    s = np.linspace(-1.0, 1.0, 4001).astype(np.float32)
    assert np.abs(np.asarray(_math.asin(jnp.asarray(s))) - np.arcsin(s.astype(float))).max() < 4e-7
    # float64 goes through the exact functions
    assert _math.atan2(jnp.asarray(1.0), jnp.asarray(3.0)) == np.arctan2(1.0, 3.0)


@pytest.mark.parametrize("seed", range(4))
def test_quaternion_state_matches_euler_state(seed):
    from agriuav_jax.model.dynamics import (
        euler_from_quat,
        euler_rates,
        quat_attitude,
        quat_from_euler,
        state_derivative_quat,
        to_euler_state,
        to_quat_state,
    )

    rng = np.random.default_rng(seed)
    ang = jnp.asarray(rng.uniform(-1.2, 1.2, 3))
    rates = jnp.asarray(rng.normal(size=3))
    q = quat_from_euler(ang)
    assert float(jnp.sum(q * q)) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(euler_from_quat(q), ang, atol=1e-12)
    e, e_rate, cos_tilt = quat_attitude(q, rates)
    np.testing.assert_allclose(e, ang, atol=1e-12)
    np.testing.assert_allclose(e_rate, euler_rates(ang, rates), atol=1e-12)
    assert float(cos_tilt) == pytest.approx(float(jnp.cos(ang[0]) * jnp.cos(ang[1])), abs=1e-12)
    # the two ODEs are the same ODE: d/dt euler(q(t)) equals the Euler-state derivative
    state = jnp.asarray(rng.normal(size=12)).at[6:9].set(ang)
    speeds = hover_speeds() * jnp.asarray(rng.uniform(0.9, 1.1, 4))
    dq = state_derivative_quat(P, to_quat_state(state), speeds, 1.5)
    de = state_derivative(P, state, speeds, 1.5)
    np.testing.assert_allclose(dq[0:6], de[0:6], atol=1e-12)
    np.testing.assert_allclose(dq[10:13], de[9:12], atol=1e-12)
    d_euler = jax.jvp(euler_from_quat, (to_quat_state(state)[6:10],), (dq[6:10],))[1]
    np.testing.assert_allclose(d_euler, de[6:9], atol=1e-10)
    np.testing.assert_allclose(to_euler_state(to_quat_state(state)), state, atol=1e-12)
