"""The plan optimised through the differentiable sortie (issue 50 §1, §2): the loss's
gradient in the plan's parameters against central finite differences, and Adam steps that
lower it within the bounds."""

from __future__ import annotations

import re

import jax.numpy as jnp
import numpy as np
import pytest

from agriuav_jax.field.conditions import conditions_from_dict
from agriuav_jax.flight import get_controller
from agriuav_jax.gains.synthesis import synthesize
from agriuav_jax.mission import rectangle_field
from agriuav_jax.mission.spraying import FieldMission
from agriuav_jax.model.vehicle import load_vehicle
from agriuav_jax.tuning.plan_task import Forecast, PlanBounds, PlanProblem, warm_start


@pytest.fixture(scope="module")
def problem():
    """A 30 × 20 m field, four rows 6 m apart, on the heavy sprayer in a 3 m/s wind blowing
    east (across the rows' north-south track), at 2 ms."""
    v = load_vehicle("heavy-sprayer")
    gains = get_controller("paper-adaptive").seed(synthesize(v.params)[0], v.params)
    mission = FieldMission(polygon=rectangle_field(30.0, 20.0), headland=2.0, spacing=6.0)
    wind = conditions_from_dict({"wind": {"mean": [3.0, 0.0, 0.0]}})
    bounds = PlanBounds(offset=2.0, spacing=(-1.0, 1.0), height=(-0.5, 0.5))
    return PlanProblem(v, gains, mission, wind, Forecast(speed=3.0, towards=90.0), bounds=bounds,
                       dt=2e-3)  # fmt: skip


@pytest.fixture(scope="module")
def lapped():
    """The same field flown with one headland lap (headland 6 m: three rows 6 m apart
    inside it), so that the laps' own parameter is in the gradient too, and the row ends'
    cuts."""
    v = load_vehicle("heavy-sprayer")
    gains = get_controller("paper-adaptive").seed(synthesize(v.params)[0], v.params)
    mission = FieldMission(polygon=rectangle_field(30.0, 20.0), headland=6.0, spacing=6.0,
                           headland_passes=1)  # fmt: skip
    wind = conditions_from_dict({"wind": {"mean": [3.0, 0.0, 0.0]}})
    bounds = PlanBounds(offset=2.0, spacing=(-1.0, 1.0), height=(-0.5, 0.5))
    return PlanProblem(v, gains, mission, wind, Forecast(speed=3.0, towards=90.0), bounds=bounds,
                       dt=2e-3, row_ends=True)  # fmt: skip


def test_the_loss_gradient_in_the_plan_matches_finite_differences(lapped):
    """Each parameter's derivative (a row's offset, the spacing, the height, a lap leg's
    shift, a row end's cut at either end) against central differences, on the field with a
    headland lap (the loss over the whole field), every row's ends cut by 1 m (a cut of 0
    is at its bound: the cuts only shorten the sprayed line)."""
    problem = lapped
    draws = problem.draws(0, 1)
    assert problem.start.ends.shape == (3, 2) and not np.any(problem.start.ends)
    p = problem.start._replace(ends=jnp.ones((3, 2), jnp.float32))
    _, grad = problem.value_and_grad(p, draws)
    h = 0.1  # [m]: float32 rollouts, a loss of order 1

    def fd(replace):
        return (problem.value(replace(h), draws) - problem.value(replace(-h), draws)) / (2 * h)

    assert p.laps.shape == (4,) and p.offsets.shape == (3,)
    cases = [
        (grad.offsets[1], lambda x: p._replace(offsets=p.offsets.at[1].set(x))),
        (grad.spacing, lambda x: p._replace(spacing=jnp.float32(x))),
        (grad.height, lambda x: p._replace(height=jnp.float32(x))),
        (grad.laps[1], lambda x: p._replace(laps=p.laps.at[1].set(x))),
        (grad.ends[1, 0], lambda x: p._replace(ends=p.ends.at[1, 0].add(x))),
        (grad.ends[0, 1], lambda x: p._replace(ends=p.ends.at[0, 1].add(x))),
    ]
    for analytic, replace in cases:
        assert float(analytic) == pytest.approx(fd(replace), rel=0.03, abs=1e-3)
    assert np.all(np.asarray(grad.offsets) != 0.0)  # every row's offset moves the deposit
    assert np.all(np.asarray(grad.laps) != 0.0)  # and every lap leg's shift
    assert np.all(np.asarray(grad.ends) != 0.0)  # and every row end's cut
    p = problem.start
    # the optimiser's warm start: the best corner of a 2 × 2 spacing × height grid
    start = warm_start(problem, draws, 2)
    b = problem.bounds
    corners = [p._replace(spacing=jnp.float32(ds), height=jnp.float32(dh))
               for ds in b.spacing for dh in b.height]  # fmt: skip
    assert problem.value(start, draws) == pytest.approx(
        min(problem.value(c, draws) for c in corners), rel=1e-6
    )
    assert float(start.spacing) in b.spacing and float(start.height) in b.height
    thumb = warm_start(problem, draws, 1)  # no grid: the rule of thumb itself
    assert all(not np.any(np.asarray(x)) for x in thumb)


