"""Spraying a field end to end (issue 30): ``agriuav spray`` on a small field, the liquid
conserved from the tank to the ground, and bad input refused."""

from __future__ import annotations

import json
import re
import sys

import numpy as np
import pytest

from agriuav_jax.cli import main


def test_spray_writes_the_dose_and_conserves_the_liquid(tmp_path, capsys):
    """A 20 × 30 m field (two rows): every output written; what the tank lost is what
    landed on the grid (1e-9) and is the rate times the rows' area (1e-6); the dose in
    the rows' middle near the target; the vehicle holds its height on the rows."""
    out = tmp_path / "spray"
    assert main(["spray", "--field", "20x30", "--headland", "2", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert (
        "CV" in said and "--home LAT,LON gives the field's place" in said
    )  # no place invented for the field
    assert {p.name for p in out.iterdir()} == {
        "metrics.json", "dose.npz", "dose.png", "trajectory.npz",
    }  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert not m["diverged"] and not m["dry"] and m["sorties"] == 1
    assert m["spray_switching"] == "rows"
    np.testing.assert_allclose(m["on_grid_l"] + m["beyond_grid_l"], m["released_l"], rtol=1e-9)
    np.testing.assert_allclose(m["released_l"], m["liquid_l"], rtol=1e-6)
    np.testing.assert_allclose(m["liquid_l"], 20.0 * m["sprayed_area_m2"] / 1e4, rtol=1e-6)
    assert m["max_ez_rows_m"] < 0.3 and m["cross_track_rmse_m"] < 0.3
    assert 0.0 <= m["drift_share"] < 0.03  # calm air: only the tails past the boundary (1.4 %)
    dose = np.load(out / "dose.npz")
    assert dose["dose"].shape == dose["field"].shape == dose["interior"].shape
    assert dose["interior"].sum() < dose["field"].sum()
    traj = np.load(out / "trajectory.npz")
    assert traj["spray"].any() and not traj["spray"].all()
    # the tank drains only while spraying
    dm = np.diff(traj["mass"])
    assert np.all(dm <= 1e-12) and np.all(np.abs(dm[~traj["spray"][:-1]]) < 1e-9)


def test_a_crosswind_moves_liquid_off_the_field(tmp_path):
    """Under a 5 m/s crosswind the drift share grows by the predicted shift's order: the
    drop of wind × height / settling speed (8.3 m) pushes the downwind row's tail out."""
    cond = tmp_path / "wind.toml"
    cond.write_text("[wind]\nmean = [0.0, -5.0, 0.0]\n")  # towards the east
    calm, windy = tmp_path / "calm", tmp_path / "windy"
    base = ["spray", "--field", "20x30", "--headland", "2"]
    assert main(base + ["--out", str(calm)]) == 0
    assert main(base + ["--conditions", str(cond), "--out", str(windy)]) == 0
    a = json.loads((calm / "metrics.json").read_text())
    b = json.loads((windy / "metrics.json").read_text())
    assert b["drift_share"] > 0.1 > a["drift_share"]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--field", "0x10"], r"--field sides must be in"),
        (["--field", "big"], r"--field must be WxL"),
        (["--field", "20x30", "--rate", "-1"], r"--rate"),
        (["--field", "20x30", "--fill", "2"], r"--fill must be in \(0, 1\]"),
        (["--field", "20x30", "--vehicle", "paper"], r"has no \[spray\]"),
        (["--field", "20x30", "--headland", "15"], r"headland 15.0 m leaves no field"),
        (["--field", "20x30", "--turn", "loop"], r"--turn: invalid choice"),
        (["--field", "20x30", "--refill", "-5"], r"--refill"),
        (["--field", "20x30", "--refill", "0"], r"--refill"),
        (["--field", "20x30", "--headland-passes", "-1"], r"--headland-passes must be an int"),
        (
            ["--field", "20x30", "--headland-passes", "1", "--headland", "2"],
            r"--headland must be headland_passes × spacing = 9 m",
        ),  # fmt: skip
        (["--field", "20x30", "--headland-passes", "2"], r"headland 18.0 m leaves no field"),
        (["--field", "20x30", "--lead-in", "-1"], r"--lead-in must be"),
        (["--field", "20x30", "--lead-in", "700"], r"--lead-in must be in \[0, 600\] s"),
    ],
)
def test_bad_spray_input_exits_2_and_writes_nothing(tmp_path, capsys, extra, message):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        sys.exit(main(["spray", *extra, "--out", str(out)]))
    assert exc.value.code == 2
    assert re.search(message, capsys.readouterr().err)
    assert not out.exists()


