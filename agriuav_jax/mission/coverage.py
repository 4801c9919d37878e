"""A field given directly (issue 30 §1): its polygon, the row angle, the swath spacing and a
headland, and the coverage rows clipped to it (shapely; docs/missions.md).

Coordinates are the simulator's local frame, metres North-West-Up from home (a plan's
polygon as :func:`~agriuav_jax.mission.plan.read_plan` gives it, or
:func:`rectangle_field`'s). The rows run along the row ``angle`` (degrees from north
towards east, as a compass reads), ``spacing`` apart, over the field less a
``headland`` strip along its boundary (where the vehicle turns), the first and last half a
spacing inside what is left (so each swath covers it to its edge); a row that crosses a
concave field's notch, a hole in the field or the gap between two of its parts is split
into its pieces (the vehicle crosses the gap with the pump off). The rows are ordered back and forth
(boustrophedon), from the side of the field nearer home, the first row starting at its end
nearer home.

Headland laps (:func:`headland_laps`, issue 50 §1) fly the strip the rows leave along the
boundary with the spray on: lap ``i`` half a spacing and ``i`` spacings inside every ring
(the outer boundary and each hole), so that with the headland ``laps × spacing`` wide the
laps and the rows are one pattern at one spacing, and the field's edges get their dose.
"""

from __future__ import annotations

import math

import numpy as np

from ..io import as_number

__all__ = [
    "check_polygon",
    "coverage_rows",
    "field_shape",
    "headland_laps",
    "rectangle_field",
    "rings",
    "rows_spacing",
]

#: The most headland laps a field mission may fly (a strip wider than ten swaths is a
#: field of its own).
MAX_LAPS = 10