def test_the_row_offsets_move_the_deposit_by_the_offset(problem):
    """Issue 50 §7, analytic: the flight is the same in a shifted frame (a uniform wind, the
    same noise), so every row moved by d across the track moves the deposit's centroid by
    d along ``across`` and nothing along the track, the liquid unchanged; one row of K
    moved by d moves it by d / K (the rows are of one length and one flow)."""
    draws = problem.draws(0, 1)
    p = problem.start
    xy = problem.setup.grid.centres().reshape(-1, 2)
    across = np.asarray(problem.lanes.across[:2])
    along = np.array([-across[1], across[0]])
    base = problem.mean_dose(p, draws).reshape(-1)

    def moved(offsets):
        dose = problem.mean_dose(p._replace(offsets=jnp.asarray(offsets, p.offsets.dtype)), draws)
        dose = dose.reshape(-1)
        assert dose.sum() == pytest.approx(base.sum(), rel=1e-5)  # nothing lost off the grid
        return (dose @ xy - base @ xy) / base.sum()  # the centroid's move (2,) [m]

    K = p.offsets.size
    for d in (1.0, -0.7):
        shift = moved(np.full(K, d))
        assert shift @ across == pytest.approx(d, abs=1e-3)
        assert shift @ along == pytest.approx(0.0, abs=1e-3)
    one = moved(np.eye(K)[1] * 1.0)
    assert one @ across == pytest.approx(1.0 / K, abs=0.01)
    assert one @ along == pytest.approx(0.0, abs=1e-3)
    # the row ends' cuts: row 1's start cut by b keeps c b of liquid [L] in the tank (c its
    # release per metre), and the whole row cut keeps c L; what they keep would have landed
    # on that row (the same flight, the pump off there): across the track where the whole
    # row's liquid lands (the crosswind drifts both alike; the cross-track error where the
    # crossing ends), and along it centred b / 2 from the row's start less the tracking's
    # lag (the heavy sprayer accelerating from rest)
    lanes = problem.lanes
    c, length = lanes.row_release[1], lanes.row_length[1]
    start = problem.setup.plan.waypoints[lanes.lead + 2, :2]  # row 1's leg: its start
    u = (problem.setup.plan.waypoints[lanes.lead + 3, :2] - start) / length

    def kept(b):  # the liquid [L] per cell the cut keeps, and its centroid (2,) [m]
        cut = problem.mean_dose(p._replace(ends=jnp.zeros((K, 2)).at[1, 0].set(b)), draws)
        liquid = (base - cut.reshape(-1)) * problem.setup.grid.cell**2 / 1e4
        return liquid.sum(), liquid @ xy / liquid.sum()

    (part, at), (whole, row) = kept(3.0), kept(length + 5.0)  # a cut past the row: clipped
    assert part == pytest.approx(c * 3.0, rel=2e-3) and whole == pytest.approx(c * length, rel=2e-3)
    assert (at - row) @ across == pytest.approx(0.0, abs=0.3)  # the crossing's end: 0.2 m
    assert 0.0 < (at - start) @ u < 1.5  # measured 0.4 m: b / 2 less a lag of 1.1 m
    # the one-program judgement's loss is the training loss's (another program)
    loss, metrics, _ = problem.judge(p, draws)
    assert loss == pytest.approx(problem.value(p, draws), rel=1e-6)
    assert metrics["cv"].shape == (1,) and not metrics["diverged"].any()


