"""The flight-software stage (docs/controllers.md): ``paper`` is the rollout of every release
before the interface, the mass estimator on analytic cases and against finite differences,
``paper-adaptive`` under jit, vmap and the linearisation, and every bad gains file."""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import agriuav_jax as ag
from agriuav_jax.analysis import linearize as lin
from agriuav_jax.cli import main
from agriuav_jax.flight import (
    CONTROLLERS,
    AdaptiveGains,
    MassEstimatorParams,
    controller_of,
    get_controller,
)
from agriuav_jax.flight import mass_estimator as me
from agriuav_jax.flight.base import MassMeasurement
from agriuav_jax.gains.files import load_gains, save_gains

ROOT = Path(__file__).resolve().parents[1]
P = ag.UAVParams()
#: The last revision before the flight-software interface: the rollouts it gives are the
#: reference that ``paper`` must reproduce (bitwise under ideal, 1e-12 under field).
BASELINE = "3a3f918"

_ROLLOUTS = textwrap.dedent(
    """
    import sys
    import jax
    import numpy as np
    jax.config.update("jax_enable_x64", True)
    sys.path.insert(0, sys.argv[1])
    import agriuav_jax as ag
    assert ag.__file__.startswith(sys.argv[1]), ag.__file__
    gains, _ = ag.synthesize()
    cfg = ag.SimConfig(T=2.0, dt=1e-3, save_every=10)
    prof = ag.MassProfile(np.array([0.0, 1.0, 1.0, 2.0]), np.array([1.121, 1.121, 2.5, 2.5]))
    out = {}
    # the field preset less what has been drawn differently since (2026-12-18): the IMU's
    # angle and rate noise (now drawn per position period) and the turbulence (now at its
    # own rate); GNSS and accelerometer noise, rates, lag, Kalman and mean wind stay
    field = ag.conditions_from_dict(
        {
            "preset": "field",
            "imu": {"rate_noise": 0.0, "attitude_noise_deg": 0.0},
            "wind": {"turbulence": "none"},
        }
    )
    for name, cond in (("ideal", ag.IDEAL), ("field", field)):
        sol = ag.simulate(ag.UAVParams(), gains, prof, ag.Helix(), config=cfg, conditions=cond)
        out[name] = np.asarray(sol.state)
        out[name + "_rmse"] = np.asarray(sol.metrics.rmse)
    np.savez(sys.argv[2], **out)
    """
)


def _rollouts_of(tree: Path, out: Path) -> dict:
    subprocess.run(
        [sys.executable, "-c", _ROLLOUTS, str(tree), str(out)],
        check=True,
        capture_output=True,
        env={
            "PATH": "/usr/bin:/bin",
            "JAX_PLATFORMS": "cpu",
            "XLA_FLAGS": os.environ.get("AGRIUAV_TEST_XLA_FLAGS", ""),  # conftest's
        },
    )
    return dict(np.load(out))


