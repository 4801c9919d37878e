"""Field boundaries from farm software (issue 49 §3, §5): GeoJSON (fiboa), Shapefile,
GeoPackage and KML read through GDAL, holes and multipolygons kept, the rows split around a
hole, the local area against pyproj's geodesic one, and every bad file refused naming it
with nothing written.

The files are written here by GDAL itself (pyogrio's writer) from one WGS 84 field, a
rectangle about 152 m east by 111 m north with a pond in it, so that each format is read
back from what GDAL writes, not from a text typed by hand."""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
import shapely.affinity
from shapely.geometry import MultiPolygon, Polygon

from agriuav_jax.mission.boundary import geodesic_area, read_field
from agriuav_jax.mission.coverage import coverage_rows

LAT0, LON0, D = 47.0, 8.0, 1e-3
OUTER = [(LON0, LAT0), (LON0 + 2 * D, LAT0), (LON0 + 2 * D, LAT0 + D), (LON0, LAT0 + D)]
POND = [(LON0 + 0.8 * D, LAT0 + 0.4 * D), (LON0 + 1.2 * D, LAT0 + 0.4 * D),
        (LON0 + 1.2 * D, LAT0 + 0.6 * D), (LON0 + 0.8 * D, LAT0 + 0.6 * D)]  # fmt: skip
FIELD = Polygon(OUTER, [POND])
#: The same field at 0.4 of its size (61 × 44 m, the pond 12 × 9 m): quick to fly.
SMALL = shapely.affinity.scale(FIELD, 0.4, 0.4, origin=(LON0, LAT0))
#: A second parcel 50 m east of the first, across a track: the field in two parts.
EAST = Polygon([(x + 2.5 * D, y) for x, y in OUTER])


def _same(a, b) -> bool:
    """Whether two lon/lat fields are one: their symmetric difference under 1e-9 of the area."""
    return a.symmetric_difference(b).area < 1e-9 * b.area


def _write(path, geoms, ids, driver: str, crs="EPSG:4326", to=None) -> None:
    """``geoms`` (lon/lat) written by GDAL to ``path`` with an ``id`` field, in ``to``
    (an EPSG code: projected with pyproj first) or lon/lat, with ``crs`` recorded."""
    from pyogrio.raw import write
    from pyproj import Transformer

    if to is not None:
        t = Transformer.from_crs(4326, to, always_xy=True)
        geoms = [
            shapely.transform(g, lambda xy: np.column_stack(t.transform(*xy.T))) for g in geoms
        ]
    kind = "MultiPolygon" if any(g.geom_type == "MultiPolygon" for g in geoms) else "Polygon"
    write(str(path), np.array(shapely.to_wkb(geoms), dtype=object),
          [np.array(ids, dtype=object)], ["id"], driver=driver, geometry_type=kind,
          crs=crs)  # fmt: skip


def test_a_fiboa_geojson_field_with_a_hole_keeps_it_and_its_geodesic_area(tmp_path):
    path = tmp_path / "field.geojson"
    feature = {"type": "Feature", "properties": {
        "id": "DE-1", "determination_datetime": "2024-05-01T00:00:00Z", "area": 1.62},
        "geometry": shapely.geometry.mapping(FIELD)}  # fmt: skip
    path.write_text(json.dumps({"type": "FeatureCollection", "fiboa_version": "0.2.0",
                                "features": [feature]}))  # fmt: skip
    b = read_field(path)
    assert b.feature == "DE-1" and b.home == (LAT0, LON0, 0.0)
    assert len(b.parts) == 1 and len(b.parts[0]) == 2  # the outer boundary and the pond
    assert b.shape.area == pytest.approx(b.area_m2, rel=1e-3)
    # pyproj's geodesic area of the boundary, independently of the reader
    from pyproj import Geod

    geod = Geod(ellps="WGS84")
    outer = abs(geod.polygon_area_perimeter(*zip(*OUTER, strict=True))[0])
    pond = abs(geod.polygon_area_perimeter(*zip(*POND, strict=True))[0])
    assert b.area_m2 == pytest.approx(outer - pond, rel=1e-9)
    np.testing.assert_allclose(b.parts[0][0][0], [0.0, 0.0], atol=1e-9)  # home: first vertex


