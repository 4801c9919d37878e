"""QGroundControl plans as users save them (issue 49 §1, §5): a public survey written by
QGroundControl (``tests/data/qgc_survey.plan``, its source in ``tests/data/SOURCES.md``),
sprayed where its camera triggers, along its transects without a camera, as its sprayer
commands where it has them, and MAVLink's ``null`` parameters kept as what is in force.

The transects are checked against QGroundControl's own ``VisualTransectPoints`` placed
independently of the reader: pyproj's geodesic distance and azimuth from home (an azimuthal
equidistant map, within millimetres of the reader's topocentric frame over the survey's
1.5 km)."""

from __future__ import annotations

import copy
import json
import pathlib

import numpy as np
import pytest

from agriuav_jax.mission import plan_from_dict, read_plan
from agriuav_jax.mission.spraying import mission_of_plan

PLAN = pathlib.Path(__file__).parent / "data" / "qgc_survey.plan"


def _data() -> dict:
    return json.loads(PLAN.read_text())


def _survey(data: dict) -> dict:
    return next(i for i in data["mission"]["items"] if i["type"] == "ComplexItem")


def _transects_by_geodesics(data: dict) -> np.ndarray:
    """QGroundControl's transects (K, 2 ends, 2) [m], north and west of home by pyproj's
    geodesics (not the reader's conversion)."""
    from pyproj import Geod

    lat0, lon0, _ = data["mission"]["plannedHomePosition"]
    pts = np.array(_survey(data)["TransectStyleComplexItem"]["VisualTransectPoints"], float)
    az, _, dist = Geod(ellps="WGS84").inv(np.full(len(pts), lon0), np.full(len(pts), lat0),
                                          pts[:, 1], pts[:, 0])  # fmt: skip
    az = np.radians(az)
    local = np.stack([dist * np.cos(az), -dist * np.sin(az)], axis=1)
    return local.reshape(-1, 2, 2)


def _sprayed_legs(plan) -> np.ndarray:
    """(L, 2 ends, 2) [m]: the horizontal ends of every leg flown with the pump on."""
    pts = plan.positions()[:, :2]
    on = [k for k in range(1, len(pts)) if plan.waypoints[k].spray]
    return np.stack([pts[[k - 1, k]] for k in on])


def _matches(legs: np.ndarray, transects: np.ndarray, tol: float = 0.5) -> np.ndarray:
    """(L,) the transect each leg runs along (its ends within ``tol`` [m] of the transect's
    two ends, either way), −1 where none."""
    out = []
    for leg in legs:
        d = np.minimum(
            np.linalg.norm(transects - leg, axis=-1).max(axis=1),
            np.linalg.norm(transects - leg[::-1], axis=-1).max(axis=1),
        )
        out.append(int(np.argmin(d)) if d.min() < tol else -1)
    return np.array(out)


def test_the_survey_qgroundcontrol_saved_sprays_where_its_camera_triggers():
    data = _data()
    plan = read_plan(PLAN)
    assert plan.spray_mode == "camera"
    transects = _transects_by_geodesics(data)
    assert transects.shape == (21, 2, 2)
    legs = _sprayed_legs(plan)
    # every transect sprayed once, within 0.5 m of where QGroundControl put it, and no
    # other leg: the turns between transects are flown with the pump off
    assert sorted(_matches(legs, transects)) == list(range(21))
    # the camera turns on at a transect's start (206 at 31.06 m) and off at its end (0)
    triggers = [i["params"][0] for i in _survey(data)["TransectStyleComplexItem"]["Items"]
                if i["command"] == 206]  # fmt: skip
    assert triggers[::2] == pytest.approx([31.057046979865774] * 21) and not any(triggers[1::2])
    # the mission a spray job flies: the survey's polygon, angle and spacing, the same legs
    mission = mission_of_plan(PLAN)
    assert mission.switching == "camera" and int(mission.spray.sum()) == 21
    assert mission.angle == 236.0 and mission.spacing == pytest.approx(41.40939597315436)
    np.testing.assert_allclose(mission.polygon, plan.surveys[0].polygon)