def test_agriuav_plan_lowers_the_loss_within_its_bounds_and_writes_the_job(tmp_path, capsys):
    """``agriuav plan`` end to end on the small field in a forecast wind (ideal sensing:
    a quick compile): Adam on common draws lowers the training loss, the parameters stay
    within the bounds, the held-out report covers both plans and the job is written back
    as a QGroundControl plan whose rows are the moved ones. With the row search and a time
    limit of 0.9 × the rule of thumb's four rows, 3 rows are flown and 4 and 5 refused."""
    import json

    from agriuav_jax.cli import main
    from agriuav_jax.mission import read_plan

    windy = tmp_path / "windy.toml"
    windy.write_text("[wind]\nmean = [3.0, 0.0, 0.0]\n")
    out = tmp_path / "plan"
    argv = ["plan", "--field", "30x20", "--headland", "2", "--spacing", "6", "--wind", "3@90",
            "--conditions", str(windy), "--steps", "2", "--n", "1", "--heldout", "2",
            "--max-offset", "1.5", "--home", "47.0,8.0", "--lr", "0.3", "--warm-start", "0",
            "--rows-search", "1", "--time-max", "0.9", "--row-ends", "1",
            "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    assert "3 rows at 7 m/s along 0° (the search's pick)" in capsys.readouterr().out
    report = json.loads((out / "report.json").read_text())
    search = report["rows_search"]
    assert [r["rows"] for r in search] == [3, 4, 5]
    assert [r["chosen"] for r in search] == [True, False, False]
    assert all("over the limit" in r["refused"] for r in search[1:])
    limit = 0.9 * report["time_s"]["rule of thumb"]
    assert search[0]["time_s"] <= limit < min(r["time_s"] for r in search[1:])
    assert report["time_s"]["optimised"] == search[0]["time_s"]
    chosen = report["heldout"]["optimised"]["cv"]["mean"]
    assert search[0]["heldout_cv_mean"] == pytest.approx(chosen)
    assert (out / "front.png").exists() and (out / "front.csv").read_text().startswith("rows,")
    losses = [h["loss"] for h in report["history"]]
    assert len(losses) == 3 and min(losses[1:]) < losses[0]
    assert set(report["heldout"]) == {"rule of thumb", "optimised"}
    assert report["dt_s"] == 1e-3  # no loop rates in these conditions: the paper's step
    assert report["accel_peak_m_s2"] <= report["accel_limit_m_s2"] * (1 + 1e-4)
    plan = json.loads((out / "plan.json").read_text())
    assert max(abs(x) for x in plan["offsets_m"]) <= 1.5
    assert -3.0 <= plan["spacing_change_m"] <= 3.0 and -1.0 <= plan["height_change_m"] <= 1.5
    assert plan["angle_deg"] == 0.0 and plan["speed_m_s"] == 7.0  # across the wind; [spray]
    cuts = np.asarray(plan["row_ends_m"])  # (K, 2): the spray's on and off points' cuts
    assert cuts.shape == (3, 2) and np.all((cuts >= 0.0) & (cuts <= 1.0))
    rows = np.asarray(plan["rows"])  # the sprayed lines: each row less its two cuts
    length = np.linalg.norm(rows[:, 1] - rows[:, 0], axis=1) + cuts.sum(axis=1)
    assert np.ptp(length) < 1e-4 and length[0] > 10.0  # the rectangle's rows: one length
    flown = read_plan(out / "mission.plan").positions()  # the moved rows, then home and land
    moved = np.asarray(plan["waypoints"])
    np.testing.assert_allclose(flown[: len(moved)], moved, atol=0.01)
    assert (out / "plan.png").exists() and (out / "history.csv").exists()


def test_the_moved_route_asks_no_more_acceleration_than_the_trajectory_allows(problem):
    """The tilt the turns ask stays within the trajectory's limit (issue 50 §1): the route
    is planned at ``accel − reserve`` (2 of 3 m/s²); each crossing's blend adds exactly
    ``(10/√3) |Δ| / T²`` (sampled: the moved reference's acceleration less the route's);
    a step that would add more is cut back along its segment to where the largest blend is
    the reserve, and the moved route's acceleration then stays within 3 m/s²."""
    import dataclasses

    import jax

    from agriuav_jax.mission.plan_params import blend_peaks, nominal, shifted

    lanes, plan = problem.lanes, problem.setup.plan
    assert problem.mission.accel == 3.0 and problem.bounds.accel_reserve == 1.0
    assert problem.peak_accel(problem.start) == pytest.approx(2.0, rel=1e-3)  # the route's
    K = lanes.rows
    zigzag = problem.start._replace(offsets=jnp.asarray([2.0, -2.0, 2.0, -2.0][:K]))
    peaks = np.asarray(blend_peaks(lanes, zigzag))
    j = int(np.flatnonzero(lanes.crossing)[0])  # the first crossing: |Δ| = 4 m
    t = jnp.linspace(lanes.times[j], lanes.times[j + 1], 4001)
    moved = jax.vmap(lambda s: shifted(plan.ref, lanes, zigzag)(s)[2])(t)
    added = np.linalg.norm(np.asarray(moved - jax.vmap(lambda s: plan.ref(s)[2])(t))[:, :2], axis=1)
    assert peaks[j] == pytest.approx(added.max(), rel=1e-4)
    assert peaks[j] > 1.0 and not problem.feasible(zigzag)  # 4 m in a 4.8 s crossing
    cut = problem.project(zigzag)  # back along the segment from the route as planned
    np.testing.assert_allclose(np.asarray(cut.offsets) / np.asarray(zigzag.offsets),
                               float(cut.offsets[0] / zigzag.offsets[0]), rtol=1e-6)  # fmt: skip
    assert float(jnp.max(blend_peaks(lanes, cut))) == pytest.approx(1.0, rel=1e-5)
    assert problem.peak_accel(cut) <= 3.0 * (1 + 1e-4)
    same = problem.start._replace(offsets=jnp.full(K, 2.0))  # every row alike: no blend
    assert problem.project(same).offsets == pytest.approx(same.offsets)
    # with a lead-in (the drift compensation's hover at the first row's start: a repeated
    # waypoint, a leg of no time) the rows still move: that leg is never flown
    from agriuav_jax.mission.plan_params import lanes_of
    from agriuav_jax.mission.spraying import plan_field

    led = dataclasses.replace(problem.mission, accel=2.0, lead_in=5.0)
    lanes = lanes_of(plan_field(problem.vehicle, led), led)
    shifted_all = nominal(lanes)._replace(offsets=jnp.full(lanes.rows, 2.0), spacing=0.5)
    peaks = np.asarray(blend_peaks(lanes, shifted_all))
    assert np.all(np.isfinite(peaks)) and 0.0 < peaks.max() < 1.0  # the spacing's crossings


def test_the_written_route_turns_the_sprayer_on_and_off_at_the_row_ends_cuts(problem):
    """The job a ground station flies (``moved_route``): each row's leg split where its
    spray turns on and off, the cut lengths flown with the sprayer off, the rows the
    sprayed lines; a row cut whole is flown unsprayed. The route itself is unchanged."""
    from agriuav_jax.mission.plan_params import moved_route

    lanes, plan = problem.lanes, problem.setup.plan
    K = lanes.rows
    ends = np.zeros((K, 2))
    ends[0] = (2.0, 3.0)
    ends[1] = (0.0, 4.0)
    ends[2] = (30.0, 1.0)  # past the row: the whole row off
    route = moved_route(plan, lanes, problem.start._replace(ends=jnp.asarray(ends)))
    legs = np.linalg.norm(np.diff(route.waypoints[:, :2], axis=0), axis=1)
    sprayed = float(legs[route.spray].sum())
    expected = sum(lanes.row_length[k] - min(ends[k].sum(), lanes.row_length[k]) for k in range(K))
    assert sprayed == pytest.approx(expected, abs=1e-6)
    assert len(route.waypoints) == len(plan.waypoints) + 3  # row 0: two points, row 1: one
    line = np.linalg.norm(route.rows[:, 1] - route.rows[:, 0], axis=1)
    np.testing.assert_allclose(line, [11.0, 12.0, 0.0, 16.0], atol=1e-9)
    # the route's own corners are all still there, in order
    kept = [np.flatnonzero(np.all(np.isclose(route.waypoints, w), axis=1))[0]
            for w in plan.waypoints]  # fmt: skip
    assert kept == sorted(kept)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--wind", "4"], r"--wind must be SPEED@TOWARDS"),
        (["--wind", "40@90"], r"--wind \(its speed\) must be in \[0, 30\] m/s"),
        (["--wind", "4@90", "--wind-spread", "1"], r"--wind-spread must be DSPEED,DDEG"),
        (["--wind", "4@90", "--wind-spread", "1,500"], r"--wind-spread \(its heading\) must be"),
        (["--wind-max", "50"], r"--wind-max must be in \[0, 30\]"),
        (["--conditions", "ideal"], r"a plan is optimised in winds"),
        (["--vehicle", "paper"], r"--vehicle paper has no \[spray\]"),
        (["--cv-weight", "0", "--under-weight", "0", "--drift-weight", "0"],
         r"one of cv, under, drift must be > 0"),
        (["--spacing", "1e-9"], r"--spacing 1e-09 m is under 1/100"),
        (["--height", "500"], r"--height 500 m is over vehicle heavy-sprayer's ceiling"),
        (["--steps", "0"], r"--steps"),
        (["--time-max", "0.8"], r"--time-max 0.8 is under 1: without --rows-search"),
        (["--rows-search", "11"], r"--rows-search must be in \[0, 10\]"),
        (["--row-ends", "200"], r"--row-ends must be in \[0, 100\] m, got 200"),
        (["--accel-reserve", "3"], r"--accel-reserve must be in \[0, 3\) m/s²"),
        (["--rows-search", "1", "--time-max", "0.1"],
         r"--time-max 0.1 \(the rule of thumb's \d+ s\): no candidate of the search can be"),
        (["--field", "200x100", "--rate", "30"],
         r"the tank runs dry at \d+ s, 0\.35 ha of the field unsprayed .* one sortie without"),
        (["--speeds", "0"], r"--speeds must be 1 to 10 speeds > 0 m/s"),
        (["--speeds", "5,x"], r"--speeds must be 1 to 10 speeds > 0 m/s"),
        (["--angles", "0,400"], r"--angles must be 1 to 10 angles in \[-360, 360\] deg"),
    ],
)  # fmt: skip
def test_agriuav_plan_refuses_bad_input_naming_the_flag(tmp_path, capsys, extra, message):
    from agriuav_jax.cli import main

    out = tmp_path / "out"
    try:
        rc = main(["plan", "--field", "30x20", *extra, "--out", str(out)])
    except SystemExit as exc:  # argparse's own refusal of a malformed value
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
    assert not out.exists()


