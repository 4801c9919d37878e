"""The defects a hostile-but-realistic probe found in the files users hand in (issue 31 §1):
each is refused naming its field (exit 2 through the CLI, nothing written), or accepted
when it is valid. No rollout is compiled here: these are the loaders."""

import dataclasses
import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest

from agriuav_jax.cli import main
from agriuav_jax.field.conditions import conditions_from_dict, load_conditions
from agriuav_jax.flight.estimators import estimator_from_dict
from agriuav_jax.flight.px4 import Px4Gains
from agriuav_jax.gains.autopilot import read_px4_params, write_px4_params
from agriuav_jax.gains.files import gains_to_dict, gains_vehicle, load_gains, save_gains
from agriuav_jax.io import as_number, claim_output, release_outputs, user_file
from agriuav_jax.model.mass import load_mass_profile
from agriuav_jax.model.vehicle import load_vehicle, vehicle_from_dict, vehicle_to_dict

HUGE = 10**400  # an integer no float can hold


@pytest.mark.parametrize("preset", [["paper"], {"a": 1}, 3])
def test_a_preset_that_is_not_a_name_is_refused_by_name(preset):
    with pytest.raises(ValueError, match="vehicle: preset must be one of"):
        vehicle_from_dict({"preset": preset})
    with pytest.raises(ValueError, match="conditions: preset must be one of"):
        conditions_from_dict({"preset": preset})


def test_a_list_preset_in_a_vehicle_file_exits_2(tmp_path, capsys):
    f = tmp_path / "v.toml"
    f.write_text('preset = ["paper"]\n')
    out = tmp_path / "g.json"
    assert main(["synthesize", "--vehicle", str(f), "--out", str(out)]) == 2
    assert "preset must be one of" in capsys.readouterr().err
    assert not out.exists()


def _files_holding(root, bad) -> dict:
    """A px4 gains file, a mass file and a paper gains file, each with ``bad`` where one
    number belongs (``MPC_XY_P``, the second mass, ``K_pid[2][0]``)."""
    files = {
        "px4": {**gains_to_dict(Px4Gains()), "MPC_XY_P": bad},
        "mass": {"times": [0, 1], "masses": [1.2, bad]},
        "paper": {"K_pid": [[1.0] * 9] * 2 + [[bad] * 9], "K_ts": [[[0] * 9] * 3] * 8},
    }
    for name, data in files.items():
        (root / f"{name}.json").write_text(json.dumps(data))
    return {name: root / f"{name}.json" for name in files}


def test_integers_too_large_for_a_float_name_their_field(tmp_path):
    with pytest.raises(ValueError, match=r"airframe\.m_hat must be a number within a float"):
        vehicle_from_dict({"airframe": {"m_hat": HUGE}})
    with pytest.raises(ValueError, match=r"motor\.time_constant must be a number within"):
        conditions_from_dict({"motor": {"time_constant": HUGE}})
    f = _files_holding(tmp_path, HUGE)
    with pytest.raises(ValueError, match="MPC_XY_P must be a number within a float"):
        load_gains(f["px4"])
    with pytest.raises(ValueError, match=r"'masses'\[1\] must be a number within a float"):
        load_mass_profile(f["mass"])
    with pytest.raises(ValueError, match=r"field 'K_pid'\[2\]\[0\] must be a number within"):
        load_gains(f["paper"])


@pytest.mark.parametrize("bad", ["1.2", True, None, [1.2]])
def test_numbers_are_numbers_not_strings_or_booleans(tmp_path, bad):
    f = _files_holding(tmp_path, bad)
    with pytest.raises(ValueError, match="MPC_XY_P must be a number"):
        load_gains(f["px4"])
    with pytest.raises(ValueError, match=r"'masses'\[1\] must be a number"):
        load_mass_profile(f["mass"])
    with pytest.raises(ValueError, match="field 'K_pid'"):  # a list there: its shape
        load_gains(f["paper"])


def test_as_number_takes_ints_and_floats_only():
    assert as_number(3, "x") == 3.0 and as_number(2.5, "x") == 2.5
    assert as_number(np.float32(0.5), "x") == 0.5 and as_number(np.int64(7), "x") == 7.0
    for bad, msg in [("1", "must be a number"), (False, "must be a number")]:
        with pytest.raises(ValueError, match=f"x {msg}"):
            as_number(bad, "x")
    with pytest.raises(ValueError, match="x must be finite"):
        as_number(float("inf"), "x")


