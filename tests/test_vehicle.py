"""Vehicle files and presets (issue 21 §1–2): the paper's airframe unchanged, the heavy
sprayer's numbers and its re-synthesized gains, bad files naming ``section.key``, gains made
for one vehicle refused on another."""

import json
import re
from pathlib import Path

import jax
import numpy as np
import pytest

import agriuav_jax as ag
from agriuav_jax.cli import main
from agriuav_jax.ensemble.montecarlo import FamilyConfig, sample_profiles
from agriuav_jax.gains.synthesis import synthesize
from agriuav_jax.model.vehicle import PRESETS, load_vehicle, vehicle_from_dict, vehicle_to_dict

jax.config.update("jax_enable_x64", True)


def test_the_paper_vehicle_is_todays_model():
    v = load_vehicle("paper")
    assert v.params == ag.UAVParams()
    assert v.mass_range == (1.121, 3.0) and v.is_paper
    assert v.family_config() == FamilyConfig()
    assert v.paper_mass(2.5) == 2.5
    # a file that names the paper's values is the paper (whatever its name)
    same = vehicle_from_dict({"name": "mine", "airframe": {"m_hat": 1.121, "arm": 0.2}})
    assert same.digest() == v.digest() and same.is_paper and same.name == "mine"


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_presets_round_trip_through_their_dict(name):
    v = load_vehicle(name)
    assert vehicle_from_dict(vehicle_to_dict(v)) == v


def test_heavy_sprayer_numbers():
    v = load_vehicle("heavy-sprayer")
    p = v.params
    assert v.mass_range == (50.0, 90.0)
    # the 40 L tank empties at the pump's 24 L/min in 100 s
    payload = v.max_takeoff_mass - p.m_hat
    assert payload / v.spray.drain_rate == pytest.approx(100.0, abs=1.0)
    # thrust-to-weight 1.8 at the maximum take-off mass (docs/vehicles.md)
    t_max = 4 * p.b * p.omega_max**2
    assert t_max / (v.max_takeoff_mass * p.g) == pytest.approx(1.8, rel=0.01)
    # the paper's range maps onto the vehicle's, end points to end points
    assert v.paper_mass(1.121) == pytest.approx(50.0) and v.paper_mass(3.0) == pytest.approx(90.0)
    fc = v.family_config()
    assert fc.mass_range == (50.0, 90.0) and fc.spray_rate[1] == pytest.approx(0.4)
    profs, _ = sample_profiles("mixed", 64, 0, T=50.0, config=fc)
    m = np.asarray(profs.masses)
    assert m.min() >= 50.0 - 1e-9 and m.max() <= 90.0 + 1e-9


def test_heavy_sprayer_lmi_gains_hold_its_hover_through_a_scaled_large_step():
    v = load_vehicle("heavy-sprayer")
    gains, certs = synthesize(v.params)
    assert all(c.ok for c in certs.values())
    paper, _ = synthesize()
    # the attitude gains scale with the inertia (the same design in angular acceleration)
    ratio = np.asarray(gains.K_ts)[:, 0, 0] / np.asarray(paper.K_ts)[:, 0, 0]
    assert np.all(ratio > 100.0)
    large = ag.MassProfile(np.array([0.0, 5.0, 5.0, 20.0]), np.array([50.0, 50.0, 83.0, 83.0]))
    sol = ag.simulate(v.params, gains, large, ag.Hover(), config=ag.SimConfig(T=20.0))
    ez = np.asarray(sol.state[:, 2] - sol.ref[:, 2])
    assert not bool(sol.metrics.diverged)
    assert np.abs(ez).max() < 2.0 and abs(ez[-1]) < 0.05  # the integrator brings it back


