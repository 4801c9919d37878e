"""``lqr`` designed on the model with the tank's slosh states (issue 52 §3): the simulator's
own linearised loop has the design's eigenvalues (the separation principle: the LQR's and the
Kalman predictor's), its gains files round-trip, and bad designs are refused naming the
field."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agriuav_jax.analysis import linearize as lin
from agriuav_jax.cli import main
from agriuav_jax.flight import get_controller, slosh_design
from agriuav_jax.flight import lqr as lqr_mod
from agriuav_jax.flight.slosh_design import SloshDesign, augmented_model
from agriuav_jax.gains.files import load_gains, save_gains
from agriuav_jax.gains.synthesis import synthesize
from agriuav_jax.model.params import UAVParams
from agriuav_jax.model.vehicle import load_vehicle

SLOSH = load_vehicle("tuning/vehicles/heavy-sprayer-slosh.toml")


def _gains(mass: float = 70.0):
    seed = get_controller("lqr").seed(synthesize(SLOSH.params)[0], SLOSH.params)
    return dataclasses.replace(seed, slosh=SloshDesign.seed(mass))


def test_the_loop_has_the_eigenvalues_of_the_lqr_and_of_the_kalman_predictor():
    """Ideal, hover at the design mass, dt = 1 ms: the simulator's linearised loop (RK4,
    the tank's slosh simulated, the controller's predictor in its state) has exactly the
    eigenvalues of ``A − BK`` and of ``A − LC`` of the design model (exact ZOH), both
    Schur-stable, and its decay rate is the slower of the two."""
    P, g, h, md = SLOSH.params, _gains(), 1e-3, 70.0
    K, obs = lqr_mod._design(g, P, h)  # one design mass: G = 1
    K, A, B, L = (np.asarray(x)[0] for x in (K, obs.A, obs.B, obs.L))
    n = A.shape[0]
    assert n == 15 + 4 and K.shape == (4, n) and L.shape == (n, 15)  # one tank: (ξ, ξ̇) in x, y
    C = np.eye(15, n)
    control, estimate = np.linalg.eigvals(A - B @ K), np.linalg.eigvals(A - L @ C)
    assert np.max(np.abs(control)) < 1.0 and np.max(np.abs(estimate)) < 1.0
    loop = lin.closed_loop(gains=g, params=P)
    z, res = lin.trim(loop, md, g)
    assert float(res) < 1e-10
    ev = np.linalg.eigvals(np.asarray(lin.jacobian(loop, z, md, g)))
    ev = ev[np.abs(ev) > 1e-6]  # the held rotor speeds' zero modes dropped
    design = np.concatenate([control, estimate])
    assert ev.shape == design.shape
    for lam in design:  # measured: 8.5e-13
        assert np.min(np.abs(ev - lam)) < 1e-8, lam
    rate = -np.log(np.max(np.abs(design))) / h
    np.testing.assert_allclose(float(lin.decay_rate(g, md, loop)), rate, rtol=1e-6)


def test_the_design_model_is_the_rigid_one_plus_the_slosh_that_it_drives():
    """At a fill whose moving mass is tiny the augmented model's rigid block is the rigid
    design model's (to the slosh mass's coupling), and a roll or pitch torque drives the
    slosh states (a tilt alone does not: the thrust tilts with the tank)."""
    P = SLOSH.params
    A, B = augmented_model(P, 50.001, 1e-3)
    Ar, Br = lqr_mod.design_model(dataclasses.replace(P, m_hat=50.001, payload=None), 1e-3)
    np.testing.assert_allclose(np.asarray(A[:15, :15]), np.asarray(Ar), atol=1e-6)
    np.testing.assert_allclose(np.asarray(B[:15]), np.asarray(Br), atol=1e-6)
    A, B = augmented_model(P, 90.0, 1e-3)
    np.testing.assert_array_equal(np.asarray(A[15:, 6:9]), 0.0)
    assert float(np.min(np.max(np.abs(np.asarray(B[15:, 1:3])), axis=0))) > 0.0


def test_a_gains_file_with_the_design_round_trips_and_bad_ones_exit_2(tmp_path, capsys):
    g = _gains()
    path = tmp_path / "g.json"
    save_gains(path, g)
    back = load_gains(path)
    assert back.slosh.masses == (70.0,)
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(g), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    good = json.loads(path.read_text())
    bad = {
        "slosh.q": (lambda d: d["slosh"].update(q=[1.0, 1.0, 0.0, 1.0]), "field 'q' must be > 0"),
        "slosh.masses": (lambda d: d["slosh"].update(masses=[80.0, 60.0]), "'masses' must be >"),
        "slosh.masses, one": (lambda d: d["slosh"].update(masses=70.0), "'masses' must be a list"),
        "a schedule without an estimate": (
            lambda d: d["slosh"].update(masses=[60.0, 80.0]),
            "several masses schedules the design on the mass estimate",
        ),
        "slosh.noise": (lambda d: d["slosh"].update(noise=[1.0, 2.0]), "field 'noise' must"),
        "slosh.gain": (lambda d: d["slosh"].update(gain=1.0), "field 'gain' is not a param"),
    }
    for edit, message in bad.values():
        d = json.loads(json.dumps(good))
        edit(d)
        path.write_text(json.dumps(d))
        with pytest.raises(ValueError, match=message):
            load_gains(path)
    out = tmp_path / "out"
    args = ["simulate", "--scenario", "constant", "--T", "0.01", "--gains", str(path)]
    assert main(args + ["--out", str(out)]) == 2
    assert "slosh" in capsys.readouterr().err and not out.exists()


def test_the_design_needs_a_moving_payload_and_a_fill():
    with pytest.raises(ValueError, match="needs a vehicle with a moving payload"):
        augmented_model(UAVParams(), 1.5, 1e-3)
    with pytest.raises(ValueError, match="'slosh.masses' must exceed the airframe's m_hat"):
        augmented_model(SLOSH.params, 50.0, 1e-3)


def test_the_schedule_is_each_design_at_its_mass_and_linear_between():
    """The weights of a mass on the design grid: one-hot at a grid mass, linear between its
    neighbours, clipped outside; the scheduled matrix is the same blend of the designs, for
    one parameter set (the batch from the masses) and for a batch of sets."""
    grid = (55.0, 60.0, 70.0)
    m = jnp.array([55.0, 57.5, 66.0, 70.0, 90.0, 50.0])
    w = slosh_design.schedule_weights(grid, m)
    expect = np.array([[1, 0, 0], [0.5, 0.5, 0], [0, 0.4, 0.6], [0, 0, 1], [0, 0, 1], [1, 0, 0]]).T
    np.testing.assert_allclose(np.asarray(w), expect, atol=1e-12)
    M = jax.random.normal(jax.random.key(0), (3, 4, 5))
    one = slosh_design.scheduled(M, w, 2)  # (4, 5, 6)
    np.testing.assert_allclose(np.asarray(one[..., 2]), 0.4 * M[1] + 0.6 * M[2], rtol=1e-12)
    batched = jnp.broadcast_to(M[..., None], (3, 4, 5, 6))
    np.testing.assert_allclose(np.asarray(slosh_design.scheduled(batched, w, 2)), one)


def test_the_scheduled_controller_at_a_design_mass_is_that_mass_design(monkeypatch):
    """A schedule over 60, 70 and 80 kg, the mass estimate at 70 kg: the law's gain and
    predictor are the one design's at 70 kg; at 75 kg, the mean of 70's and 80's."""
    P, h = SLOSH.params, 2e-3
    est = load_gains("tuning/results/paper-adaptive_sprayer/gains.json").estimator
    sched = dataclasses.replace(_gains(), estimator=est, slosh=SloshDesign.seed(60, 70, 80))
    prepare = jax.jit(lambda g: lqr_mod._prepare(g, P, h))  # as a rollout prepares them
    prep = prepare(sched)
    assert prep.K.shape == (3, 4, 19) and prep.observer.A.shape == (3, 19, 19)
    one = prepare(_gains(70.0))
    state = lqr_mod._init(sched, P, (), jnp.float64)
    for mass, expect in ((70.0, one.K[0]), (75.0, 0.5 * (prep.K[1] + prep.K[2]))):
        monkeypatch.setattr(lqr_mod, "_mass_belief", lambda g, u, s, m=mass: jnp.asarray(m))
        K, obs = lqr_mod._at_belief(prep, P, state)
        scale = float(np.max(np.abs(expect)))  # the decoupled entries are rounding (1e-10 of it)
        np.testing.assert_allclose(np.asarray(K), np.asarray(expect), atol=1e-9 * scale)
        if mass == 70.0:
            for a, b in zip(obs, one.observer, strict=True):
                scale = float(np.max(np.abs(b[0])))
                np.testing.assert_allclose(np.asarray(a), np.asarray(b[0]), atol=1e-9 * scale)