def _sprayer_plan(path):
    """A QGroundControl plan: take-off over home to 2.5 m, the sprayer on, a survey of a
    40 × 20 m field (three transects along east, 9 m apart, at 2.5 m), the sprayer off."""
    from pyproj import Geod

    home, geod = (47.397742, 8.545594, 488.0), Geod(ellps="WGS84")

    def at(north, east):
        lon, lat, _ = geod.fwd(home[1], home[0], 0.0, north)
        lon, lat, _ = geod.fwd(lon, lat, 90.0, east)
        return [lat, lon]

    def simple(command, params, frame=3):
        return {"type": "SimpleItem", "command": command, "frame": frame, "params": params,
                "autoContinue": True}  # fmt: skip

    def nav(north, east):
        return simple(16, [0, 0, 0, None, *at(north, east), 2.5])

    transects = [(10, 0), (10, 40), (19, 40), (19, 0), (28, 0), (28, 40)]
    survey = {
        "type": "ComplexItem",
        "complexItemType": "survey",
        "version": 5,
        "angle": 90.0,
        "polygon": [at(n, e) for n, e in ((5.5, 0), (5.5, 40), (32.5, 40), (32.5, 0))],
        "TransectStyleComplexItem": {
            "CameraCalc": {"AdjustedFootprintSide": 9.0, "DistanceToSurface": 2.5, "version": 2},
            "TurnAroundDistance": 0.0,
            "VisualTransectPoints": [at(n, e) for n, e in transects],
            "Items": [nav(n, e) for n, e in transects],
            "version": 2,
        },
    }
    items = [
        simple(22, [0, 0, 0, None, None, None, 2.5]),
        nav(10, 0),
        simple(216, [1, 0, 0, 0, 0, 0, 0], frame=2),
        survey,
        simple(216, [0, 0, 0, 0, 0, 0, 0], frame=2),
    ]
    plan = {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"version": 2, "firmwareType": 12, "vehicleType": 2, "cruiseSpeed": 7,
                        "hoverSpeed": 5, "plannedHomePosition": list(home), "items": items},
            "geoFence": {"circles": [], "polygons": [], "version": 2},
            "rallyPoints": {"points": [], "version": 2}}  # fmt: skip
    path.write_text(json.dumps(plan))
    return path