def test_rows_spacing_lays_exactly_that_many_rows_filling_the_field():
    """The outer row search's spacing: ``K`` rows, the first and last half a spacing inside
    the headland on either side (none left over), on a rectangle at any angle, on a
    notched field, and with headland laps whose strip is the spacing's own multiple."""
    from shapely.geometry import Polygon

    from agriuav_jax.mission import coverage_rows, rows_spacing

    notched = np.array([[0.0, 0.0], [60.0, 0.0], [60.0, -40.0], [30.0, -40.0], [30.0, -20.0],
                        [0.0, -20.0]])  # fmt: skip
    for poly in (rectangle_field(30.0, 20.0), notched):
        for angle in (0.0, 90.0, 35.0):
            for K, headland, passes in ((1, 0.0, 0), (4, 2.0, 0), (7, 0.0, 1), (9, 0.0, 2)):
                s = rows_spacing(poly, angle, K, headland, passes)
                strip = passes * s if passes else headland
                rows = coverage_rows(poly, angle, s, strip)
                a = np.radians(angle)
                across = np.array([np.sin(a), np.cos(a)])
                lines = np.unique(np.round(rows[:, 0] @ across, 6))  # one per line, pieces merged
                assert len(lines) == K
                inner = Polygon(poly).buffer(-strip, join_style="mitre").convex_hull
                hull = np.asarray(inner.exterior.coords) @ across
                assert lines.min() - hull.min() == pytest.approx(0.5 * s, abs=1e-6)
                assert hull.max() - lines.max() == pytest.approx(0.5 * s, abs=1e-6)
    with pytest.raises(ValueError, match="rows must be an integer >= 1"):
        rows_spacing(rectangle_field(30.0, 20.0), 0.0, 0)
    with pytest.raises(ValueError, match="2 headland laps leave no field for 1 rows"):
        rows_spacing(rectangle_field(30.0, 20.0), 0.0, 1, passes=2)


