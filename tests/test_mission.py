"""QGroundControl ``.plan`` files (agriuav_jax/mission/plan.py): positions in the local
North-West-Up frame against geodesics computed independently (pyproj's ``Geod``, WGS 84),
the speed and sprayer state carried along the items, a survey's fields, and every bad plan
refused naming the item and the field."""

from __future__ import annotations

import copy
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from pyproj import Geod

from agriuav_jax.mission import plan_from_dict, read_plan

HOME = (47.397742, 8.545594, 488.0)  # [deg, deg, m AMSL]
GEOD = Geod(ellps="WGS84")


def _at(north: float, east: float) -> tuple[float, float]:
    """(lat, lon) [deg] of the point ``north``, ``east`` [m] from home along geodesics."""
    lon, lat, _ = GEOD.fwd(HOME[1], HOME[0], 0.0, north)
    lon, lat, _ = GEOD.fwd(lon, lat, 90.0, east)
    return lat, lon


def _simple(command, params, frame=3):
    return {"type": "SimpleItem", "command": command, "frame": frame, "params": params,
            "autoContinue": True}  # fmt: skip


def _nav(command, north, east, alt, frame=3):
    lat, lon = _at(north, east)
    return _simple(command, [0, 0, 0, None, lat, lon, alt], frame)


def _survey(spacing=6.0, turnaround=5.0):
    corners = [_at(n, e) for n, e in ((20, 0), (20, 40), (80, 40), (80, 0))]
    visual = [_at(n, e) for n, e in ((20, -5), (20, 45), (26, 45), (26, -5))]
    items = [_nav(16, 20, -5, 3.0), _nav(16, 20, 45, 3.0), _nav(16, 26, 45, 3.0)]
    return {
        "type": "ComplexItem",
        "complexItemType": "survey",
        "version": 5,
        "angle": 90.0,
        "polygon": [list(c) for c in corners],
        "TransectStyleComplexItem": {
            "CameraCalc": {
                "AdjustedFootprintSide": spacing,
                "DistanceToSurface": 3.0,
                "CameraName": "Manual (no camera specs)",
                "version": 2,
            },
            "TurnAroundDistance": turnaround,
            "VisualTransectPoints": [list(p) for p in visual],
            "Items": items,
            "version": 2,
        },
    }


def _plan():
    items = [
        _simple(22, [0, 0, 0, None, None, None, 10.0]),  # take-off over home
        _simple(178, [1, 5.0, -1, 0, 0, 0, 0], frame=2),  # 5 m/s
        _simple(216, [1, 0, 0, 0, 0, 0, 0], frame=2),  # sprayer on
        _nav(16, 100.0, 0.0, 10.0),
        _nav(16, 100.0, 50.0, 500.0, frame=0),  # 500 m AMSL: 12 m above home
        _simple(183, [9, 1100, 0, 0, 0, 0, 0], frame=2),  # servo low: sprayer off
        _survey(),
        _simple(20, [0, 0, 0, 0, 0, 0, 0]),  # return to launch
    ]
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "QGroundControl",
        "mission": {
            "version": 2,
            "firmwareType": 12,
            "vehicleType": 2,
            "cruiseSpeed": 15,
            "hoverSpeed": 5,
            "plannedHomePosition": list(HOME),
            "items": items,
        },
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
    }