def test_controller_seeds_are_the_papers_defaults_on_the_paper_airframe():
    from agriuav_jax.flight import CONTROLLERS

    lmi, _ = synthesize()
    for name, c in CONTROLLERS.items():
        default, scaled = c.seed(lmi), c.seed(lmi, ag.UAVParams())
        same = jax.tree.map(np.array_equal, default, scaled)
        assert all(jax.tree.leaves(same)), name
    v = load_vehicle("heavy-sprayer").params
    indi = CONTROLLERS["indi"].seed(lmi, v)
    np.testing.assert_allclose(np.asarray(indi.effectiveness) * [v.Ixx, v.Iyy, v.Izz], 1.0)
    lqr, lqr0 = CONTROLLERS["lqr"].seed(lmi, v), CONTROLLERS["lqr"].seed(lmi)
    # the same acceptable accelerations: thrust / m̂, torque / J
    ratio = np.sqrt(np.asarray(lqr0.r) / np.asarray(lqr.r))
    np.testing.assert_allclose(ratio, [v.m_hat / 1.121, v.Ixx / 0.03, v.Iyy / 0.03, v.Izz / 0.06])


@pytest.mark.parametrize("name", ["paper-adaptive", "se3", "lqr", "px4", "indi"])
def test_every_controllers_seed_holds_the_sprayers_hover_through_a_large_step(name):
    from agriuav_jax.flight import get_controller

    v = load_vehicle("heavy-sprayer")
    lmi, _ = synthesize(v.params)
    gains = get_controller(name).seed(lmi, v.params)
    large = ag.MassProfile(np.array([0.0, 2.0, 2.0, 12.0]), np.array([50.0, 50.0, 83.0, 83.0]))
    sol = ag.simulate(v.params, gains, large, ag.Hover(), config=ag.SimConfig(T=12.0))
    ez = np.asarray(sol.state[:, 2] - sol.ref[:, 2])
    assert not bool(sol.metrics.diverged), name
    # se3 (no integral) settles 0.3 m low; PX4's bumpless hover-thrust update leaves the
    # step to its velocity integral (MPC_Z_VEL_I_ACC 2 /s²): it sinks 1.0 m before it climbs
    assert np.abs(ez).max() < (1.0 if name != "px4" else 1.25), name
    assert float(np.max(np.abs(np.asarray(sol.state[:, :2])))) < 0.1, name


def test_paper_synthesis_is_unchanged_by_the_inertia_scaled_weight():
    from agriuav_jax.gains.synthesis import ATTITUDE_R, synthesize_attitude_gains

    k_default, _ = synthesize_attitude_gains()
    k_spec, _ = synthesize_attitude_gains(R=ATTITUDE_R)
    assert np.array_equal(k_default, k_spec)


@pytest.mark.parametrize(
    "text, message",
    [
        ('preset = "t40"', "preset must be one of"),
        ("[airframe]\nmass = 2.0", "unknown key airframe.mass"),
        ("[tyres]\nx = 1", "unknown key or section 'tyres'"),
        ("[airframe]\nIxx = -0.1", "airframe.Ixx must be > "),
        ('[airframe]\narm = "long"', "airframe.arm must be a number"),
        ("[airframe]\nmax_takeoff_mass = 1.0", "airframe.max_takeoff_mass (1 kg) must exceed"),
        ("[airframe]\nmax_takeoff_mass = 7.0", "cannot lift airframe.max_takeoff_mass"),
        ("[spray]\nflow_rate = 10.0", "[spray] needs spray.height"),
        ("[spray]\nflow_rate = 10.0\nheight = 2.0\nspeed = inf", "spray.speed must be"),
        ("[airframe", "is not valid TOML"),
        ("[limits]\nspeed = 0", "limits.speed must be > 0"),
        ("[limits]\nceiling = 1e5", "limits.ceiling must be > 0 and <= 10000"),
        (
            'preset = "heavy-sprayer"\n[limits]\nspeed = 5.0',
            "spray.speed 7 m/s is over limits.speed 5",
        ),
        (
            'preset = "heavy-sprayer"\n[limits]\nceiling = 2.0',
            "spray.height 2.5 m is over limits.ceiling",
        ),
    ],
)
def test_bad_vehicle_files_exit_2_naming_the_key(tmp_path, capsys, text, message):
    f = tmp_path / "v.toml"
    f.write_text(text)
    with pytest.raises(ValueError, match="v.toml"):
        load_vehicle(f)
    rc = main(["synthesize", "--vehicle", str(f), "--out", str(tmp_path / "g.json")])
    assert rc == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "g.json").exists()