def test_pareto_keeps_the_points_nothing_beats_in_time_and_cost():
    from agriuav_jax.tuning.plan_task import pareto

    t = [100.0, 120.0, 110.0, 130.0, np.nan, 100.0]
    c = [0.30, 0.20, 0.25, 0.20, 0.10, 0.35]
    # 130 s ties 120 s's cost and is slower; 100 s at 0.35 is beaten by 100 s at 0.30
    assert pareto(t, c).tolist() == [True, True, True, False, False, False]


def test_the_row_search_refuses_over_time_candidates_unflown_and_picks_the_lowest_loss(problem):
    """Issue 50 §1-§2: the candidates around the mission's rows, each at the spacing that
    fills the field; more rows take longer; one over the time limit is refused before it
    is built or flown; of the flown ones the lowest loss is picked (here each scored at its
    own start on one draw)."""
    from agriuav_jax.tuning.plan_task import row_candidates, search_rows

    v, mission = problem.vehicle, problem.mission  # 4 rows 6 m apart over 26 m
    every = row_candidates(v, mission, 1)
    assert [c.rows for c in every] == [3, 4, 5] and not any(c.refused for c in every)
    assert [c.spacing for c in every] == pytest.approx([26.0 / 3, 6.5, 5.2])
    times = [c.time for c in every]
    assert times[0] < times[1] < times[2]
    limit = 0.5 * (times[1] + times[2])
    candidates = row_candidates(v, mission, 1, limit)
    assert [c.refused is None for c in candidates] == [True, True, False]
    assert "over the limit" in candidates[2].refused

    built = []

    def build(m):
        built.append(m.spacing)
        return PlanProblem(v, problem.gains, m, problem.conditions, problem.forecast,
                           bounds=problem.bounds, dt=2e-3)  # fmt: skip

    def fly(pr):
        return pr.start, pr.value(pr.start, pr.draws(0, 1)), []

    pick, out = search_rows(candidates, build, fly)
    assert built == pytest.approx([26.0 / 3, 6.5])  # the refused one never built
    flown = [c for c in out if c.problem is not None]
    assert pick.loss == min(c.loss for c in flown) and np.isfinite(pick.loss)
    assert pick.problem.lanes.rows == pick.rows
    with pytest.raises(ValueError, match="no number of rows can be flown"):
        search_rows(row_candidates(v, mission, 1, 0.5 * times[0]), build, fly)
    # the speed, searched with the rows: slower is longer, faster than the vehicle refused
    fastest = v.limits.speed
    over, slow, fast = row_candidates(v, mission, 0, speeds=(fastest + 1.0, 3.0, 6.0))
    assert [c.rows for c in (slow, fast, over)] == [4, 4, 4]
    assert slow.time > fast.time and slow.refused is None and fast.refused is None
    assert slow.mission.speed == 3.0 and "limits.speed" in over.refused
    # the angle, searched too: each re-plans its own rows across its own span
    across, along = row_candidates(v, mission, 0, angles=(90.0, 0.0))
    assert (across.rows, along.rows) == (3, 4)  # 16 m / 6 m and 26 m / 6 m, rounded
    assert across.mission.angle == 90.0 and across.spacing == pytest.approx(16.0 / 3)