def test_a_controllers_estimate_of_the_liquid_counts_with_the_liquids_modes():
    """The certificate's payload modes (participation more than half on the payload's
    states): in a loop where the controller carries an estimate ŝ of the liquid's states
    s, the liquid's own mode participates in s, and the estimate's error mode (ŝ − s, a
    motion of the liquid the controller has not seen yet) in ŝ alone. Named
    ``ctrl.payload_hat[i]``, the estimate counts with the liquid: both pairs are payload
    modes; under another name the error's pair would be asked the rigid modes' decay."""
    from agriuav_jax.analysis.certificate import split_payload_modes

    def pair(r, th):
        return r * np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])

    # (x, s, e) with ŝ = s − e: the liquid's mode on (s, ŝ), the error's on ŝ alone
    core = np.zeros((5, 5))
    core[0, 0] = 0.9
    core[1:3, 1:3], core[3:5, 3:5] = pair(0.999, 0.02), pair(0.998, 0.02)
    T = np.eye(5)
    T[3:5, 1:3], T[3:5, 3:5] = np.eye(2), -np.eye(2)  # to (x, s, ŝ)
    A = T @ core @ np.linalg.inv(T)
    plant = ["state.x", "payload.xi_x", "payload.xi_dot_x"]
    names = plant + ["ctrl.payload_hat[0]", "ctrl.payload_hat[2]"]
    modes, rigid = split_payload_modes(A, names, 0.1, SLOSH.params, 70.0)
    assert len(modes) == 2 and all(m[:2] == (0, "x") for m in modes)
    assert rigid == pytest.approx(0.9)
    other = plant + ["ctrl.other[0]", "ctrl.other[1]"]
    modes, rigid = split_payload_modes(A, other, 0.1, SLOSH.params, 70.0)
    assert len(modes) == 1 and abs(rigid) == pytest.approx(0.998)


def test_the_tuners_log_scale_reaches_the_slosh_designs_weights():
    """``mode = "log"`` scales the nested design's ``q``, ``process`` and ``noise`` too (its
    ``LOG_FIELDS``), after lqr's 19 rigid weights; θ = 0 is the seed, and a θ on one entry
    scales that entry alone."""
    from agriuav_jax.tuning.parametrization import GainParametrization

    seed = _gains()
    param = GainParametrization.for_seed(seed, "log", log_bound=1.0)
    assert param.size == 19 + 4 + 4 + 1
    assert [n for n in param.names() if "slosh" in n][:2] == ["log_slosh_q_0", "log_slosh_q_1"]
    same = param.gains(seed, param.init())
    for a, b in zip(jax.tree.leaves(same), jax.tree.leaves(seed), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b))
    theta = param.init().at[19 + 4 + 2].set(0.5)  # process[2], the x velocity's
    moved = param.gains(seed, theta)
    np.testing.assert_allclose(
        np.asarray(moved.slosh.process), np.asarray(seed.slosh.process) * [1, 1, np.e**0.5, 1]
    )
    assert moved.slosh.masses == seed.slosh.masses and moved.q_pos is not None