def test_a_plan_is_read_into_the_local_frame():
    plan = plan_from_dict(_plan())
    pos = plan.positions()
    kinds = [w.kind for w in plan.waypoints]
    assert kinds == ["takeoff", "waypoint", "waypoint"] + ["survey"] * 3 + ["rtl", "land"]
    # North-West-Up from home; a cm over 100 m (geodesics on the ellipsoid against PROJ's
    # topocentric chord at 10 m height: 1.6e-6 relative)
    np.testing.assert_allclose(pos[0], [0.0, 0.0, 10.0], atol=1e-6)
    np.testing.assert_allclose(pos[1], [100.0, 0.0, 10.0], atol=0.01)
    np.testing.assert_allclose(pos[2], [100.0, -50.0, 12.0], atol=0.01)
    np.testing.assert_allclose(pos[3], [20.0, 5.0, 3.0], atol=0.01)
    np.testing.assert_allclose(pos[-2], [0.0, 0.0, 3.0], atol=1e-12)  # home, survey height
    np.testing.assert_allclose(pos[-1], 0.0, atol=1e-12)
    # the speed and the sprayer in force on the way to each position
    assert [w.speed for w in plan.waypoints] == [None] + [5.0] * 7
    assert [w.spray for w in plan.waypoints] == [False, True, True] + [False] * 5
    assert [w.item for w in plan.waypoints] == [0, 3, 4, 6, 6, 6, 7, 7]
    (s,) = plan.surveys
    assert (s.spacing, s.turnaround, s.altitude, s.angle) == (6.0, 5.0, 3.0, 90.0)
    np.testing.assert_allclose(s.polygon, [[20, 0], [20, -40], [80, -40], [80, 0]], atol=0.01)
    np.testing.assert_allclose(s.transects[:2], [[20, 5], [20, -45]], atol=0.01)
    assert (plan.cruise_speed, plan.hover_speed, plan.home) == (15.0, 5.0, HOME)


def test_a_plan_file_is_read_and_a_broken_one_refused(tmp_path):
    path = tmp_path / "field.plan"
    path.write_text(json.dumps(_plan()))
    np.testing.assert_array_equal(read_plan(path).positions(), plan_from_dict(_plan()).positions())
    path.write_text(json.dumps(_plan())[:-40])
    with pytest.raises(ValueError, match="plan file .*field.plan is not valid JSON"):
        read_plan(path)
    with pytest.raises(ValueError, match="does not exist"):
        read_plan(tmp_path / "none.plan")


def _broken(change):
    data = copy.deepcopy(_plan())
    change(data)
    return data


def _survey_of(d):
    return d["mission"]["items"][6]


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d.update(fileType="Mission"), "fileType must be 'Plan'"),
        (lambda d: d["mission"].pop("plannedHomePosition"), "plannedHomePosition is missing"),
        (lambda d: d["mission"].update(items=[]), r"mission.items is empty"),
        (lambda d: d["mission"]["items"][3].update(command=999), r"items\[3\].command 999"),
        (lambda d: d["mission"]["items"][3]["params"].__setitem__(4, 91.0), r"items\[3\]"),
        (
            lambda d: d["mission"]["items"][3].update(frame=10),
            r"items\[3\].frame 10 \(above the terrain\) needs a terrain",
        ),
        (lambda d: d["mission"]["items"][3].update(frame=11), r"items\[3\].frame must be 3"),
        (lambda d: d["mission"]["items"][1]["params"].__setitem__(1, 0.0), r"items\[1\].params"),
        (lambda d: d["mission"]["items"][2]["params"].__setitem__(0, 2), "sprayer"),
        (
            lambda d: _survey_of(d)["TransectStyleComplexItem"]["CameraCalc"].update(
                AdjustedFootprintSide=0.0
            ),
            r"items\[6\].TransectStyleComplexItem.CameraCalc.AdjustedFootprintSide \(spacing\)",
        ),
        (lambda d: _survey_of(d).update(polygon=_survey_of(d)["polygon"][:2]), "3 corners"),
        (lambda d: _survey_of(d).update(complexItemType="CorridorScan"), "must be 'survey'"),
        (lambda d: d["mission"]["items"][3].update(params=[0, 0, 0]), "7 values"),
        (lambda d: d["mission"]["items"][3]["params"].__setitem__(6, "high"), "altitude"),
    ],
)
def test_a_bad_plan_is_refused_naming_the_item_and_the_field(change, message):
    with pytest.raises(ValueError, match=message):
        plan_from_dict(_broken(change))


# -- a field given directly ---------------------------------------------------------------------


