"""A field's boundary as farm software saves it (issue 49 §3; docs/missions.md, "A field
from farm software"): GeoJSON (fiboa's field boundaries included), Shapefile, GeoPackage,
KML and the other vector formats GDAL reads (pyogrio; docs/decisions.md).

**What is read.** The file's polygons and multipolygons, from every layer (a KML's folders,
a GeoPackage's tables), holes included; points and lines are passed over. One feature is
the field: the file's only one, or the one ``feature`` names: its ``id`` attribute (fiboa's
required property; a KML placemark's ``Name`` where there is no ``id``), else its GDAL
feature id.

**Coordinates.** Into WGS 84 longitude and latitude from the file's CRS (pyproj); GeoJSON
is WGS 84 by its standard (RFC 7946). A file that carries no CRS is taken as longitude and
latitude where its coordinates are, and refused where they cannot be (a projected file
whose ``.prj`` was lost). Then into the simulator's local North-West-Up frame [m]
(:func:`~agriuav_jax.mission.plan.to_local`) at ``home``: the one given, else the
boundary's first vertex on the ground (altitude 0 m). Heights in the file are dropped.

Anything else is refused with a ``ValueError`` naming the file and what is wrong (no
polygon, several and no ``feature``, a ``feature`` not there, a boundary that crosses
itself).
"""

from __future__ import annotations

import os
from typing import NamedTuple

import numpy as np

from ..io import check_input_file, read_json, user_file
from .coverage import check_polygon, rings
from .plan import to_local

__all__ = ["FieldBoundary", "read_field", "geodesic_area"]


class FieldBoundary(NamedTuple):
    """A field read from a boundary file: ``home`` ``(lat [deg], lon [deg], alt [m])`` the
    local frame's origin; ``shape`` the field in that frame [m] (north, west; a shapely
    ``Polygon`` or ``MultiPolygon``); ``parts`` the same as rings, each part its outer
    boundary (M, 2) [m] first and its holes after it (what
    :class:`~agriuav_jax.mission.settings.FieldMission` takes); ``lonlat`` the field in
    WGS 84 longitude and latitude [deg]; ``area_m2`` its geodesic area [m²]
    (:func:`geodesic_area`); ``feature`` its id; ``crs`` the file's CRS (``None``: none)."""

    home: tuple[float, float, float]
    shape: object
    parts: tuple
    lonlat: object
    area_m2: float
    feature: str
    crs: str | None


def geodesic_area(lonlat) -> float:
    """The area [m²] on the WGS 84 ellipsoid of a shapely polygon or multipolygon in
    longitude and latitude [deg] (pyproj's ``Geod``, holes subtracted whichever way the
    file turns its rings: each part oriented first)."""
    from pyproj import Geod
    from shapely.geometry.polygon import orient

    geod = Geod(ellps="WGS84")
    parts = getattr(lonlat, "geoms", [lonlat])
    return float(sum(geod.geometry_area_perimeter(orient(p, sign=1.0))[0] for p in parts))


def _features(path) -> list[tuple[str, object, str | None]]:
    """Every polygon feature of ``path``: ``(id, lon/lat geometry, crs)``, across its layers."""
    import pyogrio
    import shapely
    from pyogrio import errors

    gdal = (errors.DataSourceError, errors.DataLayerError, errors.GeometryError,
            errors.FieldError, errors.FeatureError, errors.CRSError,
            shapely.errors.GEOSException, OSError)  # fmt: skip
    try:
        layers = pyogrio.list_layers(path)
    except gdal as exc:
        raise ValueError(f"GDAL cannot read it as a vector file ({exc})") from None
    out, kinds = [], set()
    for name, _ in layers:
        try:
            meta, fids, wkb, values = pyogrio.raw.read(path, layer=name, return_fids=True)
        except gdal as exc:
            raise ValueError(f"GDAL cannot read its layer {name!r} ({exc})") from None
        if wkb is None:
            continue
        fields = [str(f) for f in meta["fields"]]
        lower = [f.lower() for f in fields]
        key = "id" if "id" in lower else "name" if "name" in lower else None
        ids = values[lower.index(key)] if key else fids
        for fid, geom in zip(ids, shapely.from_wkb(wkb), strict=True):
            if geom is None or geom.is_empty:
                continue
            kinds.add(geom.geom_type)
            if geom.geom_type in ("Polygon", "MultiPolygon"):
                out.append((str(fid), shapely.force_2d(geom), meta["crs"]))
    if not out:
        what = f" (its geometries: {', '.join(sorted(kinds))})" if kinds else ""
        raise ValueError(f"holds no polygon{what}: a field is a polygon or a multipolygon")
    return out