def test_paper_is_the_rollout_before_the_interface(tmp_path):
    """The issue's equivalence: the same scenario through the old stepper (a git worktree of
    BASELINE) and through ``paper``: bitwise under ideal, 1e-12 under field (the preset
    without the two noises whose draws changed since, ``_ROLLOUTS``: their statistics are
    tested in ``test_wind.py`` and ``test_field.py``)."""
    old = tmp_path / "old"
    try:
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(old), BASELINE],
            check=True,
            capture_output=True,
        )
    except (OSError, subprocess.CalledProcessError) as exc:  # a source tarball, no history
        pytest.skip(f"no git history with {BASELINE}: {exc}")
    try:
        a = _rollouts_of(old, tmp_path / "old.npz")
        b = _rollouts_of(ROOT, tmp_path / "new.npz")
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(old)])
    assert np.array_equal(a["ideal"], b["ideal"]), "ideal rollout not bitwise equal"
    assert np.array_equal(a["ideal_rmse"], b["ideal_rmse"])
    np.testing.assert_allclose(b["field"], a["field"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(b["field_rmse"], a["field_rmse"], rtol=0, atol=1e-12)


def test_registry_and_lookup(lmi_gains):
    gains, _ = lmi_gains
    assert controller_of(gains).name == "paper"
    ad = get_controller("paper-adaptive").seed(gains)
    assert isinstance(ad, AdaptiveGains) and controller_of(ad).name == "paper-adaptive"
    assert set(CONTROLLERS) >= {"paper", "paper-adaptive"}
    with pytest.raises(ValueError, match="unknown controller 'pid'"):
        get_controller("pid")
    with pytest.raises(ValueError, match="no registered controller"):
        controller_of({"K_pid": 1})


# -- the estimator alone ------------------------------------------------------------------


def _run_estimator(p, m_hat, true_mass, H, period, n, est=None):
    """``n`` updates with the exact measurement of ``true_mass`` (f = H / m)."""
    est = me.init_estimate(p, m_hat, (), jnp.float64) if est is None else est
    out = []
    for m in np.broadcast_to(true_mass, (n,)):
        est = me.update(p, m_hat, est, jnp.asarray(H / m), jnp.asarray(H), period)
        out.append(float(me.estimate_mass(est)))
    return est, np.asarray(out)


def test_estimator_constant_mass_is_a_fixed_point():
    p = MassEstimatorParams()
    est, m = _run_estimator(p, P.m_hat, P.m_hat, P.m_hat * P.g, 0.02, 50)
    np.testing.assert_allclose(m, P.m_hat, rtol=1e-14)


def test_estimator_takes_off_with_a_full_tank_in_one_update():
    """Large initial uncertainty: the first measurement of a 3 kg vehicle that believes m̂
    moves the estimate most of the way (K H ≈ 1), the next ones finish."""
    p = MassEstimatorParams()
    _, m = _run_estimator(p, P.m_hat, 3.0, P.m_hat * P.g, 0.02, 5)
    assert abs(m[0] / 3.0 - 1) < 0.05 and abs(m[-1] / 3.0 - 1) < 1e-3


def test_estimator_step_converges_at_its_linearised_rate():
    """A small step (inside the gate) decays geometrically at the rate of the update's
    linearisation at the converged filter, ``∂θ'/∂θ = 1 − K H = r / (H² P⁻ + r)``, and that
    rate is the same at every mass (the process noise is relative, ``P⁻ = P + q θ² Δ``)."""
    p = MassEstimatorParams()
    period, r = 0.02, p.accel_noise**2
    rates = []
    for m0 in (P.m_hat, 2.5):
        H = m0 * P.g
        est, _ = _run_estimator(p, P.m_hat, m0, H, period, 400)  # variance converged
        np.testing.assert_allclose(float(est.var), me.steady_variance(p, m0, P.g, period))
        f0 = H / m0  # the fixed point: no innovation

        def one(th, est=est, f=f0, H=H):
            return me.update(p, P.m_hat, est._replace(inv_mass=th), f, H, period).inv_mass

        rate = float(jax.jacfwd(one)(est.inv_mass))
        P_minus = float(est.var) + p.process_noise * float(est.inv_mass) ** 2 * period
        np.testing.assert_allclose(rate, r / (H * H * P_minus + r), rtol=1e-12)
        rates.append(rate)
        m1 = m0 * 1.0005  # innovation far inside the 3σ gate
        errs = []
        for _ in range(6):
            est = me.update(p, P.m_hat, est, H / m1, H, period)
            errs.append(float(est.inv_mass) - 1.0 / m1)
        assert bool(np.all(np.abs(est.ratio_lp) < 0.5))
        np.testing.assert_allclose(np.array(errs[1:]) / np.array(errs[:-1]), rate, rtol=2e-3)
    np.testing.assert_allclose(rates[0], rates[1], rtol=1e-9)


def test_estimator_gate_rejects_one_outlier_and_follows_a_persistent_step():
    p = MassEstimatorParams()
    H, period = P.m_hat * P.g, 0.02
    est, _ = _run_estimator(p, P.m_hat, P.m_hat, H, period, 400)
    spike = me.update(p, P.m_hat, est, jnp.asarray(0.5 * P.g), H, period)  # one outlier
    assert float(spike.inv_mass) == float(est.inv_mass)
    # the paper's large step: gated at the first update, the filter re-opened at the second
    # (the low-passed test ratio 0.4, then 0.64 > 1/2 at Δ / bias_time = 0.4)
    _, m = _run_estimator(p, P.m_hat, 2.5, H, period, 10, est)
    assert abs(m[0] - P.m_hat) < 1e-12
    assert abs(m[1] / 2.5 - 1) < 0.01 and abs(m[-1] / 2.5 - 1) < 1e-3


def test_estimator_gradient_against_central_differences():
    """d(estimate after a small step)/d(q, r) against central differences, in log scale."""
    H, period = P.m_hat * P.g, 0.02

    def final(log_qr):
        p = MassEstimatorParams(process_noise=jnp.exp(log_qr[0]), accel_noise=jnp.exp(log_qr[1]))
        est = me.init_estimate(p, P.m_hat, (), jnp.float64)
        for k in range(40):
            m = P.m_hat if k < 20 else P.m_hat * 1.003
            est = me.update(p, P.m_hat, est, H / m, jnp.asarray(H), period)
        return 1.0 / est.inv_mass

    x = jnp.log(jnp.array([5e-4, 0.2]))
    g = jax.grad(final)(x)
    h = 1e-5
    fd = jnp.array([(final(x + h * e) - final(x - h * e)) / (2 * h) for e in jnp.eye(2)])
    assert float(jnp.max(jnp.abs(g))) > 1e-8
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-12)


# -- paper-adaptive in the loop -------------------------------------------------------------


@pytest.fixture(scope="module")
def adaptive(lmi_gains):
    return get_controller("paper-adaptive").seed(lmi_gains[0])


def test_adaptive_holds_height_through_the_large_step(lmi_gains, adaptive):
    """Ideal, hover: the paper's large step sinks the paper's loop ~2.5 m, the adaptive one
    a few cm; its estimate is exact within 1 % from 3 s after the step on (exact
    accelerometer), and on a constant mass it stays at m̂."""
    cfg = ag.SimConfig(T=14.0, save_every=10)
    prof = ag.MassProfile(np.array([0.0, 10.0, 10.0, 14.0]), np.array([P.m_hat, P.m_hat, 2.5, 2.5]))
    ez = {}
    for name, g in (("paper", lmi_gains[0]), ("adaptive", adaptive)):
        sol = ag.simulate(P, g, prof, ag.Hover(), config=cfg)
        ez[name] = float(np.max(np.abs(sol.state[:, 2] - sol.ref[:, 2])))
    assert ez["paper"] > 1.0 and ez["adaptive"] < 0.05, ez
    t, m, mh = np.asarray(sol.t), np.asarray(sol.mass), np.asarray(sol.mass_estimate)
    assert np.all(np.abs(mh[t < 9.99] / P.m_hat - 1) < 1e-9)
    assert np.all(np.abs(mh[t >= 13.0] / m[t >= 13.0] - 1) < 0.01)


def test_adaptive_jit_equals_eager_and_vmap_equals_a_loop(adaptive):
    cfg = ag.SimConfig(T=0.5, save_every=10)
    profs = [
        ag.MassProfile(np.array([0.0, 0.2, 0.2, 0.5]), np.array([P.m_hat, P.m_hat, m, m]))
        for m in (1.5, 2.0, 2.8)
    ]
    batch = ag.simulate_batch(P, adaptive, ag.stack_profiles(profs), ag.Hover(), config=cfg)
    for i, prof in enumerate(profs):
        one = ag.simulate(P, adaptive, prof, ag.Hover(), config=cfg)
        np.testing.assert_allclose(batch.state[i], one.state, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batch.mass_estimate[i], one.mass_estimate, atol=1e-12)
    from agriuav_jax.sim.rollout import _rollout, initial_state

    x0 = initial_state(ag.Hover(), jnp.float64)
    with jax.disable_jit():
        eager = _rollout(
            P,
            adaptive,
            profs[0].times,
            profs[0].masses,
            ag.Hover(),
            x0,
            dataclasses.replace(cfg, T=0.05),
        )
    jitted = ag.simulate(P, adaptive, profs[0], ag.Hover(), config=dataclasses.replace(cfg, T=0.05))
    np.testing.assert_allclose(eager.state, jitted.state, rtol=0, atol=1e-12)
    np.testing.assert_allclose(eager.mass_estimate, jitted.mass_estimate, rtol=0, atol=1e-12)


def test_adaptive_gradient_of_the_rollout_against_central_differences(adaptive):
    """The loss of a short ideal rollout through a small ramp (no gate switching) w.r.t. the
    estimator's log noise parameters and a scale of K_pid."""
    cfg = ag.SimConfig(T=0.4, save_every=20)
    prof = ag.MassProfile(np.array([0.0, 0.1, 0.4]), np.array([P.m_hat, P.m_hat, P.m_hat * 1.01]))

    def loss(x):
        est = dataclasses.replace(
            adaptive.estimator,
            process_noise=adaptive.estimator.process_noise * jnp.exp(x[0]),
            accel_noise=adaptive.estimator.accel_noise * jnp.exp(x[1]),
        )
        g = dataclasses.replace(adaptive, K_pid=adaptive.K_pid * jnp.exp(x[2]), estimator=est)
        sol = ag.simulate(P, g, prof, ag.Hover(), config=cfg)
        return sol.metrics.mean_squared_error * 1e6

    x = jnp.zeros(3)
    g = jax.grad(loss)(x)
    h = 1e-4
    fd = jnp.array([(loss(x + h * e) - loss(x - h * e)) / (2 * h) for e in jnp.eye(3)])
    assert float(jnp.min(jnp.abs(g))) > 0.0
    np.testing.assert_allclose(g, fd, rtol=2e-4)


def test_adaptive_linearisation_sees_the_estimator(adaptive, lmi_gains):
    """The estimator's state is part of the closed loop's state; the trim holds the estimate
    at the true mass and the loop decays (ideal, hover at 2.5 kg)."""
    loop = lin.closed_loop(controller="paper-adaptive")
    assert "ctrl.mass.inv_mass" in loop.names
    z, res = lin.trim(loop, 2.5, adaptive)
    assert float(res) < 1e-9
    np.testing.assert_allclose(float(z[loop.names.index("ctrl.mass.inv_mass")]), 1 / 2.5)
    assert float(lin.decay_rate(adaptive, 2.5, loop)) > 0.0
    # the paper's loop is another program, with its own state
    assert "ctrl.mass.inv_mass" not in lin.closed_loop().names


# -- gains files ------------------------------------------------------------------------------


def test_gains_file_round_trip_and_legacy_files(tmp_path, lmi_gains, adaptive):
    path = tmp_path / "a.json"
    save_gains(path, adaptive)
    back = load_gains(path)
    assert isinstance(back, AdaptiveGains)
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(adaptive), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    legacy = tmp_path / "legacy.json"
    legacy.write_text(
        json.dumps(
            {k: v for k, v in json.loads(path.read_text()).items() if k in ("K_pid", "K_ts")}
        )
    )
    assert controller_of(load_gains(legacy)).name == "paper"
    assert (
        controller_of(load_gains(ROOT / "tuning/results/field_robust/gains.json")).name == "paper"
    )


def _adaptive_dict(adaptive):
    d = json.loads(
        json.dumps(
            {"controller": "paper-adaptive", **CONTROLLERS["paper-adaptive"].to_dict(adaptive)}
        )
    )
    return d


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(controller="pid"), "field 'controller'"),
        (lambda d: d.pop("estimator"), "missing field 'estimator'"),
        (lambda d: d["estimator"].pop("gate"), "missing field 'gate'"),
        (lambda d: d.update(extra=1), "field 'extra' is not a parameter"),
        (lambda d: d["estimator"].update(speed=1), "field 'speed' is not a parameter"),
        (lambda d: d.update(K_pid=[[0.0] * 9] * 2), "field 'K_pid' must have shape"),
        (lambda d: d["estimator"].update(gate=[1.0, 2.0]), "field 'gate' must have shape"),
        (lambda d: d["estimator"].update(accel_noise=float("nan")), "must be finite"),
        (lambda d: d["estimator"].update(process_noise=-1.0), "estimator.process_noise"),
        (lambda d: d["estimator"].update(mass_min=1.0, mass_max=1.0), "mass_min"),
    ],
)
def test_bad_gains_files_exit_2_naming_the_field(tmp_path, capsys, adaptive, edit, message):
    d = _adaptive_dict(adaptive)
    edit(d)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d).replace("NaN", "NaN"))
    with pytest.raises(ValueError, match=message):
        load_gains(path)
    out = tmp_path / "out"
    rc = main(
        [
            "simulate",
            "--scenario",
            "constant",
            "--T",
            "0.01",
            "--gains",
            str(path),
            "--out",
            str(out),
        ]
    )
    assert rc == 2 and message.split("'")[0] in capsys.readouterr().err
    assert not out.exists()