def test_rows_split_around_the_hole_and_stay_in_the_field(tmp_path):
    path = tmp_path / "field.geojson"
    _write(path, [FIELD], ["f"], "GeoJSON")
    b = read_field(path)
    rows = coverage_rows(b.shape, angle=0.0, spacing=9.0, headland=0.0)
    hole = Polygon(b.parts[0][1])
    lines = shapely.linestrings(rows)
    assert not np.any(shapely.intersects(lines, hole.buffer(-1e-6)))  # none crosses the pond
    assert np.all(shapely.covered_by(lines, b.shape.buffer(1e-6)))
    across = rows[:, 0, 1]  # the rows run north, each at one west offset
    split = [o for o in np.unique(np.round(across, 6)) if np.sum(np.isclose(across, o)) == 2]
    west = hole.bounds[1], hole.bounds[3]
    assert split and all(west[0] < o < west[1] for o in split)  # two pieces where the pond is


def test_a_projected_shapefile_and_a_two_part_geopackage_read_back_in_lon_lat(tmp_path):
    shp = tmp_path / "field.shp"
    _write(shp, [FIELD], ["a"], "ESRI Shapefile", crs="EPSG:32632", to=32632)  # UTM 32N
    b = read_field(shp)
    assert b.crs is not None and "32632" in b.crs
    assert _same(b.lonlat, FIELD)
    gpkg = tmp_path / "farm.gpkg"
    _write(gpkg, [MultiPolygon([FIELD, EAST]), EAST], ["both", "east"], "GPKG")
    with pytest.raises(ValueError, match=r"holds 2 polygons \(both, east\): give --feature"):
        read_field(gpkg)
    both = read_field(gpkg, feature="both")
    assert len(both.parts) == 2 and both.shape.geom_type == "MultiPolygon"
    assert both.area_m2 == pytest.approx(geodesic_area(FIELD) + geodesic_area(EAST), rel=1e-12)
    assert both.shape.area == pytest.approx(both.area_m2, rel=1e-3)
    rows = coverage_rows(both.shape, angle=90.0, spacing=9.0)  # east-west rows: both parcels
    assert np.all(shapely.covered_by(shapely.linestrings(rows), both.shape.buffer(1e-6)))
    with pytest.raises(ValueError, match=r"has no feature 'west' \(its polygons: both, east\)"):
        read_field(gpkg, feature="west")


def test_a_kml_field_reads_as_the_same_field(tmp_path):
    kml = tmp_path / "field.kml"
    _write(kml, [FIELD], ["kml-field"], "KML")
    b = read_field(kml)
    assert _same(b.lonlat, FIELD)
    assert b.area_m2 == pytest.approx(geodesic_area(FIELD), rel=1e-12)


def test_bad_boundary_files_are_refused_naming_them(tmp_path):
    no_crs = tmp_path / "lost_prj.shp"
    with pytest.warns(UserWarning, match="'crs' was not provided"):  # GDAL's, as a user meets it
        _write(no_crs, [FIELD], ["a"], "ESRI Shapefile", crs=None, to=32632)
    with pytest.raises(ValueError, match=r"lost_prj.shp: its coordinates .* are not WGS 84 "
                       r"longitude and latitude and it carries no CRS"):  # fmt: skip
        read_field(no_crs)
    points = tmp_path / "points.geojson"
    points.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": {"type": "Point",
                                                           "coordinates": [8, 47]}}]}))  # fmt: skip
    with pytest.raises(ValueError, match=r"points.geojson: holds no polygon \(its geometries: "):
        read_field(points)
    bowtie = tmp_path / "bowtie.geojson"
    ring = [OUTER[0], OUTER[2], OUTER[1], OUTER[3], OUTER[0]]
    bowtie.write_text(json.dumps({"type": "FeatureCollection", "features": [
        {"type": "Feature", "properties": {}, "geometry": {"type": "Polygon",
                                                           "coordinates": [ring]}}]}))  # fmt: skip
    with pytest.raises(ValueError, match=r"bowtie.geojson: its boundary is not a simple polygon"):
        read_field(bowtie)
    for name, content, message in (
        ("garbage.geojson", b"{not json", r"garbage.geojson is not valid JSON"),
        ("garbage.gpkg", b"SQLite format 3\x00 but not really", r"garbage.gpkg: GDAL cannot read"),
        ("twice.geojson", b'{"type": "FeatureCollection", "type": "Feature", "features": []}',
         r"twice.geojson: the key 'type' appears twice"),
    ):  # fmt: skip
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ValueError, match=rf"field file .*{message}"):
            read_field(tmp_path / name)
    with pytest.raises(ValueError, match=r"field file .*missing.gpkg does not exist"):
        read_field(tmp_path / "missing.gpkg")