def test_limits_are_the_envelope_not_the_airframe(tmp_path):
    """A ``[limits]`` table is read and written back, and does not change the digest that
    gains files record: the same airframe with another envelope flies the same gains."""
    paper, heavy = load_vehicle("paper"), load_vehicle("heavy-sprayer")
    assert (paper.limits.ceiling, paper.limits.speed) == (120.0, 12.0)  # the defaults
    assert heavy.limits.speed == 10.0  # a T40's operating speed
    f = tmp_path / "v.toml"
    f.write_text('preset = "heavy-sprayer"\nname = "mine"\n[limits]\nceiling = 30.0\n')
    v = load_vehicle(f)
    assert (v.limits.ceiling, v.limits.speed) == (30.0, 10.0)  # the rest from the preset
    assert v.digest() == heavy.digest()
    assert vehicle_from_dict(vehicle_to_dict(v)) == v


def test_the_spraying_heights_range_is_an_envelope_that_bounds_the_plan(tmp_path, capsys):
    """``[spray] height_min``/``height_max``: read and written back, out of the digest,
    the spraying height within them and the top under the ceiling (exit 2 naming the key
    otherwise); ``agriuav plan``'s height bounds are the range, and a ``--height`` outside
    it is refused naming the flag before anything is made."""
    from agriuav_jax.cli.plan import _height_range

    heavy = load_vehicle("heavy-sprayer")
    f = tmp_path / "v.toml"
    f.write_text('preset = "heavy-sprayer"\nname = "ranged"\n'
                 "[spray]\nheight_min = 1.8\nheight_max = 3.5\n")  # fmt: skip
    v = load_vehicle(f)
    assert (v.spray.height_min, v.spray.height_max) == (1.8, 3.5)
    assert v.digest() == heavy.digest() and vehicle_from_dict(vehicle_to_dict(v)) == v
    assert _height_range(v, 2.5) == (1.8, 3.5)
    assert _height_range(heavy, 2.5) == (1.5, 4.0)  # no range: 1 m below, 1.5 m above
    for text, key in (("height_min = 2.6", "spray.height_min"),
                      ("height_max = 2.4", "spray.height_max"),
                      ("height_max = 200.0", "spray.height_max")):  # fmt: skip
        bad = tmp_path / "bad.toml"
        bad.write_text(f'preset = "heavy-sprayer"\nname = "bad"\n[spray]\n{text}\n')
        with pytest.raises(ValueError, match=re.escape(key)):
            load_vehicle(bad)
    out = tmp_path / "plan"
    rc = main(["plan", "--vehicle", str(f), "--field", "30x20", "--height", "3.8", "--out",
               str(out)])  # fmt: skip
    assert rc == 2 and not out.exists()
    assert "--height 3.8 m is outside vehicle ranged's spraying heights" in capsys.readouterr().err