def test_a_rectangles_rows_cover_it_edge_to_edge_back_and_forth():
    from agriuav_jax.mission import coverage_rows, rectangle_field

    field = rectangle_field(30.0, 60.0)  # 60 m north, 30 m east
    rows = coverage_rows(field, angle=0.0, spacing=6.0)
    # five rows along north, half a swath inside each edge, alternating direction
    assert rows.shape == (5, 2, 2)
    np.testing.assert_allclose(rows[:, 0, 1], [-3.0, -9.0, -15.0, -21.0, -27.0], atol=1e-9)
    np.testing.assert_allclose(rows[0], [[0.0, -3.0], [60.0, -3.0]], atol=1e-9)
    np.testing.assert_allclose(rows[1], [[60.0, -9.0], [0.0, -9.0]], atol=1e-9)
    # swath x length = the area
    length = np.linalg.norm(rows[:, 1] - rows[:, 0], axis=1).sum()
    assert length * 6.0 == pytest.approx(30.0 * 60.0)
    # a 3 m headland: the rows start and end 3 m inside, over the 24 m left across
    rows = coverage_rows(field, angle=0.0, spacing=6.0, headland=3.0)
    np.testing.assert_allclose(rows[:, 0, 1], [-6.0, -12.0, -18.0, -24.0], atol=1e-9)
    np.testing.assert_allclose(rows[0], [[3.0, -6.0], [57.0, -6.0]], atol=1e-9)
    # rows across (east-west, 90°): along -y
    rows = coverage_rows(field, angle=90.0, spacing=10.0)
    assert rows.shape == (6, 2, 2)
    np.testing.assert_allclose(rows[0], [[5.0, 0.0], [5.0, -30.0]], atol=1e-9)


def test_a_concave_fields_rows_split_at_its_notch_and_a_crossed_polygon_is_refused():
    from agriuav_jax.mission import coverage_rows

    # a U: 40 m wide, 40 m deep, a 20 × 20 m notch cut from its north side's middle
    u = [[0, 0], [40, 0], [40, -10], [20, -10], [20, -30], [40, -30], [40, -40], [0, -40]]
    rows = coverage_rows(u, angle=0.0, spacing=10.0)
    lengths = np.linalg.norm(rows[:, 1] - rows[:, 0], axis=1)
    # the rows at y = -5 and -35 run the whole 40 m; those at -15 and -25 stop at the notch
    assert sorted(np.round(lengths, 9)) == [20.0, 20.0, 40.0, 40.0]
    assert lengths.sum() * 10.0 == pytest.approx(40 * 40 - 20 * 20)
    bowtie = [[0, 0], [10, -10], [10, 0], [0, -10]]
    with pytest.raises(ValueError, match="field.polygon is not a simple polygon"):
        coverage_rows(bowtie, 0.0, 2.0)
    with pytest.raises(ValueError, match="field.spacing must be > 0"):
        coverage_rows(u, 0.0, 0.0)
    with pytest.raises(ValueError, match="headland 25.0 m leaves no field"):
        coverage_rows(u, 0.0, 5.0, headland=25.0)


def test_a_plans_survey_polygon_that_crosses_itself_is_refused():
    data = _plan()
    survey = data["mission"]["items"][6]
    p = survey["polygon"]
    survey["polygon"] = [p[0], p[2], p[1], p[3]]  # two edges cross
    with pytest.raises(ValueError, match=r"items\[6\].polygon is not a simple polygon"):
        plan_from_dict(data)


# -- a trajectory through the waypoints ----------------------------------------------------------

G = 9.81


def _sprayer_rows():
    """The heavy sprayer's mission shape: three 100 m rows 18 m apart at 2.5 m."""
    from agriuav_jax.mission import coverage_rows, rectangle_field

    rows = coverage_rows(rectangle_field(54.0, 100.0), angle=0.0, spacing=18.0)
    xy = rows.reshape(-1, 2)
    return np.concatenate([xy, np.full((len(xy), 1), 2.5)], axis=1)


