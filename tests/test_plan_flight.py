"""Any plan flown as it is (issue 49 §1, §2): the heading its regions of interest and yaw
items ask, a waypoint's acceptance radius, MAVLink's ``null`` position, payload releases
stepping the mass, and ``agriuav simulate --plan`` with its per-leg and per-waypoint
metrics."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agriuav_jax.mission import fly_plan, plan_from_dict
from agriuav_jax.mission.plan import ACCEPTANCE_RADIUS, to_local
from agriuav_jax.mission.plan_flight import leg_metrics, plan_mass, plan_path
from agriuav_jax.model.vehicle import load_vehicle

HOME = [47.0, 8.0, 500.0]
#: About 11 m north of home per 1e-4 deg of latitude.
DLAT = 1e-4


def _item(command: int, params: list, frame: int = 3, jump: int = 1) -> dict:
    return {"type": "SimpleItem", "command": command, "params": params, "frame": frame,
            "autoContinue": True, "doJumpId": jump}  # fmt: skip


def _plan(*items) -> dict:
    return {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"version": 2, "plannedHomePosition": HOME, "items": list(items),
                        "hoverSpeed": 3.0, "cruiseSpeed": 10.0}}  # fmt: skip


TAKEOFF = _item(22, [0, 0, 0, None, None, None, 5])


def _wp(lat, lon, alt=5.0, hold=0.0, radius=0.0, yaw=None):
    return _item(16, [hold, radius, 0, yaw, lat, lon, alt])


def test_a_region_of_interest_sets_the_heading_towards_it_and_none_clears_it():
    east = _item(195, [0, 0, 0, 0, HOME[0], HOME[1] + 2e-3, 0])  # ~150 m east of home
    plan = plan_from_dict(_plan(
        TAKEOFF, east, _wp(HOME[0] + DLAT, HOME[1]), _item(197, [0] * 7),
        _wp(HOME[0] + 2 * DLAT, HOME[1]),
    ))  # fmt: skip
    w = plan.waypoints
    assert w[0].yaw is None  # the take-off, before the region of interest is set
    north, west = w[1].position[:2] - to_local(HOME, HOME[0], HOME[1] + 2e-3, 0.0)[:2]
    assert w[1].yaw == pytest.approx(np.degrees(np.arctan2(west, -north)) % 360.0, abs=1e-9)
    assert 90.0 < w[1].yaw < 180.0  # east and a little south of the waypoint north of home
    assert w[2].yaw is None  # DO_SET_ROI_NONE


def test_condition_yaw_is_absolute_or_relative_and_a_waypoint_gives_its_own():
    plan = plan_from_dict(_plan(
        TAKEOFF, _item(115, [30, 10, 1, 0, 0, 0, 0]), _wp(HOME[0] + DLAT, HOME[1]),
        _item(115, [50, 10, -1, 1, 0, 0, 0]), _wp(HOME[0] + 2 * DLAT, HOME[1]),
        _item(201, [0, 0, 0, 0, 0, 0, 0]), _wp(HOME[0] + 3 * DLAT, HOME[1], yaw=270.0),
    ))  # fmt: skip
    assert [w.yaw for w in plan.waypoints[1:]] == pytest.approx([30.0, 340.0, 270.0])


def test_bad_heading_items_are_refused_naming_the_item():
    cases = [
        (_item(115, [400, 0, 1, 0, 0, 0, 0]), "items[1].params[0] (angle) must lie in [0, 360]"),
        (_item(201, [1, 0, 0, 0, 0, 0, 0]), "items[1].params[0] (ROI mode) must be 0 (none) or 3"),
        (_item(195, [0, 0, 0, 0, 95.0, 8.0, 0]), "items[1].params[4:6][0] (latitude) must lie"),
    ]
    for item, message in cases:
        with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")
                           .replace("[", r"\[").replace("]", r"\]")):  # fmt: skip
            plan_from_dict(_plan(TAKEOFF, item, _wp(HOME[0] + DLAT, HOME[1])))


def test_a_waypoints_acceptance_radius_is_read_and_a_null_position_keeps_where_it_is():
    plan = plan_from_dict(_plan(
        TAKEOFF, _wp(HOME[0] + DLAT, HOME[1], radius=4.0), _wp(None, None, alt=12.0),
    ))  # fmt: skip
    w = plan.waypoints
    assert [x.radius for x in w] == [ACCEPTANCE_RADIUS, 4.0, ACCEPTANCE_RADIUS]
    np.testing.assert_allclose(w[2].position, [*w[1].position[:2], 12.0])  # climbs in place
    with pytest.raises(ValueError, match=r"items\[1\]\.params\[1\] \(acceptance radius\)"):
        plan_from_dict(_plan(TAKEOFF, _wp(HOME[0] + DLAT, HOME[1], radius=-1.0)))


def _delivery(action_item=None) -> dict:
    """Take off, fly ~11 m north, hold 2 s, release (DO_GRIPPER), wait 3 s, fly home."""
    release = action_item or _item(211, [1, 0, 0, 0, 0, 0, 0])
    return _plan(
        TAKEOFF, _wp(HOME[0] + DLAT, HOME[1], hold=2.0), release,
        _item(93, [3, -1, -1, -1, 0, 0, 0]), _wp(HOME[0], HOME[1]),
    )  # fmt: skip


def test_a_gripper_release_steps_the_mass_once_the_hold_before_it_is_over():
    plan = plan_from_dict(_delivery())
    w = plan.waypoints
    assert w[1].payload == ((2.0, -1, 2),) and w[1].hold == 5.0  # 2 s hold, then the 3 s delay
    path = plan_path(plan)
    profile, payload = plan_mass(plan, path, 1.121, 0.8, 3.0, (0.5, 5.0))
    t_release = path.arrivals[1] + 2.0
    assert payload == 0.8
    np.testing.assert_allclose(profile.times, [0.0, t_release, t_release])
    np.testing.assert_allclose(profile.masses, [1.921, 1.921, 1.121])
    # the default: the vehicle file's payload, its maximum take-off mass less the airframe
    _, default = plan_mass(plan, path, 1.121, None, 3.0, (0.5, 5.0))
    assert default == pytest.approx(3.0 - 1.121)
    with pytest.raises(ValueError, match=r"--payload 4 kg: 1 payload\(s\) on board make 5.121"):
        plan_mass(plan, path, 1.121, 4.0, 3.0, (0.5, 5.0))


def test_a_winch_delivers_or_loads_by_its_action_and_others_leave_the_mass():
    for action, change in (
        (4, ((2.0, -1, 2),)),
        (8, ((2.0, -1, 2),)),
        (9, ((2.0, 1, 2),)),
        (1, ()),
    ):
        plan = plan_from_dict(_delivery(_item(42600, [1, action, 5, 1, 0, 0, 0])))
        assert plan.waypoints[1].payload == change, action
    with pytest.raises(ValueError, match=r"items\[2\]\.params\[1\] \(winch action\) must be 0"):
        plan_from_dict(_delivery(_item(42600, [1, 12, 0, 0, 0, 0, 0])))
    with pytest.raises(ValueError, match=r"items\[2\]\.params\[1\] \(action\) must be 0 \(release"):
        plan_from_dict(_delivery(_item(211, [1, 2, 0, 0, 0, 0, 0])))


def test_the_reference_reaches_each_waypoint_at_its_arrival_and_holds_there():
    plan = plan_from_dict(_delivery())
    path = plan_path(plan)
    for k, w in enumerate(path.waypoints):
        for t in (path.arrivals[k], path.arrivals[k] + path.holds[k]):
            p, v, _ = path.ref(t)
            np.testing.assert_allclose(p, w, atol=1e-6)
            np.testing.assert_allclose(v, 0.0, atol=1e-6)
    # a perfect flight: no error on any leg, every waypoint met exactly
    import jax

    t = np.linspace(0.0, path.end, 2001)
    ref = np.asarray(jax.vmap(path.ref)(t)[0], float)  # one call, not 2001
    m = leg_metrics(t, ref, ref, path)
    assert max(leg["max_m"] for leg in m["legs"]) == 0.0
    assert m["max_closest_m"] < 1e-6 and m["reached"] == len(path.waypoints)


def test_a_release_in_flight_lifts_the_vehicle_by_its_size_and_every_waypoint_is_reached(
    lmi_gains,
):
    vehicle = load_vehicle("paper")
    plan = plan_from_dict(_delivery())
    lifts = []
    for payload in (0.5, 1.0):
        flight = fly_plan(vehicle, lmi_gains[0], plan, payload=payload, dt=2e-3, save_every=10)
        sol, path = flight.solution, flight.path
        t, mass = np.asarray(sol.t), np.asarray(sol.mass)
        t_release = path.arrivals[1] + 2.0
        np.testing.assert_allclose(mass[t < t_release - 0.1], 1.121 + payload, rtol=1e-6)
        np.testing.assert_allclose(mass[t > t_release + 0.1], 1.121, rtol=1e-6)
        assert not bool(sol.metrics.diverged)
        m = flight.metrics
        assert m["reached"] == len(path.waypoints)  # within 2 m of each
        assert m["waypoints"][1]["closest_m"] < 0.5  # met before the drop
        assert m["waypoints"][1]["hold_s"] == 5.0 and m["waypoints"][0]["hold_max_m"] is None
        assert [leg["to_item"] for leg in m["legs"]] == [1, 4]
        # at rest over the drop, the lighter vehicle climbs before the loop takes it back
        hold = (t > t_release) & (t < path.arrivals[1] + 5.0)
        z = np.asarray(sol.state)[hold, 2] - path.waypoints[1, 2]
        assert z[-1] < z.max()
        lifts.append(z.max())
        assert m["waypoints"][1]["hold_max_m"] >= z.max() - 1e-9  # the lift is in the hold
    assert 0.1 < lifts[0] < lifts[1] < ACCEPTANCE_RADIUS  # the bigger step, the bigger lift


def test_a_sprayer_refuses_a_payload_release(tmp_path):
    from agriuav_jax.mission.spraying import mission_of_plan

    path = tmp_path / "drop.plan"
    path.write_text(json.dumps(_delivery()))
    with pytest.raises(ValueError, match=r"items\[2\] releases or takes on a payload"):
        mission_of_plan(path)


def test_simulate_plan_writes_its_legs_and_waypoints_or_refuses_naming_the_item(tmp_path, capsys):
    from agriuav_jax.cli import main

    path = tmp_path / "drop.plan"
    path.write_text(json.dumps(_delivery()))
    out = tmp_path / "out"
    args = ["simulate", "--plan", str(path), "--payload", "0.5", "--dt", "0.002"]
    assert main([*args, "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["plan"]["payload_kg"] == 0.5
    assert m["plan"]["mass_breakpoints"]["masses_kg"] == pytest.approx([1.621, 1.621, 1.121])
    assert len(m["plan"]["waypoints"]) == 3 and len(m["plan"]["legs"]) == 2
    assert (out / "trajectory.npz").exists() and (out / "position.png").exists()
    bad = _delivery(_item(31000, [0] * 7))
    path.write_text(json.dumps(bad))
    out2 = tmp_path / "out2"
    assert main([*args, "--out", str(out2)]) == 2
    assert (
        "mission.items[2].command 31000 is not one this simulator flies" in capsys.readouterr().err
    )
    assert not out2.exists()
    assert main(["simulate", "--scenario", "constant", "--payload", "1", "--out", str(out2)]) == 2
    assert "--payload and --terrain go with --plan" in capsys.readouterr().err


def test_the_delivery_plan_in_tests_data_reads_as_its_sources_line_says(lmi_gains):
    """``tests/data/delivery.plan`` (tests/data/SOURCES.md): the docs' example, flown."""
    import pathlib

    from agriuav_jax.mission import read_plan

    plan = read_plan(pathlib.Path(__file__).parent / "data" / "delivery.plan")
    w = plan.waypoints
    assert [x.kind for x in w] == ["takeoff", "waypoint", "waypoint", "waypoint", "rtl", "land"]
    assert w[2].radius == 1.5 and w[2].hold == 8.0  # 3 s hold, then the 5 s delay
    assert w[2].payload == ((3.0, -1, 4),)  # the winch delivers after the 3 s hold
    assert w[1].yaw is not None and w[2].yaw == pytest.approx(w[1].yaw, abs=1e-5)  # one ROI
    assert w[3].yaw == 270.0 and w[3].speed == 3.0
    np.testing.assert_allclose(w[3].position, [*w[2].position[:2], 15.0], atol=1e-12)  # in place
    flight = fly_plan(load_vehicle("paper"), lmi_gains[0], plan, dt=2e-3)
    assert flight.payload == pytest.approx(3.0 - 1.121)
    assert flight.metrics["reached"] == len(flight.path.waypoints)
    assert not bool(flight.solution.metrics.diverged)