def test_without_its_camera_items_the_survey_sprays_along_its_transects():
    data = _data()
    ts = _survey(data)["TransectStyleComplexItem"]
    ts["Items"] = [i for i in ts["Items"] if i["command"] != 206]
    plan = plan_from_dict(data)
    assert plan.spray_mode == "transects"
    assert sorted(_matches(_sprayed_legs(plan), _transects_by_geodesics(data))) == list(range(21))
    # the same legs as the camera's
    np.testing.assert_array_equal(
        [w.spray for w in plan.waypoints], [w.spray for w in read_plan(PLAN).waypoints]
    )


def test_a_sprayer_command_rules_over_the_camera():
    """A plan that commands its sprayer (here on before the survey, off after its 30th
    waypoint) is sprayed as it commands, whatever its camera does."""
    data = _data()
    items = data["mission"]["items"]
    on = {"type": "SimpleItem", "command": 216, "frame": 2, "params": [1, 0, 0, 0, 0, 0, 0]}
    items.insert(1, on)
    ts = _survey(data)["TransectStyleComplexItem"]
    waypoints = [k for k, i in enumerate(ts["Items"]) if i["command"] == 16]
    off = dict(on, params=[0, 0, 0, 0, 0, 0, 0])
    ts["Items"].insert(waypoints[30] + 1, off)
    plan = plan_from_dict(data)
    assert plan.spray_mode == "sprayer"
    spray = [w.spray for w in plan.waypoints]
    assert spray == [True] * 31 + [False] * 11  # on the way to waypoints 0-30, off after


def test_null_parameters_keep_what_is_in_force():
    """MAVLink's NaN, saved by QGroundControl as ``null``: a waypoint's altitude keeps the
    height, a speed change's speed keeps the speed; the yaw (``params[3]``, null in every
    waypoint of the saved survey) is not read."""
    data = _data()
    ts = _survey(data)["TransectStyleComplexItem"]
    wp = [i for i in ts["Items"] if i["command"] == 16]
    assert all(i["params"][3] is None for i in wp)
    wp[5]["params"][6] = None  # its altitude: keep 100 m
    speed = {"type": "SimpleItem", "command": 178, "frame": 2, "params": [1, 4.0, -1, 0, 0, 0, 0]}
    keep = copy.deepcopy(speed)
    keep["params"][1] = None
    data["mission"]["items"][1:1] = [speed, keep]
    plan = plan_from_dict(data)
    ref = read_plan(PLAN)
    np.testing.assert_allclose(plan.positions(), ref.positions(), atol=1e-9)
    assert all(w.speed == 4.0 for w in plan.waypoints)
    # a frame-0 (AMSL) waypoint with a null altitude keeps the height too, not home's
    wp[7]["frame"], wp[7]["params"][6] = 0, None
    np.testing.assert_allclose(plan_from_dict(data).positions(), ref.positions(), atol=1e-9)


def test_height_flies_the_survey_at_that_height_above_home():
    """``--height H`` (``survey_height``): a camera survey 100 m up flown as a spray job 3 m
    up; the transects' ground track is the plan's."""
    low, high = read_plan(PLAN, survey_height=3.0), read_plan(PLAN)
    drop = high.positions()[:, 2] - low.positions()[:, 2]
    np.testing.assert_allclose(drop, 97.0, atol=1e-3)  # the Earth's curve is the same for both
    # the same ground track: the local frame's horizontal moves by h d / R (1 cm at 1 km)
    np.testing.assert_allclose(low.positions()[:, :2], high.positions()[:, :2], atol=0.03)
    assert low.positions()[:, 2] == pytest.approx(3.0, abs=0.2)  # 1.5 km away: 0.18 m of curve
    m = mission_of_plan(PLAN, height=3.0)
    assert m.waypoints[:, 2] == pytest.approx(3.0, abs=0.2)
    with pytest.raises(ValueError, match="survey_height must be > 0"):
        plan_from_dict(_data(), survey_height=0.0)