def test_spray_field_file_writes_the_field_back_or_refuses_with_nothing_written(tmp_path, capsys):
    from agriuav_jax.cli import main

    path = tmp_path / "field.geojson"
    _write(path, [SMALL], ["pond-field"], "GeoJSON")
    out = tmp_path / "out"
    args = ["spray", "--field-file", str(path), "--vehicle", "heavy-sprayer", "--cell", "2",
            "--headland", "2"]  # fmt: skip
    assert main([*args, "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["feature"] == "pond-field" and m["field_holes"] == 1
    assert m["field_area_m2"] == pytest.approx(geodesic_area(SMALL), rel=1e-12)
    back = read_field(out / "field.geojson")  # the field sprayed, as farm software reads it
    assert _same(back.lonlat, SMALL)
    dose = np.load(out / "dose.npz")
    centres, field = dose["centres"], dose["field"]
    pond = Polygon(read_field(path).parts[0][1])
    assert not np.any(field & shapely.contains_xy(pond, centres[..., 0], centres[..., 1]))
    # the round trip: the plan written back, flown again and judged on the field written back
    again = tmp_path / "again"
    plan_args = ["--plan", str(out / "mission.plan"), "--field-file", str(out / "field.geojson")]
    assert main(["spray", *plan_args, *args[3:], "--out", str(again)]) == 0
    m2 = json.loads((again / "metrics.json").read_text())
    assert m2["field_holes"] == 1 and m2["spray_switching"] == "sprayer"
    assert m2["liquid_l"] == pytest.approx(m["liquid_l"], rel=1e-3)
    assert abs(m2["cv"] - m["cv"]) < 1e-3  # 0.1 points
    for extra, message in (
        (["--feature", "other"], "has no feature 'other' (its polygons: pond-field)"),
        (["--field-file", str(tmp_path / "none.kml")], "none.kml does not exist"),
    ):
        bad = tmp_path / "bad"
        call = [*args, *extra, "--out", str(bad)]
        if extra[0] == "--field-file":
            call = ["spray", *extra, "--out", str(bad)]
        assert main(call) == 2
        assert message in capsys.readouterr().err
        assert not bad.exists()


def test_the_field_with_a_pond_in_tests_data_reads_as_its_sources_line_says():
    """``tests/data/field_with_pond.geojson`` (tests/data/SOURCES.md): the docs' example."""
    import pathlib

    path = pathlib.Path(__file__).parent / "data" / "field_with_pond.geojson"
    b = read_field(path)
    declared = json.loads(path.read_text())["features"][0]["properties"]
    assert b.feature == declared["id"] == "CH-ZH-0042"
    assert len(b.parts) == 1 and len(b.parts[0]) == 2 and len(b.parts[0][0]) == 5
    assert b.area_m2 / 1e4 == pytest.approx(declared["area"], abs=1e-4)
    assert b.shape.area == pytest.approx(b.area_m2, rel=1e-3)


def test_every_bad_boundary_file_exits_2_through_the_cli_with_nothing_written(tmp_path, capsys):
    from agriuav_jax.cli import main

    lost = tmp_path / "lost_prj.shp"
    with pytest.warns(UserWarning, match="'crs' was not provided"):
        _write(lost, [FIELD], ["a"], "ESRI Shapefile", crs=None, to=32632)
    points = tmp_path / "points.kml"
    from pyogrio.raw import write

    write(str(points), np.array(shapely.to_wkb([shapely.Point(8.0, 47.0)]), dtype=object),
          [np.array(["p"], dtype=object)], ["id"], driver="KML", geometry_type="Point",
          crs="EPSG:4326")  # fmt: skip
    two = tmp_path / "two.gpkg"
    _write(two, [FIELD, EAST], ["a", "b"], "GPKG")
    for path, message in (
        (lost, "are not WGS 84 longitude and latitude and it carries no CRS"),
        (points, "holds no polygon (its geometries: Point)"),
        (two, "holds 2 polygons (a, b): give --feature ID for one"),
    ):
        out = tmp_path / f"out-{path.stem}"
        assert main(["spray", "--field-file", str(path), "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert f"field file {path}: " in err and message in err, err
        assert not out.exists()
