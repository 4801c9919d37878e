"""Field stages and the field rollout: motor lag, exact delays, the delayed-fix Kalman
update, noise statistics, multi-rate holds, keys, jit/vmap/grad."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import agriuav_jax as ag
from agriuav_jax.ensemble import montecarlo as mc
from agriuav_jax.field import sensors
from agriuav_jax.field.actuators import with_motor_lag
from agriuav_jax.field.conditions import conditions_from_dict, load_conditions, schedule
from agriuav_jax.field.noise import rollout_keys
from agriuav_jax.flight import state_estimator as est
from agriuav_jax.model.dynamics import rk4

FIELD = load_conditions("field")


def test_motor_step_response_has_the_time_constant():
    c = conditions_from_dict({"motor": {"time_constant": 0.03}})
    cmd = jnp.array([500.0, 450.0, 400.0, 350.0])
    f = with_motor_lag(c, lambda x, w: jnp.zeros_like(x), cmd, 1)
    step = rk4(f, 1e-3)
    z = jnp.concatenate([jnp.zeros(1), jnp.full(4, 300.0)])
    traj = [z]
    for _ in range(90):
        z = step(z)
        traj.append(z)
    w = np.asarray(jnp.stack(traj))[:, 1:]
    cmd = np.asarray(cmd)
    expected = cmd + (300.0 - cmd) * np.exp(-np.arange(91)[:, None] * 1e-3 / 0.03)
    np.testing.assert_allclose(w, expected, rtol=5e-8)  # RK4: ~(dt/τ)⁵/120 a step
    # after one time constant, 63.2 % of the way
    np.testing.assert_allclose((w[30] - 300.0) / (cmd - 300.0), 1 - np.exp(-1.0), rtol=5e-8)


def _fixes(cond, n_steps, position_every=1):
    """Run the GNSS stage on a known truth (pos = step index) at position-loop updates."""
    sched = schedule(cond, 1e-3)._replace(position=position_every)
    keys = rollout_keys(0, range(2))
    truth = lambda k: jnp.broadcast_to(k.astype(float), (3, 2))  # noqa: E731
    s = sensors.init_sensors(truth(jnp.int32(0)), truth(jnp.int32(0)))

    def body(s, k):
        fix, s = sensors.gnss_fix(cond, sched, s, truth(k), truth(k), keys, k)
        return s, fix[0, 0]

    ks = jnp.arange(0, n_steps, position_every, dtype=jnp.int32)
    _, seen = jax.lax.scan(body, s, ks)
    return list(zip(np.asarray(ks).tolist(), np.asarray(seen).tolist(), strict=True))


def test_gnss_fixes_arrive_exactly_delay_steps_after_capture():
    c = conditions_from_dict({"gnss": {"rate_hz": 10.0, "delay": 0.05}})
    for k, seen in _fixes(c, 400):
        # the latest fix available at step k: taken at a multiple of 100 steps, >= 50 old
        taken = max(0, ((k - 50) // 100) * 100) if k >= 50 else 0
        assert seen == taken, (k, seen, taken)
    # read at position-loop updates (every 20 steps): the fix of step 100 is first seen at
    # step 160, the first update at least 50 steps after it was taken
    seen = dict(_fixes(c, 400, position_every=20))
    assert seen[140] == 0 and seen[160] == 100 and seen[240] == 100 and seen[260] == 200


def test_delayed_kalman_correction_equals_re_propagation():
    """Correcting the capture-time prior and re-propagating through the buffered inputs is
    what the filter's one-shot delayed update computes (module docstring)."""
    c = FIELD
    rng = np.random.default_rng(0)
    pos, vel = jnp.asarray(rng.normal(size=(3, 5))), jnp.asarray(rng.normal(size=(3, 5)))
    s = est.init_kalman(c, pos, vel)
    s = est.kalman_capture(s)
    accs = [jnp.asarray(rng.normal(size=(3, 5))) for _ in range(3)]
    z = jnp.asarray(rng.normal(size=(6, 5)))
    period = 0.02
    delayed = s
    for a in accs:
        delayed = est.kalman_predict(c, delayed, a, period)
    delayed = est.kalman_correct(c, delayed, z, 3 * period)
    direct = est.kalman_correct(c, s._replace(x_c=s.x, P_c=s.P), z, 0.0)
    for a in accs:
        direct = est.kalman_predict(c, direct, a, period)
    np.testing.assert_allclose(delayed.x, direct.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(delayed.P, direct.P, rtol=1e-12, atol=1e-14)
    # the correction pulls the estimate towards the fix and shrinks the variance
    assert np.all(np.asarray(direct.P[0]) < np.asarray(s.P[0]) + 3 * period * 10)


def test_sensor_noise_has_the_stated_standard_deviations():
    n = 4000
    keys = rollout_keys(3, range(n))
    zero = jnp.zeros((3, n))
    sched = schedule(FIELD, 1e-3)
    s = sensors.init_sensors(zero, zero)
    fix_noise = []
    for k in range(0, 300, 100):  # three captures
        fix, s = sensors.gnss_fix(FIELD, sched, s, zero, zero, keys, jnp.int32(k))
        fix_noise.append(np.asarray(s.pending))
    fix_noise = np.concatenate(fix_noise, axis=1)
    sigma = np.array([0.02, 0.02, 0.04, 0.05, 0.05, 0.08])
    np.testing.assert_allclose(fix_noise.std(axis=1), sigma, rtol=0.03)
    assert np.all(np.abs(fix_noise.mean(axis=1)) < 4 * sigma / np.sqrt(fix_noise.shape[1]))
    # the IMU: one block per position period, each attitude update reading its own rows
    s = sensors.draw_imu_noise(sched, s, keys, jnp.int32(100), zero.dtype)
    assert s.imu.shape == (6 * sched.position // sched.attitude, n)
    updates = range(100, 100 + sched.position, sched.attitude)
    reads = [sensors.imu(FIELD, sched, s, zero, zero, zero, jnp.int32(k)) for k in updates]
    ang = np.concatenate([np.asarray(r[0]) for r in reads], axis=1)
    rates = np.concatenate([np.asarray(r[1]) for r in reads], axis=1)
    np.testing.assert_allclose(np.std(ang, axis=1), np.radians(0.2), rtol=0.03)
    np.testing.assert_allclose(np.std(rates, axis=1), 0.005, rtol=0.03)
    # the updates of a period, and the streams, are independent
    first, second = np.asarray(reads[0][0][0]), np.asarray(reads[1][0][0])
    assert abs(np.corrcoef(first, second)[0, 1]) < 0.06
    assert abs(np.corrcoef(fix_noise[0, :n], first)[0, 1]) < 0.06


def _short(T=0.5):
    return ag.SimConfig(T=T, save_every=10)


def test_same_key_same_rollout_other_key_other(lmi_gains):
    gains, _ = lmi_gains
    run = lambda key: ag.simulate(  # noqa: E731
        ag.UAVParams(),
        gains,
        ag.scenario("constant"),
        ag.Helix(),
        config=_short(),
        conditions=FIELD,
        key=key,
    )
    a, b, c = run(jax.random.key(1)), run(jax.random.key(1)), run(jax.random.key(2))
    np.testing.assert_array_equal(a.state, b.state)
    assert not np.allclose(a.state, c.state)
    assert not bool(a.metrics.diverged)


def test_vmap_equals_a_loop_and_chunking_does_not_matter(lmi_gains):
    gains, _ = lmi_gains
    prof, _ = mc.sample_profiles("mixed", 4, 4, T=0.3)
    keys = rollout_keys(4, range(4))
    batch = ag.simulate_batch(
        ag.UAVParams(), gains, prof, ag.Helix(), config=_short(0.3), conditions=FIELD, keys=keys
    )
    for i in (0, 3):
        one = ag.simulate(
            ag.UAVParams(),
            gains,
            ag.MassProfile(prof.times[i], prof.masses[i]),
            ag.Helix(),
            config=_short(0.3),
            conditions=FIELD,
            key=keys[i],
        )
        np.testing.assert_allclose(batch.state[i], one.state, rtol=1e-10, atol=1e-12)
    # Monte-Carlo: profile i's noise comes from (seed, i), whatever the chunk and devices
    run = mc.run(
        gains,
        prof,
        ag.Helix(),
        config=_short(0.3),
        chunk=2,
        block=1,
        conditions=FIELD,
        seed=4,
        mesh=mc.make_mesh(jax.devices()[:2]),
    )
    np.testing.assert_allclose(run.metrics.rmse, batch.metrics.rmse, rtol=1e-10)


def test_multi_rate_commands_are_held_between_updates(lmi_gains):
    gains, _ = lmi_gains
    c = conditions_from_dict({"rates": {"position_hz": 50.0, "attitude_hz": 250.0}})
    sol = ag.simulate(
        ag.UAVParams(),
        gains,
        ag.scenario("small-step"),
        ag.Helix(),
        config=ag.SimConfig(T=0.2, save_every=1),
        conditions=c,
    )
    w = np.asarray(sol.rotor_speeds)  # sample k: the command held over step k - 1
    changed = np.flatnonzero(np.any(np.diff(w, axis=0) != 0, axis=1))  # new at step index
    assert changed.size > 10 and np.all(changed % 4 == 0)  # attitude updates every 4 steps
    with pytest.raises(ValueError, match="control_every must be 1"):
        ag.simulate(
            ag.UAVParams(),
            gains,
            ag.scenario("constant"),
            ag.Helix(),
            config=ag.SimConfig(T=0.2, control_every=2),
            conditions=c,
        )


def test_motor_lag_in_the_rollout_delays_the_rotors(lmi_gains):
    gains, _ = lmi_gains
    c = conditions_from_dict({"motor": {"time_constant": 0.05}})
    cfg = ag.SimConfig(T=0.5, save_every=1)
    prof = ag.scenario("constant")
    ideal = ag.simulate(ag.UAVParams(), gains, prof, ag.Helix(), config=cfg)
    lag = ag.simulate(ag.UAVParams(), gains, prof, ag.Helix(), config=cfg, conditions=c)
    # the first command after t = 0 (the helix accelerates away) reaches the rotors slowly
    d_ideal = np.abs(np.diff(np.asarray(ideal.rotor_speeds)[:20], axis=0)).max()
    d_lag = np.abs(np.diff(np.asarray(lag.rotor_speeds)[:20], axis=0)).max()
    assert d_lag < 0.2 * d_ideal


def test_jit_equals_eager_under_field_conditions(lmi_gains):
    gains, _ = lmi_gains
    cfg = ag.SimConfig(T=0.006, save_every=3)  # updates, a GNSS capture and its fusion at 0
    args = (ag.UAVParams(), gains, ag.scenario("small-step"), ag.Helix())
    jitted = ag.simulate(*args, config=cfg, conditions=FIELD, key=jax.random.key(3))
    with jax.disable_jit():
        eager = ag.simulate(*args, config=cfg, conditions=FIELD, key=jax.random.key(3))
    np.testing.assert_allclose(jitted.state, eager.state, rtol=1e-10, atol=1e-12)


def test_gradients_match_finite_differences_with_the_noise_fixed(lmi_gains):
    """d loss / d (gain scale, payload mass, motor time constant, mean wind x) on the field
    plant, noise and turbulence fixed by the key, against central differences (float64)."""
    gains, _ = lmi_gains
    cfg = ag.SimConfig(T=0.6, save_every=50)
    key = jax.random.key(9)

    def loss(x):
        scale, mass, tau, wx = x[0], x[1], x[2], x[3]
        g = ag.Gains(K_pid=gains.K_pid * scale, K_ts=gains.K_ts)
        cond = dataclasses.replace(
            FIELD,
            motor=dataclasses.replace(FIELD.motor, time_constant=tau),
            wind=dataclasses.replace(FIELD.wind, mean=(wx, 0.0, 0.0)),
        )
        prof = ag.MassProfile(jnp.array([0.0, 0.3, 0.3]), jnp.stack([1.121, 1.121, mass]))
        sol = ag.simulate(ag.UAVParams(), g, prof, ag.Helix(), config=cfg, conditions=cond, key=key)
        return sol.metrics.mean_squared_error

    x0 = jnp.array([1.0, 1.6, 0.03, 3.0])
    grad = np.asarray(jax.jit(jax.grad(loss))(x0))
    f = jax.jit(loss)
    for i, h in enumerate([1e-4, 1e-4, 1e-6, 1e-4]):
        e = np.zeros(4)
        e[i] = h
        fd = (float(f(x0 + e)) - float(f(x0 - e))) / (2 * h)
        assert abs(grad[i] - fd) <= 1e-4 * abs(fd) + 1e-9, (i, grad[i], fd)
        assert abs(fd) > 1e-7, i  # each input really moves the loss