def test_gains_record_their_vehicle_and_another_vehicle_refuses_them(tmp_path, capsys):
    f = tmp_path / "light.toml"
    f.write_text('name = "light"\n[airframe]\nm_hat = 1.0\nmax_takeoff_mass = 2.5\n')
    out = tmp_path / "g.json"
    assert main(["synthesize", "--vehicle", str(f), "--out", str(out)]) == 0
    rec = json.loads(out.read_text())["vehicle"]
    assert rec == load_vehicle(f).record() and rec["name"] == "light"
    prof = tmp_path / "m.json"
    prof.write_text(json.dumps({"times": [0.0, 1.0], "masses": [1.0, 1.0]}))
    common = ["simulate", "--mass-file", str(prof), "--gains", str(out), "--T", "0.5"]
    common += ["--trajectory", "hover"]
    capsys.readouterr()
    assert main([*common, "--out", str(tmp_path / "a")]) == 2  # default vehicle: the paper
    err = capsys.readouterr().err
    assert "made for vehicle 'light'" in err and "--vehicle 'paper'" in err
    assert not (tmp_path / "a").exists()
    assert main([*common, "--vehicle", str(f), "--out", str(tmp_path / "b")]) == 0
    assert main([*common, "--any-vehicle", "--out", str(tmp_path / "c")]) == 0
    # a file without a vehicle field is the paper's: refused on another airframe
    paper = tmp_path / "paper.json"
    assert main(["synthesize", "--out", str(paper)]) == 0
    assert "vehicle" not in json.loads(paper.read_text())
    assert main(["certify", "--gains", str(paper), "--vehicle", str(f), "--out", "x"]) == 2


def test_montecarlo_and_reproduce_fly_the_vehicle_over_its_range(tmp_path):
    mc_out = tmp_path / "mc"
    args = ["montecarlo", "--vehicle", "heavy-sprayer", "--n", "4", "--T", "1", "--chunk", "4"]
    assert main([*args, "--trajectory", "hover", "--out", str(mc_out)]) == 0
    summary = json.loads((mc_out / "summary.json").read_text())
    assert summary["mass_range_kg"] == [50.0, 90.0]
    assert summary["vehicle"] == load_vehicle("heavy-sprayer").record()
    assert summary["diverged"]["count"] == 0
    rp = tmp_path / "rp"
    assert main(["reproduce", "--vehicle", "heavy-sprayer", "--T", "11", "--out", str(rp)]) == 0
    metrics = json.loads((rp / "metrics.json").read_text())
    assert metrics["vehicle"]["name"] == "heavy-sprayer"
    traj = np.load(rp / "large-step" / "trajectory.npz")
    # the paper's 1.121 -> 2.5 kg step mapped onto [50, 90] kg
    assert traj["mass"][0] == pytest.approx(50.0)
    assert traj["mass"][-1] == pytest.approx(50.0 + (2.5 - 1.121) * 40.0 / (3.0 - 1.121))
    assert json.loads((rp / "gains.json").read_text())["vehicle"]["name"] == "heavy-sprayer"


def test_simulate_a_sloshing_vehicle_file_writes_the_slosh(tmp_path):
    f = tmp_path / "wet.toml"
    f.write_text('preset = "heavy-sprayer"\n[tank]\nslosh = true\nbaffled = true\n')
    g = tmp_path / "g.json"
    assert main(["synthesize", "--vehicle", str(f), "--out", str(g)]) == 0
    prof = tmp_path / "m.json"
    prof.write_text(json.dumps({"times": [0.0, 1.0, 1.0, 2.0], "masses": [90.0, 90.0, 60.0, 60.0]}))
    out = tmp_path / "sim"
    args = ["simulate", "--vehicle", str(f), "--gains", str(g), "--mass-file", str(prof)]
    assert main([*args, "--T", "2", "--out", str(out)]) == 0
    traj = np.load(out / "trajectory.npz")
    assert traj["payload"].shape == (traj["t"].shape[0], 4)
    assert np.abs(traj["payload"][:, :2]).max() > 0  # the helix's start moves the liquid
    assert json.loads((out / "metrics.json").read_text())["vehicle"] == load_vehicle(f).record()