def test_a_bad_camera_trigger_is_refused_naming_the_item():
    data = _data()
    ts = _survey(data)["TransectStyleComplexItem"]
    ts["Items"][1]["params"][0] = -5.0
    with pytest.raises(ValueError, match=r"Items\[1\]\.params\[0\] \(distance\) must be >= 0"):
        plan_from_dict(data)


def _with_loiter(seconds: float, *extra) -> dict:
    """The saved survey, then a loiter of ``seconds`` over its first waypoint, ``extra``
    items, and a return to launch (so that the loiter is not the mission's last position)."""
    data = _data()
    first = _survey(data)["TransectStyleComplexItem"]["Items"][0]["params"]
    loiter = {"type": "SimpleItem", "command": 19, "frame": 3,
              "params": [seconds, 0, 0, 0, first[4], first[5], 100]}  # fmt: skip
    rtl = {"type": "SimpleItem", "command": 20, "frame": 2, "params": [0] * 7}
    data["mission"]["items"] += [loiter, *extra, rtl]
    return data


def test_a_loiter_holds_its_seconds_at_rest_there():
    """``NAV_LOITER_TIME`` (19) holds ``params[0]`` seconds, ``NAV_LOITER_TURNS`` (18) the
    time of its turns at the hover speed, ``NAV_DELAY`` (93) its seconds where the vehicle
    is, a waypoint its hold time: the trajectory rests there that long, and flies the rest as
    before."""
    from agriuav_jax.mission.spraying import FieldMission, plan_field
    from agriuav_jax.model.vehicle import load_vehicle

    delay = {"type": "SimpleItem", "command": 93, "frame": 2, "params": [12.0, -1, -1, -1, 0, 0, 0]}
    plan = plan_from_dict(_with_loiter(30.0, delay))
    loiter = next(w for w in plan.waypoints if w.kind == "loiter")
    assert loiter.hold == 42.0  # 30 s of loiter, then 12 s of delay where it is
    turns = _with_loiter(0.0)
    turns["mission"]["items"][-2].update(command=18, params=[2, 0, 10.0, 0] + [
        turns["mission"]["items"][-2]["params"][k] for k in (4, 5, 6)])  # fmt: skip
    held = next(w for w in plan_from_dict(turns).waypoints if w.kind == "loiter")
    assert held.hold == pytest.approx(2 * 2 * np.pi * 10.0 / 5.0)  # 2 turns of 10 m at 5 m/s
    hold = _data()
    _survey(hold)["TransectStyleComplexItem"]["Items"][2]["params"][0] = 7.0
    assert plan_from_dict(hold).waypoints[1].hold == 7.0
    # the trajectory: at rest over the loiter's point for 42 s, the rest of it as without
    vehicle = load_vehicle("heavy-sprayer")

    def flown(data):
        p = plan_from_dict(data)
        m = FieldMission(
            polygon=p.surveys[0].polygon, spacing=p.surveys[0].spacing, waypoints=p.positions(),
            spray=np.array([w.spray for w in p.waypoints[1:]]),
            holds=np.array([w.hold for w in p.waypoints]),
        )  # fmt: skip
        return plan_field(vehicle, m).ref

    a, b = flown(_with_loiter(30.0, delay)), flown(_with_loiter(0.0))
    assert a.duration - b.duration == pytest.approx(42.0, abs=1e-9)
    t0, p0 = np.asarray(a.t0), np.asarray(a.p0)
    rest = np.flatnonzero(np.isclose(np.diff(t0), 42.0))
    assert len(rest) == 1
    np.testing.assert_allclose(p0[rest[0]], loiter.position, atol=1e-9)
    for arr in (a.v0, a.a0, a.j):
        np.testing.assert_array_equal(np.asarray(arr)[rest[0]], 0.0)