def test_export_params_refuses_an_existing_file_without_force(tmp_path, capsys):
    gains = tmp_path / "px4.json"
    save_gains(gains, Px4Gains())
    out = tmp_path / "F.params"
    out.write_text("precious\n")
    assert main(["export-params", "--gains", str(gains), "--out", str(out)]) == 2
    assert "exists (use --force" in capsys.readouterr().err
    assert out.read_text() == "precious\n"
    assert main(["export-params", "--gains", str(gains), "--out", str(out), "--force"]) == 0
    back = read_px4_params(out)  # with the hover thrust resolved for the airframe
    assert back == dataclasses.replace(load_gains(gains), MPC_THR_HOVER=back.MPC_THR_HOVER)


def test_synthesize_refuses_an_existing_file_without_force(tmp_path, capsys):
    out = tmp_path / "gains.json"
    out.write_text("{}")
    assert main(["synthesize", "--out", str(out)]) == 2
    assert "exists (use --force" in capsys.readouterr().err
    assert out.read_text() == "{}"


def test_certify_refuses_masses_the_vehicle_cannot_have(tmp_path, capsys):
    out = tmp_path / "cert"
    argv = ["certify", "--vehicle", "heavy-sprayer", "--mass-range", "1", "3"]
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "--mass-range 1 3 [kg] must lie in vehicle 'heavy-sprayer'" in err
    assert not out.exists()


def test_a_gains_record_of_a_preset_must_carry_that_presets_digest(tmp_path):
    g = tmp_path / "g.json"
    paper = load_vehicle("paper").record()
    d = gains_to_dict(Px4Gains())
    g.write_text(
        json.dumps({**d, "vehicle": {"name": "heavy-sprayer", **{"digest": paper["digest"]}}})
    )
    with pytest.raises(ValueError, match="names preset 'heavy-sprayer' but its digest"):
        gains_vehicle(g)
    g.write_text(json.dumps({**d, "vehicle": load_vehicle("heavy-sprayer").record()}))
    assert gains_vehicle(g)["name"] == "heavy-sprayer"


def test_a_changed_airframe_cannot_take_a_presets_name():
    with pytest.raises(ValueError, match="name 'paper' is a preset's"):
        vehicle_from_dict({"name": "paper", "airframe": {"m_hat": 1.3}})
    same = vehicle_from_dict({"name": "paper", "airframe": {"m_hat": 1.121}})
    assert same.digest() == load_vehicle("paper").digest()


def test_a_users_tank_shape_replaces_the_presets():
    cylinder = {"shape": "cylinder", "radius": 0.2, "height": 0.4}
    v = vehicle_from_dict({"preset": "heavy-sprayer", "tank": cylinder})
    assert v.tank.shape == "cylinder" and v.tank.radius == 0.2 and v.tank.height == 0.4
    box = load_vehicle("heavy-sprayer").tank
    same = vehicle_from_dict({"preset": "heavy-sprayer", "tank": {"width": 0.3}}).tank
    assert same.shape == "box" and same.length == box.length and same.width == 0.3
    with pytest.raises(ValueError, match="a cylinder tank needs tank.radius"):
        vehicle_from_dict({"preset": "heavy-sprayer", "tank": {"shape": "cylinder"}})


def test_a_tank_has_a_height_and_holds_the_largest_payload():
    # 10 kg of liquid in a 2 × 2 cm box was simulated as a 25 m column
    tiny = {"shape": "box", "length": 0.02, "width": 0.02, "height": 0.3}
    raw = {"airframe": {"max_takeoff_mass": 11.121, "b": 1e-4}, "tank": tiny}
    with pytest.raises(ValueError, match=r"tank.height >= 25 m"):
        vehicle_from_dict(raw)
    with pytest.raises(ValueError, match="a box tank needs tank.height"):
        vehicle_from_dict({"tank": {"shape": "box", "length": 0.2, "width": 0.2}})
    # the preset's 0.45 × 0.35 × 0.30 m box holds its 40 L, and no payload history may
    # overfill it: the overload masses stop at a full tank
    sprayer = load_vehicle("heavy-sprayer")
    assert sprayer.tank.capacity == pytest.approx(1000 * 0.45 * 0.35 * 0.30)
    assert sprayer.profile_range[1] == pytest.approx(50.0 + sprayer.tank.capacity)
    with pytest.raises(ValueError, match="--mass-range"):
        sprayer.check_masses(60.0, 100.0, "--mass-range 60 100", "default")
    # a slung load carries its part: the tank holds the rest
    slung = vehicle_from_dict(
        {"preset": "heavy-sprayer", "slung": {"length": 2.0, "fraction": 0.5}}
    )
    assert slung.largest_payload == pytest.approx(2 * sprayer.tank.capacity)
    assert vehicle_from_dict(vehicle_to_dict(sprayer)).digest() == sprayer.digest()