def _assert_within_limits_and_continuous(ref, speed, accel, tilt_deg):
    """Speed, acceleration and the tilt the reference asks within their limits on a fine
    sampling; each piece ends where the next begins (position, velocity, acceleration)."""
    t = jnp.linspace(0.0, ref.duration + 2.0, 20001)
    p, v, a = jax.vmap(ref)(t)
    p, v, a = (np.asarray(x) for x in (p, v, a))
    assert np.max(np.linalg.norm(v, axis=1)) <= speed * (1 + 1e-9)
    assert np.max(np.linalg.norm(a, axis=1)) <= accel * (1 + 1e-9)
    # the tilt the reference asks: the thrust along (a_x, a_y, g + a_z)
    tilt = np.degrees(np.arctan2(np.linalg.norm(a[:, :2], axis=1), G + a[:, 2]))
    assert np.max(tilt) <= tilt_deg + 1e-9
    t0, p0, v0, a0, jk = (np.asarray(x) for x in (ref.t0, ref.p0, ref.v0, ref.a0, ref.j))
    for i in range(len(t0) - 1):
        d = t0[i + 1] - t0[i]
        end_p = p0[i] + v0[i] * d + a0[i] * d**2 / 2 + jk[i] * d**3 / 6
        end_v = v0[i] + a0[i] * d + jk[i] * d**2 / 2
        end_a = a0[i] + jk[i] * d
        np.testing.assert_allclose(end_p, p0[i + 1], atol=1e-7)
        np.testing.assert_allclose(end_v, v0[i + 1], atol=1e-9)
        np.testing.assert_allclose(end_a, a0[i + 1], atol=1e-9)
    return p, v, a


@pytest.mark.parametrize("tilt_deg", [30.0, 35.0])
def test_the_trajectory_stays_within_its_limits_and_is_continuous(tilt_deg):
    from agriuav_jax.mission import stop_and_turn

    pts = np.concatenate([[[0.0, 0.0, 0.0]], _sprayer_rows()])
    accel = G * np.tan(np.radians(tilt_deg))
    ref = stop_and_turn(pts, speed=7.0, accel=accel, jerk=4.0)
    _assert_within_limits_and_continuous(ref, 7.0, accel, tilt_deg)
    t0, p0, v0, a0 = (np.asarray(x) for x in (ref.t0, ref.p0, ref.v0, ref.a0))
    # it stops at every waypoint, and holds the last one
    at_rest = [t0[i] for i in range(len(t0)) if np.allclose(v0[i], 0) and np.allclose(a0[i], 0)]
    for q in pts[1:]:
        assert min(np.linalg.norm(np.asarray(ref(tt)[0]) - q) for tt in at_rest) < 1e-7
    np.testing.assert_allclose(np.asarray(ref(ref.duration + 100.0)[0]), pts[-1], atol=1e-9)
    # v and a are the derivatives of p (inside a piece)
    tt = jnp.asarray(0.5 * (t0[3] + t0[4]))
    np.testing.assert_allclose(jax.jacfwd(lambda s: ref(s)[0])(tt), ref(tt)[1], atol=1e-9)
    np.testing.assert_allclose(jax.jacfwd(lambda s: ref(s)[1])(tt), ref(tt)[2], atol=1e-9)


