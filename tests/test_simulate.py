"""Closed-loop rollouts (SPEC §2, §6–§8): equilibria, analytic offsets, transforms, gradients."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agriuav_jax import (
    Gains,
    Helix,
    Hover,
    MassProfile,
    SimConfig,
    UAVParams,
    scenario,
    simulate,
    simulate_batch,
    stack_profiles,
)
from agriuav_jax.mission.paper import without_integral
from agriuav_jax.sim.rollout import _simulate

P = UAVParams()


def test_closed_loop_hover_is_an_equilibrium(lmi_gains):
    gains, _ = lmi_gains
    sol = simulate(P, gains, MassProfile.constant(P.m_hat), Hover(), config=SimConfig(T=2.0))
    np.testing.assert_allclose(
        sol.state[:, 0:3], np.tile([0.0, 0.0, 1.0], (sol.t.shape[0], 1)), atol=1e-10
    )
    np.testing.assert_allclose(sol.state[:, 3:], 0.0, atol=1e-10)
    assert not bool(sol.metrics.diverged)


def test_mass_step_offset_is_analytic_and_integral_removes_it(lmi_gains):
    """SPEC §8: with k_i = 0 the z error settles at -g (m1 - m_hat) / (m_hat k_p,z)."""
    gains, _ = lmi_gains
    m1 = 1.5
    prof = MassProfile.from_breakpoints([0.0, 1.0, 1.0], [P.m_hat, P.m_hat, m1])
    both = Gains(
        K_pid=jnp.stack([without_integral(gains).K_pid, gains.K_pid]),
        K_ts=jnp.stack([gains.K_ts, gains.K_ts]),
    )
    profs = stack_profiles([prof, prof])
    sol = simulate_batch(P, both, profs, Hover(), config=SimConfig(T=30.0, save_every=100))
    kp_z = -float(gains.K_pid[2, 4])
    expect = -P.g * (m1 - P.m_hat) / (P.m_hat * kp_z)
    e_z = np.asarray(sol.metrics.final_error[:, 2])
    assert e_z[0] == pytest.approx(expect, rel=1e-4)
    assert abs(e_z[1]) < 5e-3 * abs(expect)


def test_vmap_equals_a_python_loop(lmi_gains):
    gains, _ = lmi_gains
    cfg = SimConfig(T=1.0, save_every=50)
    profs = [
        MassProfile.from_breakpoints([0.0, 0.3, 0.3], [P.m_hat, P.m_hat, m])
        for m in (1.0, 1.6, 2.4)
    ]
    batch = simulate_batch(P, gains, stack_profiles(profs), Helix(), config=cfg)
    for i, prof in enumerate(profs):
        single = simulate(P, gains, prof.padded(3), Helix(), config=cfg)
        np.testing.assert_allclose(batch.state[i], single.state, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(batch.metrics.rmse[i], single.metrics.rmse, rtol=1e-12)


def test_jit_equals_eager(lmi_gains):
    gains, _ = lmi_gains
    cfg = SimConfig(T=0.02, save_every=10)
    prof = scenario("small-step", step_time=0.01)
    jitted = simulate(P, gains, prof, Helix(), config=cfg)
    with jax.disable_jit():
        eager = simulate(P, gains, prof, Helix(), config=cfg)
    np.testing.assert_allclose(jitted.state, eager.state, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(jitted.metrics.rmse, eager.metrics.rmse, rtol=1e-10)


def test_new_gains_masses_and_x0_do_not_recompile(lmi_gains):
    gains, _ = lmi_gains
    cfg = SimConfig(T=0.1, save_every=10)
    simulate(P, gains, scenario("small-step"), Helix(), config=cfg)
    before = _simulate._cache_size()
    g2 = Gains(K_pid=gains.K_pid * 1.1, K_ts=gains.K_ts * 0.9)
    prof2 = MassProfile.from_breakpoints([0.0, 0.05, 0.05], [1.0, 1.0, 2.0])
    x0 = jnp.zeros(12).at[0].set(2.1)
    simulate(P, g2, prof2, Helix(radius=2.5), x0, config=cfg)
    assert _simulate._cache_size() == before


def _loss(gain_scale, mass, x0_shift, gains, cfg, checkpoint=True):
    prof = MassProfile(times=jnp.array([0.0, 0.1, 0.1]), masses=jnp.stack([P.m_hat, P.m_hat, mass]))
    g = Gains(K_pid=gains.K_pid * gain_scale, K_ts=jnp.asarray(gains.K_ts))
    x0 = jnp.zeros(12).at[0:3].set(jnp.array([2.0, 0.0, 1.0]) + x0_shift)
    cfg = dataclasses.replace(cfg, checkpoint=checkpoint)
    return simulate(P, g, prof, Helix(), x0, config=cfg).metrics.mean_squared_error


def test_gradients_match_central_finite_differences(lmi_gains):
    gains, _ = lmi_gains
    cfg = SimConfig(T=0.5, save_every=50)
    args = (jnp.asarray(1.0), jnp.asarray(1.8), jnp.array([0.05, -0.03, 0.02]))
    loss = lambda *a: _loss(*a, gains, cfg)  # noqa: E731
    grads = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))(*args)
    h = 1e-5
    fd_scale = (loss(args[0] + h, *args[1:]) - loss(args[0] - h, *args[1:])) / (2 * h)
    fd_mass = (loss(args[0], args[1] + h, args[2]) - loss(args[0], args[1] - h, args[2])) / (2 * h)
    assert float(grads[0]) == pytest.approx(float(fd_scale), rel=1e-5)
    assert float(grads[1]) == pytest.approx(float(fd_mass), rel=1e-5)
    for j in range(3):
        e = jnp.zeros(3).at[j].set(h)
        fd = (loss(args[0], args[1], args[2] + e) - loss(args[0], args[1], args[2] - e)) / (2 * h)
        assert float(grads[2][j]) == pytest.approx(float(fd), rel=1e-5)
    # the checkpointed scan gives the same gradient as the plain one
    plain = jax.grad(lambda *a: _loss(*a, gains, cfg, checkpoint=False), argnums=(0, 1, 2))(*args)
    for a, b in zip(grads, plain, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12)


def test_divergence_is_flagged_not_raised(lmi_gains):
    gains, _ = lmi_gains
    bad = Gains(K_pid=-gains.K_pid, K_ts=gains.K_ts)  # positive feedback: unstable on purpose
    both = Gains(K_pid=jnp.stack([gains.K_pid, bad.K_pid]), K_ts=jnp.stack([gains.K_ts] * 2))
    profs = stack_profiles([scenario("constant"), scenario("constant")])
    sol = simulate_batch(P, both, profs, Helix(), config=SimConfig(T=10.0, save_every=100))
    div = np.asarray(sol.metrics.diverged)
    assert list(div) == [False, True]
    assert 0.0 < float(sol.metrics.diverge_time[1]) < 10.0
    for leaf in jax.tree.leaves(sol):
        assert np.all(np.isfinite(np.asarray(leaf, dtype=float))), "a diverged rollout leaked NaN"
    # the good rollout is unaffected by its diverging neighbour
    single = simulate(
        P, gains, scenario("constant"), Helix(), config=SimConfig(T=10.0, save_every=100)
    )
    np.testing.assert_allclose(sol.metrics.rmse[0], single.metrics.rmse, rtol=1e-12)


def test_euler_integrator_and_slower_controller_agree_with_default(lmi_gains):
    gains, _ = lmi_gains
    prof = scenario("constant")
    base = simulate(P, gains, prof, Helix(), config=SimConfig(T=2.0, save_every=100))
    for cfg in (
        SimConfig(T=2.0, save_every=100, integrator="euler"),
        SimConfig(T=2.0, save_every=100, control_every=2),
    ):
        other = simulate(P, gains, prof, Helix(), config=cfg)
        np.testing.assert_allclose(other.final_state[0:3], base.final_state[0:3], atol=5e-3)
        assert not np.allclose(other.final_state, base.final_state, atol=1e-12)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(dt=0.0), "dt"),
        (dict(dt=-1e-3), "dt"),
        (dict(dt=float("nan")), "dt"),
        (dict(T=0.0), "T"),
        (dict(T=0.0015), "multiple of dt"),
        (dict(T=1.0, save_every=7), "save_every"),
        (dict(control_every=0), "control_every"),
        (dict(integrator="rk45"), "integrator"),
    ],
)
def test_bad_sim_config_is_refused(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SimConfig(**kwargs)


def test_bad_shapes_are_refused(lmi_gains):
    gains, _ = lmi_gains
    with pytest.raises(ValueError, match="K_pid must have shape"):
        simulate(P, Gains(K_pid=jnp.zeros((3, 8)), K_ts=gains.K_ts), scenario("constant"), Helix())
    with pytest.raises(ValueError, match="x0 must have shape"):
        simulate(P, gains, scenario("constant"), Helix(), jnp.zeros(11))


def test_quaternion_rollout_agrees_with_euler_state_integration(lmi_gains):
    """SPEC §2: the quaternion form is the same ODE; agreement to integration-error level."""
    gains, _ = lmi_gains
    prof = scenario("large-step", step_time=1.0)
    runs = {
        att: simulate(
            P, gains, prof, Helix(), config=SimConfig(T=4.0, save_every=100, attitude=att)
        )
        for att in ("quaternion", "euler")
    }
    np.testing.assert_allclose(runs["quaternion"].state, runs["euler"].state, atol=1e-8)
    np.testing.assert_allclose(
        runs["quaternion"].metrics.rmse, runs["euler"].metrics.rmse, rtol=1e-8
    )


def test_control_every_is_the_loop_rates_of_the_same_pipeline(lmi_gains):
    """The ideal plant is the field pipeline with identity stages: ideal conditions with
    both loops every 2 steps give the rollout and the metrics (saturation, premise box and
    attitude error against the held setpoint, counted every step) of conditions that only
    set both loops' rates to 500 Hz, bitwise."""
    from agriuav_jax.field.conditions import conditions_from_dict

    gains, _ = lmi_gains
    prof = scenario("large-step")
    cfg = SimConfig(T=0.5, save_every=50)
    every = simulate(P, gains, prof, Helix(), config=dataclasses.replace(cfg, control_every=2))
    rates = conditions_from_dict({"rates": {"position_hz": 500.0, "attitude_hz": 500.0}})
    assert not rates.ideal and not rates.sensing
    slow = simulate(P, gains, prof, Helix(), config=cfg, conditions=rates)
    for a, b in zip(jax.tree.leaves(every), jax.tree.leaves(slow), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    base = simulate(P, gains, prof, Helix(), config=cfg)
    assert not np.array_equal(np.asarray(every.state), np.asarray(base.state))