def test_a_hold_beyond_a_day_or_negative_is_refused_naming_the_item():
    data = _with_loiter(1e6)
    with pytest.raises(
        ValueError, match=r"items\[2\]\.params\[0\] \(time\) must lie in \[0, 86400\]"
    ):
        plan_from_dict(data)
    data = _with_loiter(10.0, {"type": "SimpleItem", "command": 93, "frame": 2,
                               "params": [-1, 12, 0, 0, 0, 0, 0]})  # fmt: skip
    with pytest.raises(ValueError, match=r"items\[3\]\.params\[0\] \(delay\) must lie in"):
        plan_from_dict(data)
    turns = _with_loiter(0.0)
    loiter = turns["mission"]["items"][-2]
    loiter.update(command=18, params=[1e4, 0, 100.0, 0, *loiter["params"][4:]])
    with pytest.raises(
        ValueError, match=r"items\[2\]: 10000 turns of 100 m take \d+ s, over 86400"
    ):
        plan_from_dict(turns)


def _jump(target: float, repeat: float) -> dict:
    return {"type": "SimpleItem", "command": 177, "frame": 2, "doJumpId": 99,
            "params": [target, repeat, 0, 0, 0, 0, 0]}  # fmt: skip


def test_a_jump_repeats_the_items_it_goes_back_to_and_is_bounded():
    """``DO_JUMP`` (177) back to the camera-mode item (doJumpId 1), twice more: the survey
    flown three times, then on; a jump forward, forever (−1) or past the read bound is
    refused, naming the item."""
    data = _data()
    data["mission"]["items"].append(_jump(1, 2))
    pts, once = plan_from_dict(data).positions(), read_plan(PLAN).positions()
    assert len(pts) == 3 * len(once)
    for k in range(3):
        np.testing.assert_array_equal(pts[k * len(once) : (k + 1) * len(once)], once)
    for target, repeat, message in [
        (7, 1, r"items\[2\]\.params\[0\] \(item\) must be the doJumpId of an earlier item"),
        (1, -1, r"items\[2\]\.params\[1\] \(repeat\) must be a whole number >= 0"),
        (1, 2.5, r"items\[2\]\.params\[1\] \(repeat\) must be a whole number >= 0"),
        (1, 1e9, r"the jumps read more than 10000 items"),
    ]:
        data = _data()
        data["mission"]["items"].append(_jump(target, repeat))
        with pytest.raises(ValueError, match=message):
            plan_from_dict(data)


def test_heights_above_the_terrain_fly_over_a_flat_ground_or_are_refused():
    """Frame 10 (above the terrain): refused without a terrain, naming the item; over a flat
    ground at the home's altitude (``terrain="flat"``, ``--terrain flat``) the heights are
    above home, as frame 3's."""
    data = _data()
    for item in _survey(data)["TransectStyleComplexItem"]["Items"]:
        if item["command"] == 16:
            item["frame"] = 10
    with pytest.raises(
        ValueError, match=r"Items\[0\]\.frame 10 \(above the terrain\) needs a terrain"
    ):
        plan_from_dict(data)
    flat = plan_from_dict(data, terrain="flat")
    np.testing.assert_array_equal(flat.positions(), read_plan(PLAN).positions())
    with pytest.raises(ValueError, match="terrain must be 'flat' or None"):
        plan_from_dict(data, terrain="dem")


def test_the_cli_says_the_terrain_flag(tmp_path, capsys):
    from agriuav_jax.cli import main

    data = _data()
    _survey(data)["TransectStyleComplexItem"]["Items"][0]["frame"] = 10
    path = tmp_path / "terrain.plan"
    path.write_text(json.dumps(data))
    out = tmp_path / "out"
    assert main(["spray", "--plan", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "frame 10 (above the terrain) needs a terrain: --terrain flat flies it" in err
    assert not out.exists()