def test_tuner_moves_the_estimators_noise_on_a_log_scale(lmi_gains, adaptive):
    from agriuav_jax.tuning import GainParametrization

    param = GainParametrization("pid9", ts_axis_scales=True, tune_estimator=True)
    assert param.size == 14 and param.names()[-2:] == ["log_process_noise", "log_accel_noise"]
    seed = param.gains(adaptive, param.init())
    for a, b in zip(jax.tree.leaves(seed), jax.tree.leaves(adaptive), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-15, atol=1e-12)
    th = param.init().at[-2].set(np.log(2.0)).at[-1].set(-np.log(2.0)).at[9].set(0.1)
    g = param.gains(adaptive, th)
    np.testing.assert_allclose(g.estimator.process_noise, 2 * adaptive.estimator.process_noise)
    np.testing.assert_allclose(g.estimator.accel_noise, adaptive.estimator.accel_noise / 2)
    np.testing.assert_allclose(g.K_ts[:, 0], adaptive.K_ts[:, 0] * np.exp(0.1))
    with pytest.raises(ValueError, match="tune_estimator needs"):
        param.gains(lmi_gains[0], param.init())


def _meas(f_z, H, vel_z=0.0):
    return MassMeasurement(
        jnp.asarray(f_z),
        jnp.asarray(H),
        jnp.asarray(H),
        jnp.array([0.0, 0.0, vel_z]),
        jnp.asarray(True),
    )