def test_spray_flies_a_plan_and_sprays_only_where_it_says(tmp_path):
    """The plan's survey at 20 L/ha over its 9 m swath: three 40 m transects and the two 9 m
    crossings between them (the plan leaves the sprayer on there, as a survey does), so
    (3 · 40 + 2 · 9) · 9 · 20 / 10⁴ L; the way in, before DO_SPRAYER, unsprayed."""
    out = tmp_path / "spray"
    plan = _sprayer_plan(tmp_path / "field.plan")
    assert main(["spray", "--plan", str(plan), "--headland", "0", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    # (the plan places its points along geodesics, the local frame is topocentric: 1e-4)
    np.testing.assert_allclose(m["liquid_l"], (3 * 40 + 2 * 9) * 9 * 20 / 1e4, rtol=1e-3)
    np.testing.assert_allclose(m["on_grid_l"] + m["beyond_grid_l"], m["released_l"], rtol=1e-9)
    assert m["drift_share"] < 0.2 and not m["diverged"]
    assert 0.5 < m["mean_vs_target"] < 1.2
    assert m["spray_switching"] == "sprayer"


def test_a_camera_survey_is_sprayed_where_its_camera_triggers(tmp_path):
    """Issue 49 §1: the same survey as QGroundControl saves a camera survey, no sprayer
    command and the camera triggering on each transect (206 at 5 m at its start, 0 at its
    end): the pump runs on the three 40 m transects only, (3 · 40) · 9 · 20 / 10⁴ L, and
    ``metrics.json`` says what switched it."""
    out = tmp_path / "spray"
    plan = _sprayer_plan(tmp_path / "field.plan")
    data = json.loads(plan.read_text())
    items = data["mission"]["items"]
    items[:] = [i for i in items if i.get("command") != 216]
    ts = items[-1]["TransectStyleComplexItem"]
    trigger = {"type": "SimpleItem", "command": 206, "frame": 2, "autoContinue": True}
    navs, ts["Items"] = ts["Items"], []
    for k, nav in enumerate(navs):
        ts["Items"] += [nav, dict(trigger, params=[5.0 if k % 2 == 0 else 0.0, 0, 1, 0, 0, 0, 0])]
    plan.write_text(json.dumps(data))
    assert main(["spray", "--plan", str(plan), "--headland", "0", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["spray_switching"] == "camera"
    np.testing.assert_allclose(m["liquid_l"], 3 * 40 * 9 * 20 / 1e4, rtol=1e-3)
    np.testing.assert_allclose(m["on_grid_l"] + m["beyond_grid_l"], m["released_l"], rtol=1e-9)
    assert not m["diverged"]


def _leg_top_speeds(plan):
    """The highest planned ground speed [m/s] on each leg of ``plan`` (a SprayPlan): the
    reference sampled every 10 ms, each sample given to the leg it is nearest to."""
    import jax
    import jax.numpy as jnp

    t = jnp.arange(0.0, plan.ref.duration, 0.01)
    p, v, _ = (np.asarray(x) for x in jax.vmap(plan.ref)(t))
    a, b = plan.waypoints[:-1], plan.waypoints[1:]
    d = b - a
    length2 = np.sum(d * d, axis=1)
    u = np.clip(np.einsum("nkd,kd->nk", p[:, None] - a, d) / np.maximum(length2, 1e-12), 0, 1)
    dist = np.linalg.norm(a + u[..., None] * d - p[:, None], axis=2)
    dist[:, length2 == 0.0] = np.inf  # a waypoint given twice: no leg to fly
    leg = np.argmin(dist, axis=1)
    speed = np.linalg.norm(v, axis=1)
    return np.array([speed[leg == k].max(initial=0.0) for k in range(len(d))])


def test_a_plans_change_of_speed_sets_the_speed_of_the_legs_after_it(tmp_path):
    """DO_CHANGE_SPEED 3 m/s after the sprayer goes on: the survey's legs are flown within
    3 m/s (its 40 m transects reach it), the way in at the vehicle's [spray] speed; the
    liquid is the same (the flow follows the ground speed), the sortie longer; with a
    refill the cut leg and the rows after it keep 3 m/s and the trips home fly at the
    vehicle's speed."""
    import dataclasses

    from agriuav_jax.mission.spraying import mission_of_plan, plan_field
    from agriuav_jax.model.vehicle import load_vehicle

    vehicle = load_vehicle("heavy-sprayer")
    path = _sprayer_plan(tmp_path / "field.plan")
    data = json.loads(path.read_text())
    change = {"type": "SimpleItem", "command": 178, "frame": 2, "autoContinue": True,
              "params": [1, 3.0, -1, 0, 0, 0, 0]}  # fmt: skip
    data["mission"]["items"].insert(3, change)  # after DO_SPRAYER on, before the survey
    slow = tmp_path / "slow.plan"
    slow.write_text(json.dumps(data))
    fast, slowed = (plan_field(vehicle, mission_of_plan(f)) for f in (path, slow))
    v = vehicle.spray.speed
    np.testing.assert_array_equal(fast.speeds, np.full(len(fast.speeds), v))
    np.testing.assert_array_equal(slowed.speeds, [v] + [3.0] * (len(slowed.speeds) - 1))
    top = _leg_top_speeds(slowed)
    assert np.all(top[1:] <= 3.0 + 1e-9) and top[0] <= v + 1e-9
    # the way in, the survey's first point given twice (no leg), then transect, crossing,
    # transect, crossing, transect: 40 m reach 3 m/s
    assert top[1] == 0.0 and top[[2, 4, 6]] == pytest.approx(3.0, abs=1e-6)
    assert np.max(_leg_top_speeds(fast)) > 3.5
    assert slowed.sortie.volume == pytest.approx(fast.sortie.volume, rel=1e-5)
    assert slowed.ref.duration > fast.ref.duration + 10.0
    # a tank for about half the survey, refilled: the speeds go along with the cut
    mission = dataclasses.replace(mission_of_plan(slow), fill=0.03, refill=30.0)
    refilled = plan_field(vehicle, mission)
    assert refilled.sortie.sorties >= 2
    legs, on = refilled.speeds, refilled.spray
    assert np.all(legs[on] == 3.0) and np.all(legs[1:][~on[1:]] > 0.0)
    trips = np.flatnonzero(np.all(np.abs(refilled.waypoints[:, :2]) < 1e-9, axis=1))
    assert len(trips) >= 3  # over home, down, up: each trip's legs at the vehicle's speed
    assert np.all(legs[trips[trips < len(legs)]] == v)
    assert refilled.sortie.volume == pytest.approx(slowed.sortie.volume, rel=1e-4)


def test_a_plan_that_never_sprays_exits_2(tmp_path, capsys):
    plan = _sprayer_plan(tmp_path / "field.plan")
    data = json.loads(plan.read_text())
    data["mission"]["items"][2]["params"][0] = 0  # the sprayer stays off
    plan.write_text(json.dumps(data))
    with pytest.raises(SystemExit) as exc:
        sys.exit(main(["spray", "--plan", str(plan), "--out", str(tmp_path / "out")]))
    assert exc.value.code == 2
    assert "never turns the sprayer on" in capsys.readouterr().err


def test_a_vehicle_files_spray_sets_the_rate_swath_and_pattern(tmp_path):
    """``[spray] rate, swath, spread``: the sortie sprays 15 L/ha over 10 m rows, and the
    effective swath is the pattern's (3.375 σ, σ = 1.2 · 2.5 m); the preset's digest (what
    its gains files record) is unchanged by the optional keys."""
    from agriuav_jax.model.vehicle import load_vehicle, vehicle_from_dict, vehicle_to_dict

    path = tmp_path / "sprayer.toml"
    path.write_text('preset = "heavy-sprayer"\n[spray]\nrate = 15.0\nswath = 10.0\nspread = 1.2\n')
    out = tmp_path / "spray"
    assert main(["spray", "--field", "20x30", "--headland", "2", "--vehicle", str(path),
                 "--any-vehicle", "--out", str(out)]) == 0  # fmt: skip
    m = json.loads((out / "metrics.json").read_text())
    assert m["target_l_ha"] == 15.0
    np.testing.assert_allclose(m["liquid_l"], 15.0 * m["sprayed_area_m2"] / 1e4, rtol=1e-6)
    # the 16 m between the headlands holds one 10 m row (26 m long), where 9 m held two
    assert m["sprayed_area_m2"] == pytest.approx(26.0 * 10.0, rel=1e-3)
    assert m["effective_swath_m"] == pytest.approx(3.375 * 1.2 * 2.5, abs=0.03)
    preset = load_vehicle("heavy-sprayer")
    assert "rate" not in vehicle_to_dict(preset)["spray"]
    assert vehicle_from_dict(vehicle_to_dict(preset)).digest() == preset.digest()
    with pytest.raises(ValueError, match=r"spray\.rate must be > 0"):
        vehicle_from_dict({"preset": "heavy-sprayer", "spray": {"rate": 0.0}})


def test_radius_turns_spray_the_same_field_sooner_and_the_same_liquid():
    """``--turn radius`` on the heavy sprayer's 200 × 100 m field: the rows and the volume
    (rate · swath · distance) are stop-and-turn's, the sortie shorter, the spray on only
    along the rows (no rollout: the plan)."""
    import dataclasses

    from agriuav_jax.mission import rectangle_field
    from agriuav_jax.mission.spraying import FieldMission, plan_field
    from agriuav_jax.model.vehicle import load_vehicle

    vehicle = load_vehicle("heavy-sprayer")
    stop = FieldMission(polygon=rectangle_field(200.0, 100.0))
    radius = dataclasses.replace(stop, turn="radius")
    a, b = plan_field(vehicle, stop), plan_field(vehicle, radius)
    np.testing.assert_array_equal(a.rows, b.rows)
    assert b.sortie.volume == pytest.approx(a.sortie.volume, rel=1e-5)  # the drain's sampling
    assert b.sortie.planned_area == pytest.approx(a.sortie.planned_area, rel=1e-5)
    assert b.ref.duration < a.ref.duration
    # the spray is on only on pieces that run along a row (zero cross-row velocity)
    v0 = np.asarray(b.ref.v0)[b.on]
    angle = np.asarray(b.rows[0, 1] - b.rows[0, 0])
    across = np.array([-angle[1], angle[0]]) / np.linalg.norm(angle)
    assert np.max(np.abs(v0[:, :2] @ across)) < 1e-9
    with pytest.raises(ValueError, match="FieldMission.turn must be one of"):
        dataclasses.replace(stop, turn="loop").check()


@pytest.mark.parametrize("turn", ["stop", "radius"])
def test_a_refill_flies_home_lands_refills_and_sprays_the_rest(turn):
    """Issue 30 §3 ``--refill``: a 30 % tank on the 200 × 100 m field runs dry in the first
    sortie; the vehicle flies home, lands (0 m), the tank is refilled (full, 90 kg) during
    the 60 s on the ground, and it flies back to where it ran dry and sprays the rest: two
    sorties, the whole field, the liquid of one sortie with a full tank, the spray off on
    the trip (no rollout: the plan)."""
    import dataclasses

    import jax.numpy as jnp

    from agriuav_jax.mission import rectangle_field
    from agriuav_jax.mission.spraying import FieldMission, plan_field
    from agriuav_jax.model.vehicle import load_vehicle

    vehicle = load_vehicle("heavy-sprayer")
    full = FieldMission(polygon=rectangle_field(200.0, 100.0), turn=turn)
    low = dataclasses.replace(full, fill=0.3)
    assert plan_field(vehicle, low).sortie.dry  # without --refill it ends dry
    one, two = plan_field(vehicle, full), plan_field(vehicle, dataclasses.replace(low, refill=60.0))
    s = two.sortie
    assert s.sorties == 2 and not s.dry and s.remaining_area == pytest.approx(0.0, abs=1e-6)
    assert s.volume == pytest.approx(one.sortie.volume, rel=1e-5)
    assert s.planned_area == pytest.approx(one.sortie.planned_area, rel=1e-5)
    t, m = np.asarray(s.profile.times), np.asarray(s.profile.masses)
    up = np.flatnonzero(np.diff(m) > 1e-9)
    assert len(up) == 1 and m[up[0] + 1] == pytest.approx(90.0)  # refilled, full
    assert m[up[0]] == pytest.approx(50.0, abs=1e-6)  # it came home empty
    t_refill = t[up[0] + 1]
    p, v, _ = (np.asarray(x) for x in two.ref(jnp.asarray(t_refill + 30.0)))
    np.testing.assert_allclose(p, [0.0, 0.0, 0.0], atol=1e-9)  # on the ground at home
    np.testing.assert_allclose(v, 0.0, atol=1e-12)
    # the trip home and back is flown with the spray off, and the sortie takes longer
    p0 = np.asarray(two.ref.p0)
    home = np.linalg.norm(p0[:, :2], axis=1) < 1e-9
    assert home.any() and not two.on[home].any()
    assert two.ref.duration > one.ref.duration + 60.0
    with pytest.raises(ValueError, match="FieldMission.refill must be a time"):
        dataclasses.replace(low, refill=-1.0).check()


@pytest.mark.parametrize("turn", ["stop", "radius"])
def test_every_presets_mission_asks_a_tilt_within_the_sprayers_limit(turn):
    """Issue 29 §3: the references the presets fly ask at most 35° of tilt (the sprayer's
    limit; ``indi``'s ``tilt_max``): a sprayer's field sortie in either turn style, the
    paper airframe's helix (SPEC §5), sampled every 10 ms."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    import agriuav_jax as ag
    from agriuav_jax.mission import rectangle_field
    from agriuav_jax.mission.spraying import FieldMission, plan_field
    from agriuav_jax.model.vehicle import PRESETS, load_vehicle

    for name in PRESETS:
        vehicle = load_vehicle(name)
        if vehicle.spray is not None:
            mission = FieldMission(polygon=rectangle_field(200.0, 100.0), turn=turn)
            ref = plan_field(vehicle, dataclasses.replace(mission, refill=60.0, fill=0.3)).ref
            end = ref.duration + 1.0
        else:
            ref, end = ag.Helix(), 50.0
        _, _, a = jax.vmap(ref)(jnp.arange(0.0, end, 0.01))
        a = np.asarray(a)
        tilt = np.degrees(np.arctan2(np.linalg.norm(a[:, :2], axis=1), 9.81 + a[:, 2]))
        assert tilt.max() <= 35.0, (name, float(tilt.max()))


def test_a_sortie_under_loop_rates_is_flown_at_2_ms_as_at_1_ms():
    """Issue 50 §5: where the conditions set the loops' rates the physics step is 2 ms
    (the flight software runs at its own rates whatever the step); a step they do not
    allow falls back to 1 ms, and ideal conditions keep the paper's 1 ms. On the same
    field, without the noise (whose draws are per step), 2 ms flies the path of 1 ms to
    well under a millimetre and lays the same dose."""
    from agriuav_jax.field.conditions import IDEAL, conditions_from_dict, load_conditions
    from agriuav_jax.flight import get_controller
    from agriuav_jax.gains.synthesis import synthesize
    from agriuav_jax.mission import rectangle_field
    from agriuav_jax.mission.spraying import FieldMission, fly_field, sortie_step
    from agriuav_jax.model.vehicle import load_vehicle

    assert sortie_step(load_conditions("field")) == 2e-3
    assert sortie_step(IDEAL) == 1e-3
    kilohertz = conditions_from_dict({"preset": "field", "rates": {"attitude_hz": 1000.0}})
    assert sortie_step(kilohertz) == 1e-3
    calm = conditions_from_dict({
        "preset": "field",
        "gnss": {"position_noise": [0.0] * 3, "velocity_noise": [0.0] * 3},
        "imu": {"rate_noise": 0.0, "attitude_noise_deg": 0.0, "accel_noise": 0.0},
        "wind": {"turbulence": "none"},
    })  # fmt: skip
    v = load_vehicle("heavy-sprayer")
    gains = get_controller("paper-adaptive").seed(synthesize(v.params)[0], v.params)
    mission = FieldMission(polygon=rectangle_field(20.0, 30.0), headland=2.0)
    fine = fly_field(v, gains, mission, conditions=calm, dt=1e-3, save_every=100)
    fast = fly_field(v, gains, mission, conditions=calm)  # 2 ms, a release every 50 steps
    np.testing.assert_array_equal(np.asarray(fine.solution.t), np.asarray(fast.solution.t))
    gap = np.linalg.norm(
        np.asarray(fine.solution.state)[:, :3] - np.asarray(fast.solution.state)[:, :3], axis=1
    )  # noqa: E501
    assert gap.max() < 1e-3
    assert abs(fine.metrics["cv"] - fast.metrics["cv"]) < 1e-3
    assert fine.metrics["released_l"] == pytest.approx(fast.metrics["released_l"], rel=1e-4)


def _small_plan():
    """A 20 × 30 m field's planned route on the heavy sprayer (three rows, stop-and-turn)
    and its lanes."""
    from agriuav_jax.mission import rectangle_field
    from agriuav_jax.mission.plan_params import lanes_of
    from agriuav_jax.mission.spraying import FieldMission, plan_field
    from agriuav_jax.model.vehicle import load_vehicle

    mission = FieldMission(polygon=rectangle_field(30.0, 20.0), headland=2.0, spacing=6.0)
    plan = plan_field(load_vehicle("heavy-sprayer"), mission)
    return plan, lanes_of(plan, mission)


def test_the_plan_moved_by_its_parameters_is_a_smooth_flyable_route():
    """Issue 50 §1: zero parameters are the route as planned; on row k of K the route sits
    offsets[k] + (k − (K − 1)/2)·spacing across and height higher; the blend through the crossings
    keeps the reference's velocity and acceleration the exact time derivatives of its
    position (jacfwd), and at rest at each end."""
    import jax
    import jax.numpy as jnp

    from agriuav_jax.mission.plan_params import PlanParams, nominal, shifted

    plan, lanes = _small_plan()
    assert lanes.rows == len(plan.rows) >= 3
    t = jnp.linspace(0.0, float(lanes.times[-1]) + 1.0, 701)
    same = jax.vmap(shifted(plan.ref, lanes, nominal(lanes)))(t)
    for a, b in zip(same, jax.vmap(plan.ref)(t), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5)
    p = PlanParams(jnp.array([0.5, -1.0, 2.0] + [0.0] * (lanes.rows - 3)), jnp.array(0.3),
                   jnp.array(0.8))  # fmt: skip
    moved = shifted(plan.ref, lanes, p)
    for k in range(3):  # the middle of row k's leg
        tm = 0.5 * (lanes.times[2 * k] + lanes.times[2 * k + 1])
        dp = np.asarray(moved(tm)[0]) - np.asarray(plan.ref(tm)[0])
        want = float(p.offsets[k]) + 0.3 * (k - 0.5 * (lanes.rows - 1))
        np.testing.assert_allclose(dp, want * lanes.across + [0, 0, 0.8], atol=1e-5)
    cross = jnp.linspace(lanes.times[1], lanes.times[2], 41)[1:-1]  # the first crossing
    pos = lambda s: moved(s)[0]  # noqa: E731
    dv = jax.vmap(jax.jacfwd(pos))(cross)
    da = jax.vmap(jax.jacfwd(jax.jacfwd(pos)))(cross)
    _, v, a = jax.vmap(moved)(cross)
    np.testing.assert_allclose(np.asarray(v), np.asarray(dv), atol=2e-4)
    np.testing.assert_allclose(np.asarray(a), np.asarray(da), atol=2e-3)
    for end in (lanes.times[1], lanes.times[2]):  # at rest where the crossing starts, ends
        assert np.abs(np.asarray(moved(end)[1])).max() < 1e-4


def test_the_spacing_meters_the_liquid_for_its_swath():
    from agriuav_jax.mission.plan_params import nominal, scaled_masses

    plan, lanes = _small_plan()
    masses = np.asarray(plan.sortie.profile.masses)
    p = nominal(lanes)._replace(spacing=np.float32(3.0))  # 6 -> 9 m: 1.5 times the liquid
    out = np.asarray(scaled_masses(masses, lanes, p, dry=50.0))
    np.testing.assert_allclose(masses[0] - out, 1.5 * (masses[0] - masses), rtol=1e-5)
    assert out.min() >= 50.0


def test_headland_laps_ring_the_field_and_its_holes_half_a_spacing_in():
    """Issue 50 §1: lap i flies every ring of the field (the outer boundary and each hole)
    (i + 1/2) spacings inside it, outermost first, each ring closed and started nearest
    where the last one ended; the rows then start past the laps' strip, and the planned
    route flies the laps with the spray on before the first row."""
    from shapely.geometry import Point, Polygon

    from agriuav_jax.mission import FieldMission, headland_laps, rectangle_field
    from agriuav_jax.mission.spraying import plan_field
    from agriuav_jax.model.vehicle import load_vehicle

    field = rectangle_field(60.0, 40.0)  # 0..40 m north, 0..-60 m (east)
    laps = headland_laps(field, 6.0, 2)
    assert len(laps) == 2
    for i, ring in enumerate(laps):
        inset = (i + 0.5) * 6.0
        np.testing.assert_array_equal(ring[0], ring[-1])
        assert np.allclose(np.sort(np.unique(ring[:, 0])), [inset, 40.0 - inset])
        assert np.allclose(np.sort(np.unique(ring[:, 1])), [-60.0 + inset, -inset])
    assert np.linalg.norm(laps[1][0] - laps[0][-1]) == pytest.approx(6.0 * np.sqrt(2.0))
    pond = Polygon(field, [[(15, -25), (25, -25), (25, -35), (15, -35)]])
    rings = headland_laps(pond, 3.0, 1)
    assert len(rings) == 2  # around the boundary and around the hole
    hole = Polygon(rings[1])
    assert hole.contains(Point(20, -30)) and hole.area == pytest.approx(13.0**2)  # 10 m + 2 × 1.5 m
    with pytest.raises(ValueError, match="headland_passes must be an integer in"):
        headland_laps(field, 6.0, 11)
    mission = FieldMission(polygon=field, spacing=9.0, headland=9.0, headland_passes=1)
    plan = plan_field(load_vehicle("heavy-sprayer"), mission)
    assert plan.lead == 5 and plan.spray[:4].all() and not plan.spray[4]  # the lap, a transit
    np.testing.assert_allclose(plan.waypoints[5, :2], plan.rows[0, 0])
    assert np.min(np.abs(plan.rows[..., 0] - 20.0)) == pytest.approx(20.0 - 9.0)  # past the strip
    with pytest.raises(ValueError, match="headland must be headland_passes × spacing"):
        FieldMission(polygon=field, spacing=9.0, headland=4.5, headland_passes=1).check()
    with pytest.raises(ValueError, match="headland_passes must be an integer"):
        FieldMission(polygon=field, headland_passes=1.0).check()


def test_headland_laps_bring_the_edge_dose_to_the_interiors():
    """Issue 50 §7: in calm air, one headland lap brings the dose of the strip along the
    boundary to the interior's within the pattern's ripple (the interior's CV), where the
    same strip left unsprayed gets under a fifth of it; the whole field's mean dose comes
    to the target but for what the outer lap's tail lays beyond the boundary."""
    from agriuav_jax.flight import get_controller
    from agriuav_jax.gains.synthesis import synthesize
    from agriuav_jax.mission import rectangle_field
    from agriuav_jax.mission.spraying import FieldMission, fly_field
    from agriuav_jax.model.vehicle import load_vehicle

    v = load_vehicle("heavy-sprayer")
    gains = get_controller("paper-adaptive").seed(synthesize(v.params)[0], v.params)
    out = {}
    for laps in (0, 1):
        mission = FieldMission(polygon=rectangle_field(45.0, 36.0), spacing=9.0, headland=9.0,
                               headland_passes=laps)  # fmt: skip
        r = fly_field(v, gains, mission, cell=1.5)
        dose, strip = np.asarray(r.dose), r.field & ~r.interior
        out[laps] = (dose[strip].mean() / dose[r.interior].mean(), r.metrics)
    (bare, m0), (lapped, m1) = out[0], out[1]
    assert bare < 0.2
    assert abs(lapped - 1.0) < m1["cv"]
    assert m1["field_mean_vs_target"] > 0.9 > 0.6 > m0["field_mean_vs_target"]
    assert m1["field_under"] < 0.5 * m0["field_under"]
    assert m1["released_l"] > m0["released_l"]


def test_the_plan_parameters_move_the_rows_and_leave_the_headland_laps():
    """Issue 50 §1 with headland laps: the row offsets and the spacing move the rows and not
    the laps (only the height moves those), the transit from the laps into the first row
    blends into its shift at rest at both ends, and the moved route's waypoints are where
    the moved reference flies."""
    import jax
    import jax.numpy as jnp

    from agriuav_jax.mission import rectangle_field
    from agriuav_jax.mission.plan_params import PlanParams, lanes_of, moved_route, shifted
    from agriuav_jax.mission.spraying import FieldMission, plan_field
    from agriuav_jax.model.vehicle import load_vehicle

    mission = FieldMission(polygon=rectangle_field(30.0, 24.0), spacing=6.0, headland=6.0,
                           headland_passes=1)  # fmt: skip
    plan = plan_field(load_vehicle("heavy-sprayer"), mission)
    lanes = lanes_of(plan, mission)
    assert lanes.lead == 5 and lanes.rows == len(plan.rows) == 3
    assert list(lanes.row[:5]) == [-1] * 5 and list(lanes.crossing[:5]) == [False] * 4 + [True]
    p = PlanParams(jnp.array([1.0, -0.5, 0.25]), jnp.array(0.5), jnp.array(0.4))
    moved = shifted(plan.ref, lanes, p)
    t_lap = jnp.linspace(0.0, lanes.times[4], 57)  # the lap
    lap, ref = jax.vmap(moved)(t_lap)[0], jax.vmap(plan.ref)(t_lap)[0]
    np.testing.assert_allclose(np.asarray(lap - ref), np.tile([0.0, 0.0, 0.4], (57, 1)), atol=1e-6)
    for k in range(3):  # the middle of row k
        a, b = lanes.times[5 + 2 * k], lanes.times[6 + 2 * k]
        dp = np.asarray(moved(0.5 * (a + b))[0] - plan.ref(0.5 * (a + b))[0])
        want = float(p.offsets[k]) + 0.5 * (k - 1)
        np.testing.assert_allclose(dp, want * lanes.across + [0, 0, 0.4], atol=1e-6)
    transit = jnp.linspace(lanes.times[4], lanes.times[5], 32)[1:-1]  # off its knots
    dv = jax.vmap(jax.jacfwd(lambda s: moved(s)[0]))(transit)
    np.testing.assert_allclose(np.asarray(jax.vmap(moved)(transit)[1]), np.asarray(dv), atol=2e-4)
    for end in (lanes.times[4], lanes.times[5]):
        assert np.abs(np.asarray(moved(end)[1])).max() < 1e-4
    route = moved_route(plan, lanes, p)
    flown = np.asarray(jax.vmap(lambda s: moved(s)[0])(jnp.asarray(lanes.times)))
    np.testing.assert_allclose(route.waypoints, flown, atol=1e-5)


def test_a_lap_legs_shift_moves_that_leg_parallel_and_stretches_its_neighbours():
    """Issue 50 §1, the laps' own parameter: lap leg l shifted by δ along its left normal
    moves every point of that leg by δ n_l (its corners where the shifted line meets its
    unmoved neighbours'), its neighbours blend from that move to their far corners', the
    opposite leg stays; a uniform δ moves each leg's middle by δ n_l (the ring inset or
    outset); the moved reference's velocity is its position's derivative and it is at rest
    at the corners; the rows are left where they were."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from agriuav_jax.mission import rectangle_field
    from agriuav_jax.mission.plan_params import (
        PlanParams,
        lanes_of,
        lap_moves,
        nominal,
        shifted,
    )
    from agriuav_jax.mission.spraying import FieldMission, plan_field
    from agriuav_jax.model.vehicle import load_vehicle

    mission = FieldMission(polygon=rectangle_field(30.0, 24.0), spacing=6.0, headland=6.0,
                           headland_passes=1)  # fmt: skip
    plan = plan_field(load_vehicle("heavy-sprayer"), mission)
    lanes = lanes_of(plan, mission)
    assert lanes.laps == 4 and nominal(lanes).laps.shape == (4,)
    n = lanes.lap_normals
    np.testing.assert_allclose(np.abs(n @ n.T), np.array([[1, 0, 1, 0], [0, 1, 0, 1]] * 2),
                               atol=1e-12)  # a rectangle: each normal ⊥ its neighbours  # fmt: skip
    zero = jnp.zeros(3)

    def move(laps, t):
        p = PlanParams(zero, jnp.array(0.0), jnp.array(0.0), jnp.asarray(laps))
        return np.asarray(shifted(plan.ref, lanes, p)(t)[0] - plan.ref(t)[0])

    def along_leg(leg, u):  # a time a share u through lap leg `leg`
        return lanes.times[leg] + u * (lanes.times[leg + 1] - lanes.times[leg])

    d = 0.8
    for leg in range(4):
        laps = np.eye(4)[leg] * d
        for u in (0.0, 0.3, 1.0):
            np.testing.assert_allclose(move(laps, along_leg(leg, u))[:2], d * n[leg], atol=1e-6)
        np.testing.assert_allclose(move(laps, along_leg((leg + 2) % 4, 0.5)), 0.0, atol=1e-9)
        nxt = (leg + 1) % 4  # from the shared corner's move to its far corner's (none)
        np.testing.assert_allclose(move(laps, along_leg(nxt, 0.5))[:2], 0.5 * d * n[leg],
                                   atol=1e-6)  # fmt: skip
    for leg in range(4):
        np.testing.assert_allclose(move(np.full(4, d), along_leg(leg, 0.5))[:2], d * n[leg],
                                   atol=1e-6)  # fmt: skip
    p = PlanParams(zero, jnp.array(0.0), jnp.array(0.0), jnp.array([0.5, -0.3, 0.9, 0.2]))
    moved = shifted(plan.ref, lanes, p)
    t = jnp.linspace(lanes.times[0], lanes.times[4], 41)[1:-1]
    dv = jax.vmap(jax.jacfwd(lambda s: moved(s)[0]))(t)
    np.testing.assert_allclose(np.asarray(jax.vmap(moved)(t)[1]), np.asarray(dv), atol=2e-4)
    for corner in lanes.times[1:4]:
        assert np.abs(np.asarray(moved(corner)[1])).max() < 1e-4
    mid = 0.5 * (lanes.times[5] + lanes.times[6])  # the first row: not moved by the laps
    np.testing.assert_allclose(move(p.laps, mid), 0.0, atol=1e-9)
    # a lead-in hover at the first lap's start: held at rest where that corner moves, the
    # first leg's blend after it
    held = dataclasses.replace(mission, lead_in=10.0)
    plan_h = plan_field(load_vehicle("heavy-sprayer"), held)
    lanes_h = lanes_of(plan_h, held)
    moved_h = shifted(plan_h.ref, lanes_h, p)
    hover = jnp.linspace(lanes_h.times[1], lanes_h.departs[1], 9)
    pos, vel = (np.asarray(x) for x in jax.vmap(moved_h)(hover)[:2])
    start_move = np.asarray(lap_moves(lanes_h, p.laps))[1]
    np.testing.assert_allclose(pos - np.asarray(plan_h.ref(hover[0])[0]),
                               np.tile([*start_move, 0.0], (9, 1)), atol=1e-6)  # fmt: skip
    assert np.abs(vel).max() < 1e-9


def test_a_lead_in_hovers_at_the_first_rows_start_where_the_parameters_move_it():
    """``FieldMission.lead_in``: the route holds at the first row's start, the spray off,
    then flies as without; the plan's parameters move that hold with the first row (the
    vehicle starts where the moved route does, at rest), and the lanes' times carry it."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from agriuav_jax.mission import rectangle_field
    from agriuav_jax.mission.plan_params import PlanParams, lanes_of, moved_route, shifted
    from agriuav_jax.mission.spraying import FieldMission, plan_field
    from agriuav_jax.model.vehicle import load_vehicle

    v = load_vehicle("heavy-sprayer")
    base = FieldMission(polygon=rectangle_field(30.0, 24.0), spacing=6.0, headland=3.0)
    held = dataclasses.replace(base, lead_in=5.0)
    a, b = plan_field(v, base), plan_field(v, held)
    assert b.lead == 1 and not b.spray[0] and b.ref.duration == pytest.approx(a.ref.duration + 5)
    assert b.sortie.volume == pytest.approx(a.sortie.volume, rel=1e-6)
    lanes = lanes_of(b, held)
    assert lanes.times[2] == pytest.approx(5.0 + lanes_of(a, base).times[1])
    p = PlanParams(jnp.array([1.0, 0.0, 0.0, 0.0]), jnp.array(0.0), jnp.array(0.0))
    moved = shifted(b.ref, lanes, p)
    for t in (0.0, 2.5, 5.0):  # at rest at the first row's start, moved by its offset
        pos, vel, _ = moved(jnp.asarray(t))
        np.testing.assert_allclose(np.asarray(pos), b.waypoints[0] + lanes.across, atol=1e-6)
        assert np.abs(np.asarray(vel)).max() < 1e-9
    route = moved_route(b, lanes, p)
    flown = np.asarray(jax.vmap(lambda s: moved(s)[0])(jnp.asarray(lanes.times)))
    np.testing.assert_allclose(route.waypoints, flown, atol=1e-5)
    with pytest.raises(ValueError, match="FieldMission.lead_in must be in"):
        dataclasses.replace(base, lead_in=-1.0).check()