@pytest.mark.parametrize("tilt_deg", [30.0, 35.0])
def test_radius_turns_keep_flying_at_the_speed_the_radius_allows_within_the_limits(tilt_deg):
    """Issue 29 §3 / 30 §2: the rows end and start at v_turn = min(v, √(a r)) along the row,
    r half the spacing; the turn between them is one ruckig profile whose acceleration
    stays within the limit; p, v, a continuous; the sortie is shorter than stop-and-turn
    and sprays the same volume (rate · swath · distance, whatever the speed profile)."""
    from agriuav_jax.mission import Application, drain, fly, spray_pieces, turn_velocities

    pts = _sprayer_rows()  # rows of 100 m, 18 m apart: legs row, crossing, row, crossing, row
    spray = np.arange(len(pts) - 1) % 2 == 0
    accel = G * np.tan(np.radians(tilt_deg))
    limits = dict(speed=7.0, accel=accel, jerk=4.0)
    ref = fly(pts, spray=spray, turn="radius", **limits)
    _assert_within_limits_and_continuous(ref, 7.0, accel, tilt_deg)
    v_turn = min(7.0, np.sqrt(accel * 9.0))
    through = turn_velocities(pts, spray, 7.0, accel)
    assert np.all(through[[0, -1]] == 0.0)  # from rest, to rest
    for k in (1, 2, 3, 4):  # the row ends and starts next to a crossing, along their row
        row = pts[k] - pts[k - 1] if k % 2 else pts[k + 1] - pts[k]
        np.testing.assert_allclose(through[k], v_turn * row / np.linalg.norm(row), atol=1e-12)
    # the reference passes each of them at that velocity
    t0, p0, v0 = (np.asarray(x) for x in (ref.t0, ref.p0, ref.v0))
    for k in (1, 2, 3, 4):
        i = int(np.argmin(np.linalg.norm(p0 - pts[k], axis=1)))
        np.testing.assert_allclose(p0[i], pts[k], atol=1e-9)
        np.testing.assert_allclose(v0[i], through[k], atol=1e-9)
    stop = fly(pts, **limits)
    assert ref.duration < stop.duration - 4.0  # four stops fewer
    app = Application(rate=20.0, swath=18.0)
    on = spray_pieces(pts, spray, turn="radius", **limits)
    wet = drain(ref, on, app, liquid=40.0, dry_mass=50.0)
    assert wet.volume == pytest.approx(20.0 * 18.0 * 300.0 / 1e4, rel=1e-6)
    with pytest.raises(ValueError, match="turn must be one of"):
        fly(pts, spray=spray, turn="loop", **limits)
    with pytest.raises(ValueError, match="needs the spray flags"):
        fly(pts, turn="radius", **limits)