def test_flight_stack_estimators_on_analytic_cases():
    """PX4: bounded to MPC_THR_HOVER + 0.2 (a 2.5 kg vehicle is believed at the bound) and
    unused before the take-off time; ArduPilot: a first-order lag of 10 s in level hover,
    frozen while climbing; the oracle reads the history."""
    from agriuav_jax.flight.estimators import ESTIMATORS
    from agriuav_jax.flight.hover_thrust import ArduPilotParams, Px4Params, max_thrust
    from agriuav_jax.flight.oracle import OracleParams

    H, dt, t_max = P.m_hat * P.g, 0.02, max_thrust(P)
    px4, p = ESTIMATORS["px4"], Px4Params()
    s = px4.init(p, P, (), jnp.float64)
    for _ in range(1000):  # 20 s with the true mass 2.5 kg
        s = px4.update(p, P, s, _meas(H / 2.5, H), dt)
    bound = (P.m_hat * P.g / t_max + 0.2) * t_max / P.g
    np.testing.assert_allclose(float(px4.mass(p, P, s)), bound, rtol=1e-12)
    early = px4.update(p, P, px4.init(p, P, (), jnp.float64), _meas(H / 1.5, H), dt)
    assert float(px4.mass(p, P, early)) == pytest.approx(P.m_hat)  # before take-off
    ap, q = ESTIMATORS["ardupilot"], ArduPilotParams()
    s = ap.init(q, P, (), jnp.float64)
    n = 500  # 10 s at 50 Hz, hovering with the thrust of 1.5 kg
    for _ in range(n):
        s = ap.update(q, P, s, _meas(P.g, 1.5 * P.g), dt)
    expect = 1.5 + (P.m_hat - 1.5) * (1 - dt / (dt + 10.0)) ** n
    np.testing.assert_allclose(float(ap.mass(q, P, s)), expect, rtol=1e-12)
    climbing = ap.update(q, P, s, _meas(P.g, 3.0 * P.g, vel_z=1.0), dt)
    assert float(ap.mass(q, P, climbing)) == float(ap.mass(q, P, s))
    orc = ESTIMATORS["oracle"]
    o = OracleParams(jnp.array([0.0, 0.05, 0.05, 1.0]), jnp.array([1.0, 1.0, 2.0, 2.0]))
    s = orc.init(o, P, (), jnp.float64)
    masses = []
    for _ in range(4):
        s = orc.update(o, P, s, _meas(P.g, H), dt)
        masses.append(float(orc.mass(o, P, s)))
    assert masses == [1.0, 1.0, 1.0, 2.0]  # at t = 0, 0.02, 0.04, 0.06 s


