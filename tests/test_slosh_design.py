"""``lqr`` designed on the model with the tank's slosh states (issue 52 §3): the simulator's
own linearised loop has the design's eigenvalues (the separation principle: the LQR's and the
Kalman predictor's), its gains files round-trip, and bad designs are refused naming the
field."""

import dataclasses
import json

import jax
import numpy as np
import pytest

from agriuav_jax.analysis import linearize as lin
from agriuav_jax.cli import main
from agriuav_jax.flight import get_controller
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
    K, obs = lqr_mod._design(g, P, h)
    A, B, L = (np.asarray(x) for x in (obs.A, obs.B, obs.L))
    n = A.shape[0]
    assert n == 15 + 4 and K.shape == (4, n) and L.shape == (n, 15)  # one tank: (ξ, ξ̇) in x, y
    C = np.eye(15, n)
    control, estimate = np.linalg.eigvals(A - B @ np.asarray(K)), np.linalg.eigvals(A - L @ C)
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
    assert back.slosh.mass == 70.0
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(g), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    good = json.loads(path.read_text())
    bad = {
        "slosh.q": (lambda d: d["slosh"].update(q=[1.0, 1.0, 0.0, 1.0]), "field 'q' must be > 0"),
        "slosh.mass": (lambda d: d["slosh"].update(mass=-1.0), "field 'mass' must be > 0"),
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
    with pytest.raises(ValueError, match="'slosh.mass' must exceed the airframe's m_hat"):
        augmented_model(SLOSH.params, 50.0, 1e-3)
