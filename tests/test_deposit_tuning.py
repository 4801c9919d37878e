"""Tuning for the deposit (issue 30 §6): the smoothed under-dosed share, the deposit loss's
gradient against central differences through the rollout and the deposit, a tuner step
on it, and the recipes and command lines a deposit tuning refuses."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agriuav_jax.mission import dose_metrics, soft_under
from agriuav_jax.tuning.recipe import load_recipe, validate_recipe

ROOT = Path(__file__).parents[1]


def test_soft_under_tends_to_the_under_dosed_share_and_has_a_gradient():
    """On a dose map with cells at 50-150 % of target, the smoothed share is
    :func:`dose_metrics`' step-function share at a small softness (and not at a large
    one), and its gradient in a
    cell below the threshold is negative (more liquid there, less under-dosed area)."""
    rng = np.random.default_rng(0)
    dose = jnp.asarray(rng.uniform(10.0, 30.0, (12, 15)))  # target 20 L/ha
    interior = np.zeros((12, 15), bool)
    interior[2:-2, 2:-2] = True
    hard = float(dose_metrics(dose, interior, interior, 20.0)["under"])
    assert 0.1 < hard < 0.5
    soft = {s: float(soft_under(dose, interior, 20.0, s)) for s in (0.2, 1e-4)}
    assert abs(soft[1e-4] - hard) < 1e-6 < abs(soft[0.2] - hard)
    grad = jax.grad(lambda d: soft_under(d, interior, 20.0, 0.05))(dose)
    low = np.asarray(interior & (np.asarray(dose) < 16.0))
    assert (np.asarray(grad)[low] < 0).all()
    assert (np.asarray(grad)[~interior] == 0).all()


@pytest.mark.parametrize(
    "deposit, message",
    [
        ({"width": 50.0}, "deposit.width and deposit.length must both be > 0"),
        ({"width": 50.0, "length": 40.0, "fill_min": 0.0}, r"deposit.fill_min must be in \(0, 1\]"),
        ({"width": 50.0, "length": 40.0, "wind_max": 40.0},
         r"deposit.wind_max must be in \[0, 30\]"),
        ({"width": 50.0, "length": 40.0, "cv_weight": 0.0, "under_weight": 0.0},
         "deposit.cv_weight or deposit.under_weight must be > 0"),
        ({"turn": "loop"}, "deposit.turn must be one of"),
        ({"spacing": 0.0}, "deposit.spacing must be > 0"),
        ({"under_softness": -1.0}, "deposit.under_softness must be > 0"),
        ({"swath": 9.0}, "unknown key deposit.swath"),
    ],
)  # fmt: skip
def test_bad_deposit_recipes_are_refused(deposit, message):
    with pytest.raises(ValueError, match=message):
        validate_recipe({"deposit": deposit})


def test_the_deposit_recipe_is_valid_and_off_by_default():
    r = load_recipe(ROOT / "tuning" / "sprayer_deposit.toml", m_hat=50.0)
    assert r["deposit"]["width"] > 0 and r["run"]["grad_mode"] == "reverse"
    assert load_recipe(ROOT / "tuning" / "sprayer_slosh.toml", m_hat=50.0)["deposit"]["width"] == 0


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--method", "cmaes"], "deposit] tunes with --method adam"),
        (["--conditions", "ideal"], "draws the mean wind"),
        (["--vehicle", "paper"], "has no [spray]"),
    ],
)
def test_a_deposit_tuning_refuses_what_it_cannot_take(tmp_path, capsys, extra, message):
    from agriuav_jax.cli import main

    out = tmp_path / "o"
    args = ["tune", "--config", str(ROOT / "tuning" / "sprayer_deposit.toml")]
    args += ["--vehicle", "heavy-sprayer", "--out", str(out), *extra]
    assert main(args) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_the_deposit_loss_gradient_matches_central_differences_and_a_step_descends():
    """Two sorties of a 20 × 30 m field (two rows, 9 s) on the heavy sprayer under `field`,
    each in its own drawn wind and fill: the reverse-mode gradient of the deposit loss
    (CV + smoothed under-dosed share) in θ equals central differences along its largest
    component and along a random direction, and a tuner step along it (the deposit as
    :func:`~agriuav_jax.tuning.train`'s task) lowers the loss on that minibatch."""
    from agriuav_jax import tuning as tn
    from agriuav_jax.field.conditions import load_conditions
    from agriuav_jax.flight import get_controller
    from agriuav_jax.gains.synthesis import synthesize
    from agriuav_jax.model.reference import Helix
    from agriuav_jax.model.vehicle import load_vehicle
    from agriuav_jax.sim.rollout import SimConfig
    from agriuav_jax.tuning.deposit_task import DepositConfig, DepositTask

    vehicle = load_vehicle("heavy-sprayer")
    seed = get_controller("paper-adaptive").seed(synthesize(vehicle.params)[0], vehicle.params)
    param = tn.GainParametrization.for_seed(seed, "log", False, 1.0, False, False)
    cfg = DepositConfig(width=20.0, length=30.0, headland=2.0, fill_min=0.6, turn="radius")
    task = DepositTask(
        cfg, vehicle, seed, param, load_conditions("field"), batch=2, seed=0, heldout_n=2,
        heldout_seed=7,
    )  # fmt: skip
    theta = param.init()
    loss, div, grad, _, spent = task.step(theta, 0)
    assert spent == task.cost
    assert div == 0 and np.isfinite(loss) and np.all(np.isfinite(np.asarray(grad)))
    draws = task._draws(task.seed + 1, 2)  # minibatch 0
    k = int(jnp.argmax(jnp.abs(grad)))
    u = jax.random.normal(jax.random.key(1), theta.shape, theta.dtype)
    for d in (jnp.zeros_like(theta).at[k].set(1.0), u / jnp.linalg.norm(u)):
        h = 1e-4
        up, down = (float(task._value(theta + s * h * d, draws)[0]) for s in (1, -1))
        fd = (up - down) / (2 * h)
        np.testing.assert_allclose(float(grad @ d), fd, rtol=1e-4, atol=1e-9)
    step = theta - 0.5 * grad / jnp.linalg.norm(grad)
    assert float(task._value(step, draws)[0]) < loss

    tc = tn.TrainConfig(batch=2, steps=1, heldout_n=2, eval_every=1)
    best, hist = tn.train(
        seed, param, tn.LossConfig(), SimConfig(T=1.0), tc, Helix(), task=task,
        optimizer=tn.default_optimizer(0.05),
    )  # fmt: skip
    assert len(hist.rows) == 2 and hist.rows[1]["accepted"]
    assert hist.rows[1]["rollouts"] == task.cost
    np.testing.assert_allclose(hist.rows[0]["heldout_loss"], task.heldout(theta)[0])
    assert np.isfinite(hist.rows[1]["heldout_loss"])


def test_the_checked_in_deposit_tuning_is_the_sloshing_sprayers():
    """``tuning/results/paper-adaptive_sprayer_deposit`` (tuning/sprayer_deposit.toml) is a
    valid ``paper-adaptive`` file for the sprayer with its tank sloshing, and its report's
    deposit evaluation flew every sortie without a divergence."""
    import json

    from agriuav_jax.flight import controller_of
    from agriuav_jax.gains.files import gains_vehicle, load_gains
    from agriuav_jax.model.vehicle import load_vehicle

    res = ROOT / "tuning" / "results" / "paper-adaptive_sprayer_deposit"
    v = load_vehicle(ROOT / "tuning" / "vehicles" / "heavy-sprayer-slosh.toml")
    assert gains_vehicle(res / "gains.json") == v.record()
    assert controller_of(load_gains(res / "gains.json")).name == "paper-adaptive"
    report = json.loads((res / "report.json").read_text())
    assert report["recipe"].endswith("sprayer_deposit.toml")
    for key in ("deposit_seed_gains", "deposit_tuned_gains"):
        assert report[key]["diverged_rate"] == 0.0 and report[key]["n"] >= 32


def test_the_checked_in_deposit_tuning_is_certified_and_seeded_by_the_z_rmse_set():
    """The deposit set is certified over the sprayer's [50, 90] kg with the slosh damped at
    least half its own, by a certificate whose margins see the lightly damped modes, and was
    seeded by the checked-in z-RMSE-tuned ``paper-adaptive_sprayer`` set."""
    import json

    from agriuav_jax.analysis import margins
    from agriuav_jax.gains.files import load_gains

    res = ROOT / "tuning" / "results" / "paper-adaptive_sprayer_deposit"
    record = json.loads((res / "gains.json").read_text())
    cert = record["closed_loop_certificate"]
    assert cert["requirements"]["gain_margin_db"].get("frequencies") == margins.FREQUENCIES
    assert cert["certified"] and cert["masses"][0] == 50.0 and cert["masses"][-1] == 90.0
    assert cert["requirements"]["payload_damping"]["pass"]
    z_rmse = load_gains(ROOT / "tuning" / "results" / "paper-adaptive_sprayer" / "gains.json")
    np.testing.assert_array_equal(record["tuning"]["seed_K_pid"], np.asarray(z_rmse.K_pid))