def test_estimator_kind_in_gains_files(tmp_path, lmi_gains):
    from agriuav_jax.flight.hover_thrust import Px4Params

    g = AdaptiveGains(lmi_gains[0].K_pid, lmi_gains[0].K_ts, Px4Params())
    path = tmp_path / "px4.json"
    save_gains(path, g)
    assert json.loads(path.read_text())["estimator"]["kind"] == "px4"
    back = load_gains(path)
    assert isinstance(back.estimator, Px4Params) and float(back.estimator.thr_range) == 0.2
    d = json.loads(path.read_text())
    d["estimator"]["kind"] = "magic"
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="estimator.kind"):
        load_gains(path)


def test_field_adaptive_recipe_tunes_the_estimator(adaptive):
    """tuning/field_adaptive.toml: field_robust's constraints with the Lyapunov requirement,
    and the estimator's two noise parameters among the tuned θ."""
    from agriuav_jax.tuning import from_recipe as recipes
    from agriuav_jax.tuning.recipe import load_recipe

    r = load_recipe(ROOT / "tuning" / "field_adaptive.toml")
    robust = load_recipe(ROOT / "tuning" / "field_robust.toml")
    assert r["constraints"]["mass_range"] == robust["constraints"]["mass_range"]
    assert r["constraints"]["min_gain_margin_db"] == 6.0 and r["constraints"]["lyapunov"]
    param = recipes.build(r, adaptive)[0]
    assert param.tune_estimator and param.names()[-2:] == ["log_process_noise", "log_accel_noise"]
