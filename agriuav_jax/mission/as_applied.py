"""The job on the Earth (issue 49 §4): the flown path as GeoJSON, for QGIS and farm
software.

``path_geojson`` gives a ``FeatureCollection`` (RFC 7946: WGS 84 longitude, latitude and
height [m] above home, in that order) of the path the vehicle flew, as its saved samples:

- one ``LineString`` of the whole flight (``"part": "path"``);
- one ``LineString`` per stretch flown with the spray on (``"part": "sprayed"``, with its
  ``start_s`` and ``end_s`` [s]): the as-applied lines.

The positions go back to the Earth by :func:`~agriuav_jax.mission.plan.to_geodetic`.
"""

from __future__ import annotations

import numpy as np

from .plan import to_geodetic

__all__ = ["path_geojson"]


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