def _to_lonlat(geom, crs: str | None):
    """``geom`` from ``crs`` into WGS 84 longitude and latitude (module docstring)."""
    import shapely
    from pyproj import CRS, Transformer
    from pyproj.exceptions import CRSError

    if crs is not None:
        try:
            source = CRS.from_user_input(crs)
        except CRSError as exc:
            raise ValueError(f"its CRS {crs!r} is not one PROJ knows ({exc})") from None
        if not source.equals(CRS.from_epsg(4326), ignore_axis_order=True):
            to = Transformer.from_crs(source, 4326, always_xy=True)
            geom = shapely.transform(geom, lambda xy: np.column_stack(to.transform(*xy.T)))
    lon, lat = np.asarray(shapely.get_coordinates(geom)).T
    if not (np.all(np.abs(lon) <= 180.0) and np.all(np.abs(lat) <= 90.0)):
        where = "in its CRS " + crs if crs is not None else "and it carries no CRS"
        raise ValueError(
            f"its coordinates (x {lon.min():.6g} to {lon.max():.6g}, y {lat.min():.6g} to "
            f"{lat.max():.6g}) are not WGS 84 longitude and latitude {where}: give the file "
            "its CRS (a Shapefile's .prj)"
        )
    return geom


def _choose(features, feature: str | None):
    if feature is not None:
        picked = [f for f in features if f[0] == str(feature)]
        if not picked:
            known = ", ".join(f[0] for f in features[:10])
            raise ValueError(f"has no feature {feature!r} (its polygons: {known})")
        if len(picked) > 1:
            raise ValueError(f"has {len(picked)} polygons whose id is {feature!r}")
        return picked[0]
    if len(features) > 1:
        known = ", ".join(f[0] for f in features[:10])
        more = "..." if len(features) > 10 else ""
        raise ValueError(
            f"holds {len(features)} polygons ({known}{more}): give --feature ID for one"
        )
    return features[0]


@user_file("field file")
def read_field(
    path: str | os.PathLike,
    feature: str | None = None,
    home: tuple[float, float, float] | None = None,
) -> FieldBoundary:
    """The field of boundary file ``path`` (module docstring): the feature ``feature``
    names (``None``: the file's only polygon), in the local frame at ``home`` ``(lat, lon,
    alt)`` (``None``: its first vertex). **Raises:** ``ValueError`` naming the file."""
    from shapely.geometry import MultiPolygon, Polygon

    check_input_file(path, "field file")  # a regular file, of a size that can be read
    if os.fspath(path).lower().endswith((".geojson", ".json")):
        read_json(path, "field file")  # JSON's own refusals first: a key twice, a truncation
    try:
        fid, geom, crs = _choose(_features(os.fspath(path)), feature)
        lonlat = _to_lonlat(geom, crs)
        check_polygon(lonlat, "its boundary")
        polys = list(getattr(lonlat, "geoms", [lonlat]))
        if home is None:
            lon0, lat0 = polys[0].exterior.coords[0]
            home = (float(lat0), float(lon0), 0.0)
        local = []
        for p in polys:
            part = [to_local(home, r[:, 1], r[:, 0], 0.0)[:, :2] for r in rings(p)]
            local.append(tuple(r[:-1] for r in part))  # open rings: no corner repeated
        shapes = [Polygon(part[0], part[1:]) for part in local]
        shape = check_polygon(shapes[0] if len(shapes) == 1 else MultiPolygon(shapes),
                              "its boundary in the local frame")  # fmt: skip
    except ValueError as exc:
        raise ValueError(f"field file {path}: {exc}") from None
    return FieldBoundary(
        tuple(float(v) for v in home), shape, tuple(local), lonlat, geodesic_area(lonlat),
        fid, crs,
    )  # fmt: skip