def test_each_leg_is_flown_within_its_own_speed():
    """``speed`` per leg (a plan's DO_CHANGE_SPEED): each leg within its own limit, a long
    one reaching it; a radius turn within the two rows' and the crossing's; one speed per
    leg, all equal, is the single speed bit for bit; a bad one is refused naming it."""
    from agriuav_jax.mission import TURNS, fly, turn_velocities

    pts = _sprayer_rows()  # row, crossing, row, crossing, row (100 m rows, 18 m apart)
    spray = np.arange(len(pts) - 1) % 2 == 0
    accel = G * np.tan(np.radians(35.0))
    legs = np.array([7.0, 7.0, 4.0, 7.0, 6.0])
    for turn in TURNS:
        ref = fly(pts, legs, accel, 4.0, spray=spray, turn=turn)
        t = jnp.linspace(0.0, ref.duration, 40001)
        p, v, _ = (np.asarray(x) for x in jax.vmap(ref)(t))
        speed = np.linalg.norm(v, axis=1)
        for k in (0, 2, 4):  # each row: its own limit, reached mid-row
            mid = (np.abs(p[:, 1] - pts[k, 1]) < 1e-9) & (
                np.abs(p[:, 0] - 0.5 * (pts[k, 0] + pts[k + 1, 0])) < 30.0
            )
            assert mid.any() and np.max(speed[mid]) == pytest.approx(legs[k], abs=1e-6)
        same = fly(pts, np.full(5, 7.0), accel, 4.0, spray=spray, turn=turn)
        one = fly(pts, 7.0, accel, 4.0, spray=spray, turn=turn)
        for a, b in zip(jax.tree.leaves(same), jax.tree.leaves(one), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    through = turn_velocities(pts, spray, legs, accel)
    v_turn = min(4.0, np.sqrt(accel * 9.0))  # both turns touch the 4 m/s row
    np.testing.assert_allclose(np.linalg.norm(through[1:5], axis=1), v_turn, rtol=1e-12)
    with pytest.raises(ValueError, match=r"speed needs a number or one per leg \(5,\)"):
        fly(pts, [7.0, 7.0], accel, 4.0)
    with pytest.raises(ValueError, match="speed must be > 0 on every leg"):
        fly(pts, [7.0, 0.0, 7.0, 7.0, 7.0], accel, 4.0)


def test_missions_of_one_capacity_share_one_compiled_program():
    from agriuav_jax.mission import stop_and_turn

    pts = _sprayer_rows()
    a = stop_and_turn(pts[:3], 7.0, 5.0, 4.0, capacity=64)
    b = stop_and_turn(pts, 7.0, 5.0, 4.0, capacity=64)
    f = jax.jit(lambda ref, t: ref(t)[0])
    f(a, 1.0), f(b, 1.0)
    assert f._cache_size() == 1
    np.testing.assert_allclose(np.asarray(f(b, b.duration + 1.0)), pts[-1], atol=1e-9)
    with pytest.raises(ValueError, match="capacity 4 is below"):
        stop_and_turn(pts, 7.0, 5.0, 4.0, capacity=4)
    with pytest.raises(ValueError, match="jerk must be > 0"):
        stop_and_turn(pts, 7.0, 5.0, 0.0)


def test_a_rollout_follows_the_trajectory_and_a_second_mission_reuses_its_program(lmi_gains):
    """The trajectory is a reference like any (SPEC §5): a rollout follows it, and a second
    mission of the same capacity runs in the same compiled rollout (the pieces are leaves)."""
    import agriuav_jax as ag
    from agriuav_jax.mission import stop_and_turn
    from agriuav_jax.sim.rollout import _simulate

    pts = np.array([[0.0, 0.0, 1.0], [3.0, 0.0, 1.0], [3.0, -2.0, 1.0], [0.0, -2.0, 1.0]])
    cfg = ag.SimConfig(T=1.0)
    prof, gains = ag.scenario("constant"), lmi_gains[0]
    first = stop_and_turn(pts[:3], 1.0, 2.0, 2.0, capacity=32)
    sol = ag.simulate(ag.UAVParams(), gains, prof, first, config=cfg)
    assert not bool(sol.metrics.diverged)
    np.testing.assert_allclose(np.asarray(sol.ref[-1]), np.asarray(first(1.0)[0]), atol=1e-12)
    compiled = _simulate._cache_size()
    second = stop_and_turn(pts, 1.0, 2.0, 2.0, capacity=32)
    ag.simulate(ag.UAVParams(), gains, prof, second, config=cfg)
    assert _simulate._cache_size() == compiled


# --- the tank drains while it sprays (issue 30 §3) -------------------------------------

_LIMITS = dict(speed=7.0, accel=9.81 * np.tan(np.radians(25.0)), jerk=10.0)


def _rows(n_rows=3, length=100.0, spacing=9.0):
    """A lawnmower of ``n_rows`` rows along north, ``spacing`` apart: waypoints and the
    spray per leg (on along the rows, off in the crossings)."""
    pts, spray = [], []
    for r in range(n_rows):
        a, b = (0.0, length) if r % 2 == 0 else (length, 0.0)
        pts += [[a, -r * spacing, 2.5], [b, -r * spacing, 2.5]]
    spray = [k % 2 == 0 for k in range(len(pts) - 1)]  # row, crossing, row, ...
    return np.asarray(pts), np.asarray(spray)


def test_a_sortie_sprays_the_rate_over_the_rows_and_nothing_in_the_turns():
    """Uncapped, the volume is rate · swath · distance / 10⁴ whatever the speed profile;
    while cruising the mass falls at ρ q with q ∝ speed; the crossings drain nothing."""
    from agriuav_jax.mission import Application, drain, spray_pieces, stop_and_turn

    pts, spray = _rows()
    ref = stop_and_turn(pts, **_LIMITS)
    on = spray_pieces(pts, spray, **_LIMITS)
    app = Application(rate=20.0, swath=9.0, density=1.1)
    s = drain(ref, on, app, liquid=40.0, dry_mass=50.0)
    expected = 20.0 * 9.0 * 300.0 / 1e4  # 3 rows of 100 m: 0.54 L
    assert not s.dry and s.end == pytest.approx(ref.duration)
    assert s.volume == pytest.approx(expected, rel=1e-6)
    assert s.sprayed_area == pytest.approx(2700.0, rel=1e-6) and s.remaining_area < 1e-6
    assert s.capped == 0.0
    t, m = np.asarray(s.profile.times), np.asarray(s.profile.masses)
    assert m[0] == pytest.approx(50.0 + 1.1 * 40.0) and np.all(np.diff(m) <= 1e-15)
    assert m[-1] == pytest.approx(50.0 + 1.1 * (40.0 - expected), rel=1e-9)
    # the mass rate mid-row, at cruise speed: ρ · rate · swath · v / 10⁴
    p, v, _ = jax.vmap(ref)(jnp.asarray(t))
    speed = np.linalg.norm(np.asarray(v), axis=1)
    cruise = np.flatnonzero((speed > 6.999) & (np.abs(np.asarray(p)[:, 1]) < 1e-9))
    rate = -np.diff(m)[cruise[:-1]] / np.diff(t)[cruise[:-1]]
    np.testing.assert_allclose(rate, 1.1 * 20.0 * 9.0 * 7.0 / 1e4, rtol=1e-6)
    # nothing leaves the tank on the crossing between rows 1 and 2 (y from 0 to -9 m)
    crossing = (np.abs(np.asarray(p)[:, 0] - 100.0) < 1e-9) & (np.asarray(p)[:, 1] < -1e-6)
    crossing &= np.asarray(p)[:, 1] > -9.0 + 1e-6
    assert crossing.sum() > 3 and np.ptp(m[crossing]) == 0.0


def test_a_refill_at_a_hold_fills_the_tank_and_a_tank_empty_before_it_sprays_nothing():
    """``drain(refills=...)``: a hold of 30 s at the end of row 1 (``fly(dwell=...)``),
    the tank refilled there. 1 L (55.6 m of a 100 m row at 20 L/ha over 9 m) runs dry in
    row 1 and sprays nothing until the hold; refilled to 4 L it sprays rows 2 and 3 whole
    (3.6 L)."""
    from agriuav_jax.mission import Application, drain, fly, spray_pieces

    pts, spray = _rows()
    dwell = np.zeros(len(pts))
    dwell[1] = 30.0  # at the end of row 1
    ref = fly(pts, dwell=dwell, **_LIMITS)
    on = spray_pieces(pts, spray, dwell=dwell, **_LIMITS)
    t0 = np.asarray(ref.t0)
    hold = int(np.flatnonzero(np.isclose(np.diff(t0), 30.0))[0])
    np.testing.assert_allclose(np.asarray(ref.p0)[hold], pts[1], atol=1e-12)
    app = Application(rate=20.0, swath=9.0)
    s = drain(ref, on, app, liquid=1.0, dry_mass=50.0, refills=(t0[hold],), refill_liquid=4.0)
    per_m = 20.0 * 9.0 / 1e4  # [L/m]
    assert s.sorties == 2 and not s.dry
    assert s.volume == pytest.approx(1.0 + 200.0 * per_m, rel=1e-6)
    assert s.sprayed_area == pytest.approx(9.0 * (1.0 / per_m + 200.0), rel=1e-6)
    assert s.remaining_area == pytest.approx(9.0 * (100.0 - 1.0 / per_m), rel=1e-5)
    t, m = np.asarray(s.profile.times), np.asarray(s.profile.masses)
    i = int(np.flatnonzero(np.diff(m) > 0)[0])
    assert t[i] == t[i + 1] == pytest.approx(t0[hold]) and m[i] == 50.0 and m[i + 1] == 54.0
    with pytest.raises(ValueError, match="piece boundaries"):
        drain(ref, on, app, liquid=0.1, dry_mass=50.0, refills=(t0[hold] + 0.1,))
    with pytest.raises(ValueError, match="dwell needs one time per waypoint"):
        fly(pts, dwell=dwell[:-1], **_LIMITS)


def test_a_small_tank_runs_dry_and_reports_what_is_left():
    from agriuav_jax.mission import Application, drain, spray_pieces, stop_and_turn

    pts, spray = _rows()
    ref, on = stop_and_turn(pts, **_LIMITS), spray_pieces(pts, spray, **_LIMITS)
    app = Application(rate=20.0, swath=9.0)
    per_metre = 20.0 * 9.0 / 1e4  # L/m
    s = drain(ref, on, app, liquid=150.0 * per_metre, dry_mass=50.0)  # half of the rows
    assert s.dry and s.end < ref.duration
    assert s.sprayed_area == pytest.approx(1350.0, rel=1e-4)
    assert s.remaining_area == pytest.approx(1350.0, rel=1e-4)
    assert float(s.profile.masses[-1]) == pytest.approx(50.0)
    assert float(s.profile.times[-1]) == s.end
    # it runs dry half-way along the second row (x = 50 m, flown from x = 100 m)
    p, _, _ = ref(s.end)
    np.testing.assert_allclose(np.asarray(p)[:2], [50.0, -9.0], atol=0.05)


def test_a_pump_too_small_for_the_speed_caps_the_flow_and_says_so():
    from agriuav_jax.mission import Application, drain, spray_pieces, stop_and_turn

    pts, spray = _rows(n_rows=1)
    ref, on = stop_and_turn(pts, **_LIMITS), spray_pieces(pts, spray, **_LIMITS)
    # at 7 m/s the row asks 20 · 9 · 7 / 10⁴ L/s = 7.56 L/min; the pump gives 3.78 (3.5 m/s)
    s = drain(ref, on, Application(rate=20.0, swath=9.0, max_flow=3.78), 40.0, 50.0)
    full = drain(ref, on, Application(rate=20.0, swath=9.0), 40.0, 50.0)
    assert 0.5 < s.capped < 1.0 and full.capped == 0.0
    assert s.volume < full.volume and s.sprayed_area == pytest.approx(full.sprayed_area)


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"rate": 0.0}, r"spray\.rate must be > 0"),
        ({"swath": -1.0}, r"spray\.swath must be > 0"),
        ({"max_flow": "lots"}, r"spray\.max_flow"),
    ],
)
def test_a_bad_application_is_refused_naming_the_field(kw, message):
    from agriuav_jax.mission import Application

    with pytest.raises(ValueError, match=message):
        Application(**{"rate": 20.0, "swath": 9.0, **kw})