def check_polygon(polygon, where: str = "field.polygon"):
    """``polygon`` (M, 2) [m] as a shapely ``Polygon``, or a shapely ``Polygon`` or
    ``MultiPolygon`` (a field with holes, or of several parts: :func:`field_shape`) as it
    is; ``ValueError`` naming ``where`` unless it has three corners or more, finite
    coordinates, a positive area and no edge that crosses another (shapely's
    ``explain_validity`` says where)."""
    from shapely.geometry import Polygon
    from shapely.geometry.base import BaseGeometry
    from shapely.validation import explain_validity

    if isinstance(polygon, BaseGeometry):
        if polygon.geom_type not in ("Polygon", "MultiPolygon"):
            got = polygon.geom_type
            raise ValueError(f"{where} must be a polygon or a multipolygon, got a {got}")
        poly = polygon
    else:
        pts = np.asarray(polygon, float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
            raise ValueError(f"{where} needs at least 3 corners (M, 2), got shape {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError(f"{where} must have finite coordinates")
        poly = Polygon(pts)
    if not poly.is_valid:
        raise ValueError(f"{where} is not a simple polygon: {explain_validity(poly)}")
    if poly.area <= 0.0:
        raise ValueError(f"{where} has no area")
    return poly


def field_shape(polygon, parts=None, where: str = "field"):
    """The field as a shapely geometry: the one ``polygon`` (M, 2) [m], or its ``parts``
    where given: each a sequence of rings [m], the outer boundary (M, 2) first and its
    holes (K, 2) after it, a ``Polygon`` for one part and a ``MultiPolygon`` for several.
    **Raises:** ``ValueError`` naming ``where`` (:func:`check_polygon`)."""
    from shapely.geometry import MultiPolygon, Polygon

    if parts is None:
        return check_polygon(polygon, f"{where}.polygon")
    polys = []
    for k, rings in enumerate(parts):
        rings = [np.asarray(r, float) for r in rings]
        for j, ring in enumerate(rings):
            if ring.ndim != 2 or ring.shape[1] != 2 or len(ring) < 3:
                raise ValueError(
                    f"{where}.parts[{k}][{j}] needs at least 3 corners (M, 2), got {ring.shape}"
                )
        polys.append(Polygon(rings[0], rings[1:]))
    if not polys:
        raise ValueError(f"{where}.parts is empty")
    shape = polys[0] if len(polys) == 1 else MultiPolygon(polys)
    return check_polygon(shape, f"{where}.parts")


def rings(shape) -> list[np.ndarray]:
    """Every ring (M, 2) [m] of a shapely ``Polygon`` or ``MultiPolygon``: each part's
    outer boundary, then its holes (closed: the first corner repeated last)."""
    polys = list(getattr(shape, "geoms", [shape]))
    out = []
    for p in polys:
        out.append(np.asarray(p.exterior.coords))
        out.extend(np.asarray(h.coords) for h in p.interiors)
    return out


def rectangle_field(width: float, length: float) -> np.ndarray:
    """The ``width`` × ``length`` [m] field (``--field WxL``) from home: ``length`` to the
    north, ``width`` to the east. **Returns:** its corners (4, 2) [m] (north, west)."""
    w = as_number(width, "field width")
    L = as_number(length, "field length")
    for name, v in (("width", w), ("length", L)):
        if v <= 0.0:
            raise ValueError(f"field {name} must be > 0 m, got {v}")
    return np.array([[0.0, 0.0], [L, 0.0], [L, -w], [0.0, -w]])


def coverage_rows(polygon, angle: float, spacing: float, headland: float = 0.0) -> np.ndarray:
    """The spray rows (K, 2, 2) [m] of the field ``polygon`` (M, 2) [m] (or its shapely
    geometry, with holes or parts: :func:`field_shape`): row ``k`` from
    ``rows[k, 0]`` to ``rows[k, 1]`` (north, west), along ``angle`` [deg from north towards
    east], ``spacing`` [m] apart, clipped to the field less a ``headland`` [m] strip, in
    flying order (module docstring). **Raises:** ``ValueError`` naming the field for a
    polygon that is not simple, a spacing ≤ 0, a headland < 0 or one that leaves no field."""
    from shapely.geometry import LineString

    poly = check_polygon(polygon)
    spacing = as_number(spacing, "field.spacing")
    headland = as_number(headland, "field.headland")
    angle = as_number(angle, "field.angle")
    if spacing <= 0.0:
        raise ValueError(f"field.spacing must be > 0 m, got {spacing}")
    if headland < 0.0:
        raise ValueError(f"field.headland must be >= 0 m, got {headland}")
    inner = _inset(poly, headland)
    if inner is None:
        raise ValueError(f"field.headland {headland} m leaves no field to spray")
    along, across = _axes(angle)
    corners = np.concatenate(rings(poly))
    lo, hi = _span(inner, across)
    reach = float(np.max(np.abs(corners @ along))) + 1.0  # a line longer than the field
    offsets = np.arange(lo + 0.5 * spacing, hi - 0.5 * spacing + 1e-9 * spacing, spacing)
    if len(offsets) == 0:  # narrower than a swath: one row down the middle
        offsets = np.array([0.5 * (lo + hi)])
    if abs(hi) < abs(lo):  # start on the side of the field nearer home (the origin)
        offsets = offsets[::-1]
    rows = []
    for k, o in enumerate(offsets):
        line = LineString([o * across - reach * along, o * across + reach * along])
        cut = line.intersection(inner)
        parts = [cut] if cut.geom_type == "LineString" else list(getattr(cut, "geoms", []))
        segs = [np.asarray(p.coords)[[0, -1]] for p in parts if p.length > 0.0]
        segs.sort(key=lambda s: float(s[0] @ along))
        if k % 2 == 1:  # back the other way
            segs = [s[::-1] for s in segs[::-1]]
        rows.extend(segs)
    if not rows:
        raise ValueError("field: no row lies inside the field (spacing or headland too large)")
    rows = np.stack(rows)
    if np.linalg.norm(rows[0, 1]) < np.linalg.norm(rows[0, 0]):  # first row from home's end
        rows = rows[:, ::-1]
    return rows


def _inset(poly, headland: float):
    """The field less a ``headland`` [m] strip (mitred corners), or None where none is left."""
    inner = poly.buffer(-headland, join_style="mitre") if headland > 0.0 else poly
    return None if inner.is_empty or inner.area <= 0.0 else inner


def _axes(angle: float) -> tuple[np.ndarray, np.ndarray]:
    """The unit vectors (north, west) along rows at ``angle`` [deg] and across them."""
    a = math.radians(angle)
    return np.array([math.cos(a), -math.sin(a)]), np.array([math.sin(a), math.cos(a)])


def _span(inner, across: np.ndarray) -> tuple[float, float]:
    """The extent [m] of ``inner``'s convex hull along ``across``: what the rows span."""
    hull = np.asarray(inner.convex_hull.exterior.coords)
    return float(np.min(hull @ across)), float(np.max(hull @ across))


def rows_spacing(polygon, angle: float, rows: int, headland: float = 0.0,
                 passes: int = 0) -> float:  # fmt: skip
    """The spacing [m] at which :func:`coverage_rows` lays exactly ``rows`` rows along
    ``angle`` [deg] that fill the field ``polygon`` across (the first and last half a
    spacing inside the headland, none left over): the span across divided by ``rows``. The
    headland is ``headland`` [m], or, with ``passes`` headland laps, ``passes ×`` the
    spacing itself (solved by bisection: the span shrinks as the spacing grows). The outer
    search over the number of rows (issue 50 §1, docs/decisions.md) plans each candidate at
    it. **Raises:** ``ValueError`` naming the field for ``rows`` < 1 or a headland that
    leaves no field."""
    poly = check_polygon(polygon)
    if not (float(rows) == int(rows) and int(rows) >= 1):
        raise ValueError(f"field rows must be an integer >= 1, got {rows!r}")
    rows, across = int(rows), _axes(as_number(angle, "field.angle"))[1]

    def fill(strip: float) -> float:  # the spacing that fills what a strip leaves
        inner = _inset(poly, strip)
        if inner is None:
            return 0.0
        lo, hi = _span(inner, across)
        return (hi - lo) / rows

    if not passes:
        spacing = fill(as_number(headland, "field.headland"))
        if spacing <= 0.0:
            raise ValueError(f"field.headland {headland} m leaves no field to spray")
        return spacing
    lo, hi = 0.0, fill(0.0)  # fill(passes · s) − s falls from > 0 at 0 to ≤ 0 at hi
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if fill(passes * mid) > mid else (lo, mid)
    if not (lo > 0.0 and abs(fill(passes * lo) - lo) <= 1e-6 * lo):  # no fixed point
        raise ValueError(f"field: {passes} headland laps leave no field for {rows} rows")
    return lo


def headland_laps(polygon, spacing: float, laps: int) -> list[np.ndarray]:
    """The headland laps of the field ``polygon`` (M, 2) [m] (or its shapely geometry):
    lap ``i`` of ``laps`` flown around every ring of the field shrunk by
    ``(i + 1/2) · spacing`` [m] (mitred corners), outermost first. Each ring is closed (its
    first corner repeated last) and starts at the corner nearest the previous ring's end
    (the first: nearest home, the origin). **Returns:** the rings (M, 2) [m] in flying
    order. **Raises:** ``ValueError`` naming the field for a spacing ≤ 0, ``laps`` outside
    [0, :data:`MAX_LAPS`] or laps that leave no ring (the field too narrow for them)."""
    poly = check_polygon(polygon)
    spacing = as_number(spacing, "field.spacing")
    if spacing <= 0.0:
        raise ValueError(f"field.spacing must be > 0 m, got {spacing}")
    if not (float(laps) == int(laps) and 0 <= int(laps) <= MAX_LAPS):
        raise ValueError(
            f"field.headland_passes must be an integer in [0, {MAX_LAPS}], got {laps!r}"
        )
    out, here = [], np.zeros(2)
    for i in range(int(laps)):
        inner = poly.buffer(-(i + 0.5) * spacing, join_style="mitre")
        if inner.is_empty or inner.area <= 0.0:
            raise ValueError(
                f"field.headland_passes {laps}: lap {i + 1} at {(i + 0.5) * spacing:g} m inside "
                "the boundary leaves no ring (the field is too narrow for that many laps)"
            )
        for ring in rings(inner):
            ring = ring[:-1]  # open: the start is chosen, then closed again
            k = int(np.argmin(np.linalg.norm(ring - here, axis=1)))
            ring = np.concatenate([ring[k:], ring[:k], ring[k : k + 1]])
            out.append(ring)
            here = ring[-1]
    return out