def test_falsify_searches_the_vehicles_payload_box(tmp_path):
    out = tmp_path / "f"
    args = ["falsify", "--vehicle", "heavy-sprayer", "--family", "drop", "--objective", "z_rmse"]
    args += ["--budget", "4", "--starts", "2", "--T", "2", "--trajectory", "hover"]
    assert main([*args, "--out", str(out)]) == 0
    worst = json.loads((out / "worst" / "00.json").read_text())
    assert min(worst["masses"]) == pytest.approx(50.0) and max(worst["masses"]) <= 90.0
    assert max(worst["masses"]) > 50.0 + 4.0  # a drop of at least the smallest payload


def test_tune_flies_the_vehicle_and_records_it(tmp_path, capsys):
    from agriuav_jax.tuning.constraints import Constraints

    v = load_vehicle("heavy-sprayer")
    recipe = tmp_path / "r.toml"
    recipe.write_text(
        '[sim]\nT = 1.0\ntrajectory = "hover"\n[train]\nbatch = 2\nsteps = 1\n'
        "[heldout]\nn = 2\neval_every = 1\n[evaluate]\nn = 2\nT = 1.0\n"
    )
    seed = tmp_path / "seed.json"
    assert main(["synthesize", "--vehicle", "heavy-sprayer", "--out", str(seed)]) == 0
    out = tmp_path / "t"
    argv = ["tune", "--config", str(recipe), "--gains", str(seed), "--out", str(out)]
    capsys.readouterr()
    assert main(argv) == 2  # a sprayer's seed on the paper's airframe
    assert "made for vehicle 'heavy-sprayer'" in capsys.readouterr().err
    assert main([*argv, "--vehicle", "heavy-sprayer"]) == 0
    g = json.loads((out / "gains.json").read_text())
    assert g["vehicle"] == v.record()
    report = json.loads((out / "report.json").read_text())
    assert report["vehicle"] == v.record()
    assert report["heldout_tuned_gains"]["diverged_rate"] == 0.0
    # the paper's scenarios flown on the vehicle's range: it hovers near the reference
    final = report["paper_scenarios"]["constant"]["tuned"]
    assert final["rmse"]["xyz"] < 0.1 and not final["diverged"]
    # the constraint grid defaults to the vehicle's range; a paper range is refused
    from agriuav_jax.tuning.recipe import load_recipe

    rec = load_recipe(recipe, m_hat=v.params.m_hat)
    rec["constraints"]["min_decay_rate"] = 0.1
    c = Constraints.from_recipe(rec, params=v.params, mass_range=v.mass_range)
    assert c.mass_range == (50.0, 90.0) and c.params == v.params
    recipe.write_text(
        recipe.read_text() + "[constraints]\nmin_decay_rate = 0.1\nmass_range = [1.0, 3.0]\n"
    )
    capsys.readouterr()
    assert main([*argv, "--vehicle", "heavy-sprayer", "--force"]) == 2
    assert "constraints.mass_range [1.0, 3.0]" in capsys.readouterr().err


def test_export_params_uses_the_vehicles_normalisation(tmp_path, capsys):
    from agriuav_jax.flight.px4 import resolved
    from agriuav_jax.gains.autopilot import read_px4_params

    v = load_vehicle("heavy-sprayer")
    gains = tmp_path / "px4.json"
    argv = ["synthesize", "--controller", "px4", "--vehicle", "heavy-sprayer"]
    assert main([*argv, "--out", str(gains)]) == 0
    out = tmp_path / "p.params"
    capsys.readouterr()
    assert main(["export-params", "--gains", str(gains), "--out", str(out)]) == 2
    assert "made for vehicle 'heavy-sprayer'" in capsys.readouterr().err
    assert not out.exists()
    cmd = ["export-params", "--gains", str(gains), "--vehicle", "heavy-sprayer", "--out", str(out)]
    assert main(cmd) == 0
    hover = resolved(read_px4_params(out), v.params)["MPC_THR_HOVER"]
    p = v.params
    assert hover == pytest.approx(p.m_hat * p.g / (4 * p.b * p.omega_max**2), rel=1e-6)