def test_a_sortie_refuses_an_empty_tank_and_flags_of_the_wrong_length():
    from agriuav_jax.mission import Application, drain, spray_pieces, stop_and_turn

    pts, spray = _rows(n_rows=1)
    ref, on = stop_and_turn(pts, **_LIMITS), spray_pieces(pts, spray, **_LIMITS)
    app = Application(rate=20.0, swath=9.0)
    with pytest.raises(ValueError, match="liquid must be > 0"):
        drain(ref, on, app, 0.0, 50.0)
    with pytest.raises(ValueError, match="one flag per piece"):
        drain(ref, on[:-1], app, 10.0, 50.0)
    with pytest.raises(ValueError, match="one flag per leg"):
        spray_pieces(pts, [True, False], **_LIMITS)


def test_a_hold_hours_into_a_mission_keeps_its_exact_time_on_the_host():
    """A refill hold 1.4 h into a mission starts and ends where the planner put it (the
    reference keeps its piece times in float64 on the host, whatever JAX's precision:
    float32's step at 5 000 s is 0.5 ms, at 16 000 s 2 ms: a 55 ha field lost its refills)."""
    from agriuav_jax.mission import fly
    from agriuav_jax.mission.trajectory import arrivals

    pts = np.array([[0.0, 0.0, 3.0], [50_000.0, 0.0, 3.0], [0.0, 0.0, 3.0]])
    dwell = np.array([0.0, 120.0, 0.0])
    ref = fly(pts, 10.0, 3.0, 4.0, dwell=dwell)
    t0 = np.asarray(ref.t0)
    assert t0.dtype == np.float64
    arrive = arrivals(pts, 10.0, 3.0, 4.0, dwell=dwell)
    k = int(np.flatnonzero(np.isclose(t0, arrive[1], rtol=0.0, atol=1e-9))[0])
    assert arrive[1] > 5000.0 and t0[k + 1] - t0[k] == pytest.approx(120.0, abs=1e-9)
    p, v, _ = ref(arrive[1] + 60.0)
    np.testing.assert_allclose(np.asarray(v), 0.0, atol=1e-3)
