"""The job written back (issue 49 §4): ``agriuav spray`` writes what it flew as a
QGroundControl plan (``DIR/mission.plan``, :mod:`agriuav_jax.mission.plan_writer`). Read
again it is the same route, sprayed legs and field; flown again with ``--plan`` it gives
the same liquid and the same CV."""

from __future__ import annotations

import json

import numpy as np
import pytest

from agriuav_jax.cli import main
from agriuav_jax.mission import plan_from_dict, rectangle_field
from agriuav_jax.mission.plan import to_geodetic, to_local
from agriuav_jax.mission.plan_writer import job_plan
from agriuav_jax.mission.spraying import FieldMission, plan_field
from agriuav_jax.model.vehicle import load_vehicle

HOME = (47.397742, 8.545594, 488.0)


def test_to_geodetic_inverts_to_local():
    rng = np.random.default_rng(3)
    local = rng.uniform(-800.0, 800.0, (50, 3)) * np.array([1.0, 1.0, 0.05])
    lat, lon, h = to_geodetic(HOME, local).T
    np.testing.assert_allclose(to_local(HOME, lat, lon, h), local, atol=1e-6)


def test_the_written_plan_reads_back_as_the_route_flown():
    vehicle = load_vehicle("heavy-sprayer")
    mission = FieldMission(polygon=rectangle_field(20.0, 30.0), headland=2.0, home=HOME).check()
    route = plan_field(vehicle, mission)
    data = json.loads(json.dumps(job_plan(HOME, route, mission, route.speed)))  # as a file
    assert data["fileType"] == "Plan" and data["version"] == 1
    assert data["mission"]["version"] == 2 and data["mission"]["plannedHomePosition"] == list(HOME)
    assert {"geoFence", "rallyPoints", "groundStation"} <= set(data)
    back = plan_from_dict(data)
    assert back.spray_mode == "sprayer"
    w = len(route.waypoints)
    np.testing.assert_allclose(back.positions()[:w], route.waypoints, atol=1e-6)
    # then the return to launch: over home at the last height (its geodetic height: the
    # Earth's curve over the field's 30 m adds 0.1 mm), and down
    np.testing.assert_allclose(back.positions()[w:], [[0, 0, route.height], [0, 0, 0]], atol=1e-3)
    np.testing.assert_array_equal([x.spray for x in back.waypoints[1:w]], route.spray)
    assert [x.speed for x in back.waypoints[1:w]] == pytest.approx(list(route.speeds))
    survey = back.surveys[0]
    np.testing.assert_allclose(survey.polygon, mission.polygon, atol=1e-6)
    np.testing.assert_allclose(survey.transects, route.rows.reshape(-1, 2), atol=1e-6)
    assert (survey.angle, survey.spacing, survey.altitude) == (0.0, 9.0, route.height)


def _check_dose_tif(out, metrics):
    """``dose.tif``: the dose npz's field cells in float32, nodata elsewhere, summing to the
    liquid landed on the field; a cell centre's georeference within 0.5 m of where the grid
    puts it (through pyproj, not the writer's fit), in the field's UTM zone (32632)."""
    import rasterio
    from pyproj import Geod, Transformer

    from agriuav_jax.mission.as_applied import NODATA

    npz = np.load(out / "dose.npz")
    with rasterio.open(out / "dose.tif") as tif:
        assert tif.crs.to_epsg() == 32632 and tif.nodata == NODATA and tif.count == 1
        band = tif.read(1)
        transform = tif.transform
    field = npz["field"]
    np.testing.assert_array_equal(band[~field], NODATA)
    np.testing.assert_allclose(band[field], npz["dose"][field].astype(np.float32))
    cell = float(np.linalg.norm(npz["centres"][0, 1] - npz["centres"][0, 0]))
    on_field = band[field].astype(float).sum() * cell**2 / 1e4
    np.testing.assert_allclose(
        on_field, metrics["on_grid_l"] - metrics["outside_field_l"], rtol=1e-4
    )
    to_wgs84 = Transformer.from_crs(32632, 4326, always_xy=True)
    ny, nx = band.shape
    for r, c in [(0, 0), (ny - 1, nx - 1), (ny // 3, 2 * nx // 3)]:
        east, north = transform @ (c + 0.5, r + 0.5)
        lon, lat = to_wgs84.transform(east, north)
        want_lat, want_lon, _ = to_geodetic(HOME, [*npz["centres"][r, c], 0.0])
        _, _, d = Geod(ellps="WGS84").inv(lon, lat, want_lon, want_lat)
        assert d < 0.5, (r, c, d)


def test_a_field_sprayed_and_written_back_flies_again_the_same(tmp_path):
    """``--field 30x30 --home …`` (two rows) writes ``mission.plan``, ``path.geojson`` and
    ``dose.tif``; ``--plan`` of
    it releases the
    same liquid (1e-4) with the same CV (0.1 points); without ``--home`` no geo file is
    written, and ``--home`` with ``--plan`` is refused."""
    a, b = tmp_path / "a", tmp_path / "b"
    home = ",".join(str(x) for x in HOME)
    assert (
        main(["spray", "--field", "30x30", "--headland", "2", "--home", home, "--out", str(a)]) == 0
    )
    assert (a / "mission.plan").exists()
    # the flown path on the Earth: every saved sample, back to the local frame to 1e-6 m,
    # and one line per stretch sprayed (per row of the field)
    gj = json.loads((a / "path.geojson").read_text())
    traj = np.load(a / "trajectory.npz")
    path, *sprayed = gj["features"]
    lon, lat, h = np.array(path["geometry"]["coordinates"]).T
    np.testing.assert_allclose(to_local(HOME, lat, lon, h), traj["state"][:, :3], atol=1e-6)
    runs = np.flatnonzero(np.diff(np.concatenate([[0], traj["spray"].astype(int)])) == 1)
    assert len(sprayed) == len(runs) == len(plan_field(
        load_vehicle("heavy-sprayer"), FieldMission(polygon=rectangle_field(30.0, 30.0),
                                                    headland=2.0)).rows)  # fmt: skip
    assert all(f["properties"]["part"] == "sprayed" for f in sprayed)
    t_on = traj["t"][traj["spray"]]
    for f in sprayed:
        assert t_on.min() <= f["properties"]["start_s"] < f["properties"]["end_s"] <= t_on.max()
    assert (
        main(["spray", "--plan", str(a / "mission.plan"), "--headland", "2", "--out", str(b)]) == 0
    )
    ma, mb = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    _check_dose_tif(a, ma)
    assert mb["spray_switching"] == "sprayer" and ma["spray_switching"] == "rows"
    np.testing.assert_allclose(mb["liquid_l"], ma["liquid_l"], rtol=1e-4)
    np.testing.assert_allclose(mb["released_l"], ma["released_l"], rtol=1e-4)
    assert abs(mb["cv"] - ma["cv"]) < 1e-3, (ma["cv"], mb["cv"])
    # the plan flown back also has its own home: it writes its plan again, the same route
    again = plan_from_dict(json.loads((b / "mission.plan").read_text()))
    first = plan_from_dict(json.loads((a / "mission.plan").read_text()))
    np.testing.assert_allclose(again.positions()[: len(first.positions()) - 2],
                               first.positions()[:-2], atol=1e-6)  # fmt: skip
    assert main(["spray", "--plan", str(a / "mission.plan"), "--home", home,
                 "--out", str(tmp_path / "c")]) == 2  # fmt: skip
    assert not (tmp_path / "c").exists()
