"""Every input sized before the work starts (issue 51): files that are not regular files or
are too big, duplicate JSON keys, a job's grid, rows and flight estimated and refused
before anything is planned or compiled, heights under the ground, degenerate plans, and a
result never NaN with exit 0."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from agriuav_jax.io import MAX_INPUT_BYTES, read_json
from agriuav_jax.mission import read_plan
from agriuav_jax.mission.boundary import read_field


def _plan(**mission) -> dict:
    base = {"plannedHomePosition": [47.0, 8.0, 500.0], "hoverSpeed": 5.0, "items": [
        {"type": "SimpleItem", "command": 22, "frame": 3, "params": [0, 0, 0, None, None, None, 5]},
        {"type": "SimpleItem", "command": 16, "frame": 3,
         "params": [0, 0, 0, None, 47.0001, 8.0, 5]},
    ]}  # fmt: skip
    return {"fileType": "Plan", "mission": {**base, **mission}}


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_a_device_is_refused_before_it_is_read(tmp_path, device):
    link = tmp_path / "field.plan"
    os.symlink(device, link)
    with pytest.raises(ValueError, match=r"plan file .*field.plan is not a regular file"):
        read_plan(link)
    with pytest.raises(ValueError, match=r"field file .*f.geojson is not a regular file"):
        os.symlink(device, tmp_path / "f.geojson")
        read_field(tmp_path / "f.geojson")


def test_a_file_over_the_limit_is_refused_saying_the_limit(tmp_path):
    big = tmp_path / "big.plan"
    with open(big, "wb") as f:  # sparse: nothing is written to the disk
        f.truncate(MAX_INPUT_BYTES + 1)
    with pytest.raises(ValueError, match=r"is 64.0 MiB, over the 64 MiB an input file may be"):
        read_plan(big)


def test_a_duplicate_json_key_is_refused_naming_it(tmp_path):
    path = tmp_path / "twice.plan"
    text = json.dumps(_plan()).replace('"hoverSpeed": 5.0', '"hoverSpeed": 5.0, "hoverSpeed": 50')
    path.write_text(text)
    with pytest.raises(ValueError, match=r"the key 'hoverSpeed' appears twice in one object"):
        read_plan(path)
    gains = tmp_path / "g.json"
    gains.write_text('{"controller": "paper", "controller": "px4"}')
    with pytest.raises(ValueError, match=r"gains file .*g.json: the key 'controller' appears"):
        read_json(gains, "gains file")


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--field", "200x100", "--cell", "1e-4"],
         r"--cell 0.0001 m on a .* field with its margins asks for a 2,412,502 × 1,412,502 grid "
         r"\(3.4e\+12 cells, 12.4 TiB a map\); the limit is 5e\+07 cells \(--max-cells\)"),
        (["--field", "200x100", "--spacing", "1e-9"],
         r"--spacing 1e-09 m is under 1/100 of the pattern's effective swath \(9.27 m at 2.5 m\)"),
        (["--field", "200x100", "--spacing", "0.1", "--max-waypoints", "1000"],
         r"--spacing 0.1 m asks for 2,000 rows and 4,000 waypoints; the limit is 1,000 "
         r"waypoints \(--max-waypoints\)"),
        (["--field", "99999x99999"], r"the field reaches 141.4 km from home, over the 50 km"),
        (["--field", "30000x30000"], r"asks for a 30,044 × 30,044 grid .* \(--max-cells\)"),
        (["--field", "200x100", "--max-steps", "1000"],
         r"the route asks for .* h of flight \(.* steps\); the limit is 1e\+03 steps "
         r"\(--max-steps\)"),
        (["--field", "200x100", "--max-memory", "0.001"],
         r"the limit is 0.001 GiB \(--max-memory\)"),
        (["--field", "0.1x0.1", "--headland", "0"], r"--cell 1 m: the field less its headland "
         r"\(0.01 m²\) covers under 16 cells"),
        (["--field", "200x100", "--cell", "1e6"], r"covers under 16 cells of the dose grid"),
        (["--field", "200x100", "--angle", "nan"], r"--angle must be finite"),
        (["--field", "200x100", "--height", "200"],
         r"--height 200 m is over vehicle heavy-sprayer's ceiling limits.ceiling 120 m"),
        (["--field", "200x100", "--angle", "1e300"], r"--angle must lie in \[-3600, 3600\] deg"),
        (["--field", "200x100", "--out", ""], r"--out must name a file or directory, got ''"),
        (["--field", "200x100", "--spacing", "1e9"],
         r"--spacing 1e\+09 m is over 10 times the pattern's effective swath \(9.27 m at 2.5 m\)"),
        (["--field", "200x100", "--home", "47,8", "--refill", "1e308"],
         r"--refill must be a time in \(0, 86400\] s"),
    ],
)  # fmt: skip
def test_a_job_too_big_or_degenerate_is_refused_before_any_work(tmp_path, capsys, flags, message):
    """Refused before gains, planning or compilation (each in well under a second), on a
    line of its own, naming the flag, with nothing written."""
    import re
    import time

    from agriuav_jax.cli import main

    out = tmp_path / "out"
    argv = ["spray", "--vehicle", "heavy-sprayer", *flags]
    if "--out" not in flags:
        argv += ["--out", str(out)]
    t0 = time.perf_counter()
    with pytest.raises(SystemExit) if "--out" in flags else _no_exit():
        assert main(argv) == 2
    assert time.perf_counter() - t0 < 5.0
    err = capsys.readouterr().err
    line = next(x for x in err.splitlines() if "error:" in x)
    assert line.startswith("agriuav spray: error: ") and re.search(message, line), err
    assert not out.exists()


class _no_exit:  # noqa: N801 - a context that expects no exception
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_a_long_monte_carlo_says_its_time_and_needs_yes(tmp_path, capsys):
    from agriuav_jax.cli import main

    out = tmp_path / "mc"
    argv = ["spray", "--field", "200x100", "--vehicle", "heavy-sprayer", "--conditions", "field",
            "--n", "100000", "--max-steps", "1e12", "--max-memory", "1e6",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "--n 100000: 100000 sorties of about " in err and " min on this machine's CPU" in err
    assert "is estimated to take" in err and "give --yes to start it" in err
    assert not out.exists()


def test_heights_under_the_ground_or_beyond_the_ceiling_and_wild_speeds_are_refused(tmp_path):
    from agriuav_jax.mission import plan_from_dict

    def with_item(params: list, command: int = 16) -> dict:
        plan = _plan()
        plan["mission"]["items"].append(
            {"type": "SimpleItem", "command": command, "frame": 3, "params": params}
        )
        return plan

    cases = [
        (with_item([0, 0, 0, None, 47.0002, 8.0, -2.5]),
         r"items\[2\].params\[6\] \(altitude\) puts the vehicle 2.5 m under the ground at home"),
        (with_item([0, 0, 0, None, 47.0002, 8.0, 1e5]),
         r"items\[2\].params\[6\] \(altitude\) is 1e\+05 m above home, over the 1200 m"),
        (with_item([1, 1e6, -1, 0, 0, 0, 0], command=178),
         r"items\[2\].params\[1\] \(speed\) must be in \(0, 24\] m/s"),
        (_plan(hoverSpeed=100.0), r"mission.hoverSpeed must be in \(0, 24\] m/s, got 100.0"),
    ]  # fmt: skip
    for data, message in cases:
        with pytest.raises(ValueError, match=message):
            plan_from_dict(data)


def test_a_plan_whose_sprayed_legs_have_no_length_is_refused(tmp_path):
    from agriuav_jax.mission.spraying import mission_of_plan

    plan = _plan()
    items = plan["mission"]["items"]
    items[1]["params"][4] = 47.0  # over home, where the take-off climbed
    items.insert(
        1, {"type": "SimpleItem", "command": 216, "frame": 2, "params": [1, 0, 0, 0, 0, 0, 0]}
    )
    items.append({"type": "SimpleItem", "command": 16, "frame": 3,
                  "params": [0, 0, 0, None, 47.0, 8.0, 5]})  # fmt: skip
    path = tmp_path / "point.plan"
    path.write_text(json.dumps(plan))
    with pytest.raises(ValueError, match=r"the plan's sprayed legs have no length"):
        mission_of_plan(path)


def test_a_field_far_from_its_home_is_refused(tmp_path, capsys):
    """A boundary 10 000 km from the --home given (a wrong home, not a flight)."""
    from agriuav_jax.cli import main

    path = tmp_path / "f.geojson"
    ring = [[8.0, 47.0], [8.002, 47.0], [8.002, 47.001], [8.0, 47.001], [8.0, 47.0]]
    path.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": {"type": "Polygon",
                                                           "coordinates": [ring]}}]}))  # fmt: skip
    out = tmp_path / "out"
    argv = ["spray", "--field-file", str(path), "--home=-30,150", "--out", str(out)]
    assert main([*argv, "--vehicle", "heavy-sprayer"]) == 2
    err = capsys.readouterr().err
    assert "from home, over the 50 km a sprayer flies out: is the home (--home) the field's?" in err
    assert not out.exists()


def test_simulate_plan_refuses_a_path_over_its_steps_before_compiling(tmp_path, capsys):
    from agriuav_jax.cli import main

    path = tmp_path / "p.plan"
    path.write_text(json.dumps(_plan()))
    out = tmp_path / "out"
    assert main(["simulate", "--plan", str(path), "--max-steps", "100", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "the plan's path asks for" in err and "the limit is 1e+02 steps (--max-steps)" in err
    assert not out.exists()


def test_a_pump_that_cannot_keep_up_is_said(tmp_path, capsys):
    from agriuav_jax.cli import main

    out = tmp_path / "out"
    argv = ["spray", "--field", "30x30", "--headland", "2", "--vehicle", "heavy-sprayer",
            "--rate", "500", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "warning: the pump's 24 L/min cannot deliver --rate 500 L/ha" in err
    m = json.loads((out / "metrics.json").read_text())
    assert m["capped_share"] > 0.9 and m["under"] > 0.9


def test_any_spray_options_are_sized_or_refused_within_a_second():
    """Hypothesis over the options that set a job's size (the field, spacing, headland,
    angle, cell, rate, refill, height, speed): the gate before the work either sizes the
    job within the limits or refuses it with a ``ValueError``, never another exception, and
    in well under a second."""
    import time

    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from agriuav_jax.field.conditions import IDEAL
    from agriuav_jax.mission import rectangle_field
    from agriuav_jax.mission.budget import Budget, sized
    from agriuav_jax.mission.settings import FieldMission
    from agriuav_jax.mission.spraying import pattern_of
    from agriuav_jax.model.vehicle import load_vehicle

    vehicle = load_vehicle("heavy-sprayer")
    pattern = pattern_of(vehicle)
    wild = st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.sampled_from([0.0, -1.0, 1e-300, 1e-9, 1e-4, 0.1, 1.0, 9.0, 200.0, 1e5, 1e9, 1e300]),
    )

    @settings(max_examples=150, derandomize=True, database=None, deadline=None,
              suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
    @given(w=wild, length=wild, spacing=wild, headland=wild, angle=wild, cell=wild, rate=wild,
           refill=st.one_of(st.none(), wild), height=st.one_of(st.none(), wild))  # fmt: skip
    def gate(w, length, spacing, headland, angle, cell, rate, refill, height):
        t0 = time.perf_counter()
        try:
            mission = FieldMission(
                polygon=rectangle_field(w, length), spacing=spacing, headland=headland,
                angle=angle, rate=rate, refill=refill, height=height,
            )  # fmt: skip
            e = sized(vehicle, mission, IDEAL, pattern, cell, 1e-3, 100, budget=Budget())
        except ValueError:
            pass
        else:
            assert e.cells <= 5e7 and e.waypoints <= 50_000 and e.steps <= 2e8
            assert all(np.isfinite([e.cells, e.flight_s, e.memory]))
        assert time.perf_counter() - t0 < 1.0

    warm = FieldMission(polygon=rectangle_field(50.0, 50.0))  # compile what the gate uses once
    sized(vehicle, warm, IDEAL, pattern, 1.0, 1e-3, 100)
    gate()


def test_a_plan_of_more_positions_than_it_is_read_for_is_refused():
    from agriuav_jax.mission import plan_from_dict
    from agriuav_jax.mission.plan import MAX_WAYPOINTS

    plan = _plan()
    wp = plan["mission"]["items"][1]
    survey = {"type": "ComplexItem", "complexItemType": "survey", "angle": 0.0,
              "polygon": [[47.0, 8.0], [47.0, 8.001], [47.001, 8.001]],
              "TransectStyleComplexItem": {
                  "CameraCalc": {"AdjustedFootprintSide": 9.0, "DistanceToSurface": 3.0},
                  "TurnAroundDistance": 0.0, "VisualTransectPoints": [],
                  "Items": [wp] * MAX_WAYPOINTS}}  # fmt: skip
    plan["mission"]["items"].append(survey)  # one item, its survey's positions past the limit
    with pytest.raises(ValueError, match=rf"items\[2\]: the plan holds more than {MAX_WAYPOINTS}"):
        plan_from_dict(plan)


def test_a_plan_over_the_vehicles_ceiling_is_refused_before_any_work(tmp_path, capsys):
    """150 m is within a plan's 1200 m but over the default vehicle's 120 m ceiling: refused
    by both commands that fly a plan, naming the waypoint and the limit, nothing written."""
    from agriuav_jax.cli import main

    plan = _plan()
    plan["mission"]["items"].insert(1, {"type": "SimpleItem", "command": 216, "frame": 2,
                                        "params": [1, 0, 0, 0, 0, 0, 0]})  # fmt: skip
    plan["mission"]["items"].append({"type": "SimpleItem", "command": 16, "frame": 3,
                                     "params": [0, 0, 0, None, 47.0002, 8.0, 150]})  # fmt: skip
    path = tmp_path / "high.plan"
    path.write_text(json.dumps(plan))
    out = tmp_path / "out"
    for argv in (["simulate", "--plan", str(path)], ["spray", "--plan", str(path)]):
        assert main([*argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "is 150 m above home, over the vehicle's ceiling limits.ceiling 120 m" in err
        assert ("mission.items[3]" if argv[0] == "simulate" else "the plan's waypoint 2") in err
        assert not out.exists()


def test_a_leg_faster_than_the_vehicle_is_capped_and_said(tmp_path, capsys):
    """A ``DO_CHANGE_SPEED`` of 20 m/s (a plan may ask up to 24) on the paper vehicle
    (12 m/s): the leg is planned at 12 m/s, and the user is told."""
    from agriuav_jax.cli import main
    from agriuav_jax.mission import plan_from_dict
    from agriuav_jax.mission.budget import capped
    from agriuav_jax.mission.plan_flight import plan_path
    from agriuav_jax.model.vehicle import Limits, load_vehicle

    plan = _plan()
    items = plan["mission"]["items"]
    items.insert(1, {"type": "SimpleItem", "command": 178, "frame": 2,
                     "params": [1, 20, -1, 0, 0, 0, 0]})  # fmt: skip
    items[-1]["params"][4] = 47.0006  # 67 m north: room to reach the speed
    p = plan_from_dict(plan)
    path = plan_path(p, limits=Limits(speed=12.0))
    assert path.capped == (0,) and path.speeds[0] == 12.0
    import jax

    _, v, _ = jax.vmap(path.ref)(np.linspace(0.0, path.end, 2001))
    assert np.linalg.norm(np.asarray(v), axis=1).max() == pytest.approx(12.0, rel=1e-3)
    free = plan_path(p)  # without a vehicle's limits: the plan's own
    assert free.capped == () and free.end < path.end
    # the spray job's mission: its legs capped with the warning the CLI prints
    heavy = load_vehicle("heavy-sprayer")
    wps = np.asarray(path.waypoints)
    from agriuav_jax.mission.settings import FieldMission

    mission = FieldMission(polygon=np.array([[0, -5], [70, -5], [70, 5], [0, 5.0]]),
                           waypoints=wps, spray=np.ones(len(wps) - 1, bool),
                           speeds=np.array([20.0] * (len(wps) - 1)))  # fmt: skip
    fitted, warning = capped(heavy, mission)
    assert np.all(fitted.speeds == 10.0)
    assert warning.startswith("warning: 1 of the plan's legs ask up to 20 m/s, over vehicle")
    assert capped(heavy, fitted) == (fitted, None)
    f = tmp_path / "fast.plan"
    f.write_text(json.dumps(plan))
    out = tmp_path / "out"
    assert main(["simulate", "--plan", str(f), "--out", str(out)]) == 0
    assert "limits.speed 12 m/s: flown at 12 m/s" in capsys.readouterr().err
    record = json.loads((out / "metrics.json").read_text())["plan"]
    assert record["speed_capped_legs"] == [0] and record["speed_limit_m_s"] == 12.0
