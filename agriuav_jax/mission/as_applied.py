"""The job on the Earth (issue 49 §4): the flown path as GeoJSON and the dose as a GeoTIFF,
the as-applied map of precision agriculture, for QGIS and farm software.

``path_geojson`` gives a ``FeatureCollection`` (RFC 7946: WGS 84 longitude, latitude and
height [m] above home, in that order) of the path the vehicle flew, as its saved samples:

- one ``LineString`` of the whole flight (``"part": "path"``);
- one ``LineString`` per stretch flown with the spray on (``"part": "sprayed"``, with its
  ``start_s`` and ``end_s`` [s]): the as-applied lines.

``field_geojson`` gives the field sprayed, holes and parts included, as one feature.

``write_dose_tif`` writes the dose map (ny, nx) [L/ha] as a single-band float32 GeoTIFF
(rasterio) in the field's UTM zone (WGS 84, EPSG 326zz north of the equator, 327zz south),
``nodata`` outside the field; its cells sum to the liquid that landed on the field. The dose
grid runs along the rows, so the raster's transform is an affine one with rotation: fitted,
by least squares, to the UTM coordinates of the cell centres' corners and middle. Over a
field, the map projection is affine to well under a centimetre.

The positions go back to the Earth by :func:`~agriuav_jax.mission.plan.to_geodetic`.
"""

from __future__ import annotations

import numpy as np

from .plan import to_geodetic

__all__ = ["field_geojson", "path_geojson", "utm_epsg", "write_dose_tif", "NODATA"]

#: The GeoTIFF's value outside the field.
NODATA = -9999.0


def _line(geo: np.ndarray, **properties) -> dict:
    coords = [[float(lon), float(lat), float(h)] for lat, lon, h in geo]
    return {
        "type": "Feature",
        "geometry": {"type": "LineString", "coordinates": coords},
        "properties": properties,
    }


def path_geojson(home, t, positions, spray) -> dict:
    """The flown path of saved samples ``t`` (S,) [s], ``positions`` (S, 3) [m, local
    North-West-Up at ``home`` = ``(lat, lon, alt)``] and ``spray`` (S,) bool as a GeoJSON
    ``FeatureCollection`` (module docstring)."""
    t = np.asarray(t, float)
    geo = to_geodetic(home, np.asarray(positions, float))
    on = np.asarray(spray, bool)
    features = [_line(geo, part="path")]
    edges = np.flatnonzero(np.diff(np.concatenate([[False], on, [False]]).astype(int)))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        if stop - start >= 2:  # a line needs two points
            features.append(
                _line(
                    geo[start:stop],
                    part="sprayed",
                    start_s=float(t[start]),
                    end_s=float(t[stop - 1]),
                )  # fmt: skip
            )
    return {"type": "FeatureCollection", "features": features}


def field_geojson(home, shape, **properties) -> dict:
    """The field sprayed, ``shape`` (a shapely ``Polygon`` or ``MultiPolygon`` [m], local
    North-West-Up at ``home`` = ``(lat, lon, alt)``), as a GeoJSON ``FeatureCollection`` of
    one ``Polygon`` or ``MultiPolygon`` feature in WGS 84 longitude and latitude, holes
    included (RFC 7946: outer rings counter-clockwise, holes clockwise), with
    ``properties``: what farm software reads back (``agriuav spray --field-file``)."""
    from shapely.geometry.polygon import orient

    def ring(coords) -> list:
        pts = np.asarray(coords, float)
        geo = to_geodetic(home, np.column_stack([pts, np.zeros(len(pts))]))
        return [[float(lon), float(lat)] for lat, lon, _ in geo]

    polys = []
    for p in getattr(shape, "geoms", [shape]):
        p = orient(p, sign=1.0)  # (north, west) to (east, north) is a rotation: turns kept
        polys.append([ring(p.exterior.coords), *(ring(h.coords) for h in p.interiors)])
    geometry = (
        {"type": "Polygon", "coordinates": polys[0]}
        if len(polys) == 1
        else {"type": "MultiPolygon", "coordinates": polys}
    )
    feature = {"type": "Feature", "geometry": geometry, "properties": properties}
    return {"type": "FeatureCollection", "features": [feature]}


def utm_epsg(lat: float, lon: float) -> int:
    """The EPSG code of the WGS 84 UTM zone at ``lat``, ``lon`` [deg]."""
    zone = int((float(lon) + 180.0) // 6.0) % 60 + 1
    return (32600 if lat >= 0.0 else 32700) + zone


def _transform(home, grid, epsg: int):
    """The raster's affine transform (pixel column, row → UTM easting, northing [m]) of the
    dose ``grid``: a least-squares fit to the UTM coordinates of its cells' centres at the
    corners and in the middle."""
    from affine import Affine
    from pyproj import Transformer

    ny, nx = grid.shape
    centres = grid.centres()
    picks = [(0, 0), (0, nx - 1), (ny - 1, 0), (ny - 1, nx - 1), (ny // 2, nx // 2)]
    local = np.array([[*centres[r, c], 0.0] for r, c in picks])
    lat, lon, _ = to_geodetic(home, local).T
    east, north = Transformer.from_crs(4326, epsg, always_xy=True).transform(lon, lat)
    pixels = np.array([[c + 0.5, r + 0.5, 1.0] for r, c in picks])
    m, *_ = np.linalg.lstsq(pixels, np.column_stack([east, north]), rcond=None)
    return Affine(m[0, 0], m[1, 0], m[2, 0], m[0, 1], m[1, 1], m[2, 1])


def write_dose_tif(path, home, grid, dose, field) -> None:
    """Write ``dose`` (ny, nx) [L/ha] on ``grid`` (a :class:`~agriuav_jax.mission.dose.Grid`
    at ``home`` = ``(lat, lon, alt)``) to ``path`` as a GeoTIFF (module docstring),
    :data:`NODATA` where ``field`` (ny, nx) is False; atomically."""
    import rasterio
    from rasterio.io import MemoryFile

    from ..io import atomic_write

    epsg = utm_epsg(home[0], home[1])
    data = np.where(np.asarray(field, bool), np.asarray(dose, float), NODATA).astype(np.float32)
    profile = dict(driver="GTiff", width=grid.shape[1], height=grid.shape[0], count=1,
                   dtype="float32", crs=rasterio.crs.CRS.from_epsg(epsg), nodata=NODATA,
                   transform=_transform(home, grid, epsg))  # fmt: skip
    with MemoryFile() as mem:
        with mem.open(**profile) as out:
            out.write(data, 1)
            out.update_tags(units="L/ha", cell_m=str(grid.cell))
        blob = mem.read()
    atomic_write(path, lambda f: f.write(blob))
