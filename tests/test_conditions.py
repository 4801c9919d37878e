"""Conditions files and presets: what is read, what is refused (exit 2, key named)."""

import dataclasses
import json

import jax
import numpy as np
import pytest

import agriuav_jax as ag
from agriuav_jax.cli import main
from agriuav_jax.field.conditions import (
    IDEAL,
    conditions_from_dict,
    conditions_to_dict,
    load_conditions,
    schedule,
)
from agriuav_jax.gains.files import save_gains


def test_presets_and_round_trip(tmp_path):
    assert load_conditions("ideal") == IDEAL and IDEAL.ideal
    field = load_conditions("field")
    assert not field.ideal and field.noise and field.motor.lag and field.wind.on
    assert field.estimator.kind == "kalman" and field.wind.turbulence == "dryden"
    assert np.allclose(field.gnss.position_noise, (0.02, 0.02, 0.04))
    assert schedule(field, 1e-3) == (20, 2, 100, 50, 60)
    for c in (IDEAL, field):
        assert conditions_from_dict(conditions_to_dict(c)) == c
    # a file names only what differs; sections it leaves out keep the preset's values
    path = tmp_path / "gusty.toml"
    path.write_text(
        'preset = "field"\n[motor]\ntime_constant = 0.05\n[wind]\n'
        "gusts = [{start = 1.0, duration = 2.0, amplitude = [1.0, 0.0, 0.0]}]\n"
    )
    c = load_conditions(path)
    assert float(c.motor.time_constant) == 0.05 and len(c.wind.gusts) == 1
    assert c.gnss == field.gnss and c.wind.turbulence == "dryden"
    # zeros everywhere are ideal
    zero = tmp_path / "zero.toml"
    zero.write_text("[motor]\ntime_constant = 0.0\n[wind]\nmean = [0, 0, 0]\n")
    assert load_conditions(zero).ideal


def test_conditions_are_a_pytree_with_static_structure():
    field = load_conditions("field")
    leaves, treedef = jax.tree.flatten(field)
    assert len(leaves) == 15  # tau, 6 GNSS sigmas, 3 IMU, 3 mean wind, w20, altitude
    other = dataclasses.replace(field, motor=dataclasses.replace(field.motor, time_constant=0.05))
    assert jax.tree.structure(other) == treedef  # a new number: no retrace
    assert jax.tree.structure(IDEAL) != treedef


@pytest.mark.parametrize(
    "text, message",
    [
        ("[motor]\ntau = 0.03\n", "unknown key motor.tau"),
        ("[motr]\ntime_constant = 0.03\n", "unknown section [motr]"),
        ('preset = "windy"\n', "preset must be one of"),
        ('[motor]\ntime_constant = "fast"\n', "motor.time_constant must be a number"),
        ("[motor]\ntime_constant = nan\n", "motor.time_constant must be finite"),
        ("[motor]\ntime_constant = -0.1\n", "motor.time_constant must be >= 0"),
        ("[motor]\ntime_constant = 0.0015\n", "motor.time_constant (0.0015 s) must be 0"),
        ("[rates]\nposition_hz = 0\n", "rates.position_hz must be > 0"),
        ("[rates]\nposition_hz = 300\n", "rates.position_hz gives a period"),
        ("[rates]\nposition_hz = 40\nattitude_hz = 100\n", "rates.position_hz (40.0) must divide"),
        ("[gnss]\nposition_noise = [0.1, 0.1]\n", "gnss.position_noise must be a list of 3"),
        ("[gnss]\nrate_hz = 10\ndelay = 0.2\n", "gnss.delay (0.2 s) must be shorter"),
        ("[gnss]\nrate_hz = 10\ndelay = 0.0005\n", "gnss.delay gives a period"),
        ('[estimator]\nkind = "ekf"\n', "estimator.kind must be one of"),
        ("[wind]\nmean = [1, 2, inf]\n", "wind.mean[2] must be finite"),
        ("[wind]\nmean = [40, 0, 0]\n", "wind.mean[0] must be >= -30 and <= 30"),
        ("[wind]\ngusts = [{start = 1.0, amplitude = [1, 0, 0]}]\n", "wind.gusts[0] needs"),
        ("[wind]\ngusts = [{start = 1, duration = 1, amp = [1, 0, 0]}]\n", "wind.gusts[0].amp"),
        ("[wind]\naltitude = 500\n", "wind.altitude must be"),
    ],
)
def test_bad_conditions_file_exits_2_naming_the_key(tmp_path, capsys, lmi_gains, text, message):
    gains = tmp_path / "g.json"
    save_gains(gains, *lmi_gains)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "out"
    rc = main(
        [
            "simulate",
            "--scenario",
            "constant",
            "--T",
            "0.1",
            "--gains",
            str(gains),
            "--conditions",
            str(path),
            "--out",
            str(out),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2, err
    assert message in err, err
    assert not out.exists()


def test_unknown_preset_name_is_refused(capsys):
    assert main(["simulate", "--scenario", "constant", "--conditions", "windy"]) == 2
    assert "does not exist (nor is it a preset: ideal, field)" in capsys.readouterr().err


def test_simulate_and_montecarlo_record_the_conditions(tmp_path, lmi_gains):
    gains = tmp_path / "g.json"
    save_gains(gains, *lmi_gains)
    out = tmp_path / "sim"
    args = ["--T", "0.2", "--gains", str(gains), "--conditions", "field"]
    assert main(["simulate", "--scenario", "small-step", *args, "--out", str(out)]) == 0
    assert (out / "metrics.json").exists()
    mc_out = tmp_path / "mc"
    assert main(["montecarlo", "--n", "4", "--block", "4", *args, "--out", str(mc_out)]) == 0
    summary = json.loads((mc_out / "summary.json").read_text())
    assert summary["conditions"] == conditions_to_dict(load_conditions("field"))


def test_recipe_conditions_table_and_preset(tmp_path):
    from agriuav_jax.tuning.recipe import load_recipe

    path = tmp_path / "r.toml"
    path.write_text('conditions = "field"\n[train]\nsteps = 2\n')
    assert load_recipe(path)["conditions"] == conditions_to_dict(load_conditions("field"))
    path.write_text("[conditions.motor]\ntime_constant = 0.02\n")
    r = load_recipe(path)
    assert r["conditions"]["motor"]["time_constant"] == 0.02
    path.write_text("[conditions.motor]\ntau = 0.02\n")
    with pytest.raises(ValueError, match=r"\[conditions\] unknown key motor.tau"):
        load_recipe(path)


def test_ideal_conditions_equal_the_default_rollout(lmi_gains):
    gains, _ = lmi_gains
    cfg = ag.SimConfig(T=2.0, save_every=10)
    prof = ag.scenario("small-step")
    a = ag.simulate(ag.UAVParams(), gains, prof, ag.Helix(), config=cfg)
    b = ag.simulate(
        ag.UAVParams(),
        gains,
        prof,
        ag.Helix(),
        config=cfg,
        conditions=load_conditions("ideal"),
        key=jax.random.key(7),
    )
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