def test_a_sloshing_tank_and_a_slung_load_on_one_vehicle():
    import jax.numpy as jnp

    from agriuav_jax.analysis.linearize import _names
    from agriuav_jax.model.payload import Parts, Slung, Tank

    raw = {"preset": "heavy-sprayer", "tank": {"slosh": True}, "slung": {"length": 3.0}}
    with pytest.raises(ValueError, match="slung.fraction must be < 1"):
        vehicle_from_dict(raw)
    raw["slung"]["fraction"] = 0.25
    v = vehicle_from_dict(raw)
    parts = v.params.payload
    assert isinstance(parts, Parts)
    assert isinstance(parts.parts[0], Slung) and isinstance(parts.parts[1], Tank)
    assert vehicle_from_dict(vehicle_to_dict(v)) == v
    gains, _ = synthesize(v.params)
    prof = ag.MassProfile(np.array([0.0, 100.0]), np.array([90.0, 50.0]))
    sol = ag.simulate(v.params, gains, prof, ag.Hover(z=2.5), config=ag.SimConfig(T=1.0))
    assert not bool(sol.metrics.diverged)
    assert sol.payload.shape == (sol.t.shape[0], 8)
    names = _names({"payload": jnp.zeros(8)})
    assert names[0] == "payload[0].xi_x" and names[-1] == "payload[1].xi_dot_y"


_ROOT = Path(__file__).parents[1]
_SPRAYER_SETS = sorted((_ROOT / "tuning" / "results").glob("*_sprayer"))


@pytest.mark.parametrize("res", _SPRAYER_SETS, ids=lambda p: p.name)
def test_the_checked_in_sprayer_tunings_are_the_sloshing_sprayers_and_certified(res):
    """Each ``tuning/results/NAME_sprayer`` (issue 29 §4) was tuned on the sprayer with its
    bare-walled tank sloshing (tuning/vehicles/heavy-sprayer-slosh.toml), is a valid file of
    its controller, certified over the vehicle's [50, 90] kg with the slosh modes damped at
    least half their own, and tracks the held-out field histories no worse than its seed."""
    from agriuav_jax.analysis import margins
    from agriuav_jax.gains.files import gains_vehicle, load_gains
    from agriuav_jax.tuning.recipe import load_recipe

    v = load_vehicle(_ROOT / "tuning" / "vehicles" / "heavy-sprayer-slosh.toml")
    assert v.params.payload is not None  # the tank sloshes
    assert gains_vehicle(res / "gains.json") == v.record()
    load_gains(res / "gains.json")  # a valid file of its controller
    cert = json.loads((res / "gains.json").read_text())["closed_loop_certificate"]
    assert cert["certified"] and cert["masses"][0] == 50.0 and cert["masses"][-1] == 90.0
    # made with the lightly damped modes' resonances in the margins, not on the grid alone
    assert cert["requirements"]["gain_margin_db"].get("frequencies") == margins.FREQUENCIES
    damping = cert["requirements"]["payload_damping"]
    assert damping["pass"] and damping["stable"] and damping["value"] >= 0.5
    report = json.loads((res / "report.json").read_text())
    held = report["heldout_tuned_gains"]
    assert held["rmse_z_mean"] <= report["heldout_seed_gains"]["rmse_z_mean"]
    assert held["diverged_rate"] == 0.0
    # sprayer_slosh.toml, or its px4 sibling (HTE_HT_NOISE tuned, the constraints on 9 masses)
    name = Path(report["recipe"]).name
    assert name in ("sprayer_slosh.toml", "sprayer_slosh_px4.toml")
    recipe = load_recipe(_ROOT / "tuning" / name)
    assert recipe["constraints"]["mass_range"] == []  # the vehicle's own [50, 90] kg
    assert recipe["constraints"]["min_payload_damping"] == 0.5


def test_there_is_a_sloshing_sprayer_tuning_for_the_sprayers_default_controller():
    assert any(p.name == "paper-adaptive_sprayer" for p in _SPRAYER_SETS)