def test_a_params_file_with_a_byte_order_mark_is_read(tmp_path):
    f = tmp_path / "p.params"
    write_px4_params(f, Px4Gains())
    bom = tmp_path / "bom.params"
    bom.write_bytes(b"\xef\xbb\xbf" + f.read_bytes())
    assert read_px4_params(bom) == read_px4_params(f)
    toml = tmp_path / "c.toml"
    toml.write_bytes(b"\xef\xbb\xbf" + b"[motor]\ntime_constant = 0.02\n")
    assert load_conditions(toml).motor.time_constant == 0.02


@pytest.mark.parametrize("ids", ["0\t1", "1\t256", "x\t1", "1\t-1"])
def test_params_vehicle_and_component_ids_are_mavlinks(tmp_path, ids):
    f = tmp_path / "p.params"
    write_px4_params(f, Px4Gains())
    text = f.read_text().replace("\n1\t1\t", f"\n{ids}\t", 1)
    f.write_text(text)
    with pytest.raises(ValueError, match="id must be an integer 1-255"):
        read_px4_params(f)


@pytest.mark.parametrize("key", ["Ixx", "Iyy", "Izz"])
def test_a_degenerate_inertia_is_refused_by_name_before_synthesis(tmp_path, capsys, key):
    with pytest.raises(ValueError, match=f"airframe.{key} must be > 1e-06"):
        vehicle_from_dict({"airframe": {key: 1e-200}})
    f = tmp_path / "v.toml"
    f.write_text(f"[airframe]\n{key} = 1e-200\n")
    assert main(["synthesize", "--vehicle", str(f), "--out", str(tmp_path / "g.json")]) == 2
    assert f"airframe.{key}" in capsys.readouterr().err


def test_the_estimator_kind_error_lists_only_the_kinds_a_file_may_have():
    with pytest.raises(ValueError) as exc:
        estimator_from_dict({"kind": "nope"}, "gains")
    assert "kalman" in str(exc.value) and "oracle" not in str(exc.value)
    with pytest.raises(ValueError, match="the oracle, the true mass, is for benchmarks"):
        estimator_from_dict({"kind": "oracle"}, "gains")


def test_a_loaders_unforeseen_type_error_becomes_an_input_error_naming_the_file():
    @user_file("widget file")
    def load(path):
        return {}["x"] if path == "key" else sum([1, "a"])

    with pytest.raises(ValueError, match=r"widget file w.json: cannot be read \(TypeError"):
        load("w.json")
    with pytest.raises(KeyError):  # not the user's input: the bug keeps its traceback
        load("key")


def test_a_second_writer_of_one_output_is_refused_naming_the_lock(tmp_path, capsys):
    """Two writers, one --out (issue 31 §3): while this process holds the output, a second
    process's command exits 2 naming the lock and writes nothing; the lock is removed when
    the command ends, and a stale one (its process gone) is taken over."""
    out = tmp_path / "sim"
    lock = tmp_path / ".sim.lock"
    claim_output(out)
    try:
        assert lock.exists()
        argv = ["simulate", "--scenario", "constant", "--T", "0.01", "--out", str(out)]
        cmd = [sys.executable, "-m", "agriuav_jax.cli", *argv]
        second = subprocess.run(cmd, capture_output=True, text=True, env=_cli_env())
        assert second.returncode == 2, second.stderr[-2000:]
        assert f"lock {lock}" in second.stderr and "is being written by process" in second.stderr
        assert not out.exists() and lock.exists()
    finally:
        release_outputs()
    assert not lock.exists()
    gone = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        text=True,
        capture_output=True,
        check=True,
    )
    lock.write_text(f"{gone.stdout.strip()} {socket.gethostname()}\n")
    capsys.readouterr()
    assert main(argv) == 0  # the stale lock is taken over, and removed at the end
    assert (out / "metrics.json").exists() and not lock.exists()
    err = capsys.readouterr().err  # said in one line of its own
    line = f"taking over the stale lock {lock}: process {gone.stdout.strip()} on "
    assert sum(x.startswith(line) and x.endswith(" is gone") for x in err.splitlines()) == 1


def _cli_env() -> dict:
    """The environment of a CLI subprocess: this one's, with conftest's XLA flags."""
    return {**os.environ, "XLA_FLAGS": os.environ.get("AGRIUAV_TEST_XLA_FLAGS", "")}
