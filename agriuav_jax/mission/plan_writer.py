"""The job written back as a QGroundControl plan (issue 49 §4; docs/missions.md, "The job
written back").

What ``agriuav spray`` flew, in QGroundControl's documented ``.plan`` format (``fileType``
"Plan", ``version`` 1, ``groundStation``, a ``mission`` of version 2 with its
``plannedHomePosition``, an empty ``geoFence`` and ``rallyPoints``):

- a take-off (``NAV_TAKEOFF`` 22) to the route's first point;
- with a field (a polygon), a survey complex item: the field's polygon, the rows' angle,
  the spacing (``CameraCalc.AdjustedFootprintSide``, a sprayer's swath), the height
  (``DistanceToSurface``), no turn-around, the rows as flown (``VisualTransectPoints``, each
  row's two ends) and, as its ``Items``, the route's waypoints with ``DO_SPRAYER`` on before
  each sprayed leg and off after it, and ``DO_CHANGE_SPEED`` where the leg speed changes;
- a return to launch (``NAV_RETURN_TO_LAUNCH`` 20).

The local North-West-Up positions go back to latitude, longitude and height above home by
:func:`~agriuav_jax.mission.plan.to_geodetic`, the inverse of the reader's conversion. Read
again (:func:`~agriuav_jax.mission.plan.read_plan`), the plan gives the same waypoints, the
same sprayed legs and the same field; flown with ``--plan``, the same liquid and CV. A
mission's refills are not in it: the trips home are the ground crew's, not the route's.
"""

from __future__ import annotations

import numpy as np

from .plan import DO_CHANGE_SPEED, DO_SPRAYER, NAV_RTL, NAV_TAKEOFF, NAV_WAYPOINT, to_geodetic

__all__ = ["job_plan"]


def _simple(command: int, params: list, frame: int = 2) -> dict:
    return {"type": "SimpleItem", "command": command, "frame": frame, "params": params,
            "autoContinue": True}  # fmt: skip


def _nav(command: int, geo) -> dict:
    """A navigation item to ``geo`` = (lat [deg], lon [deg], height above home [m])."""
    lat, lon, h = (float(v) for v in geo)
    return _simple(command, [0, 0, 0, None, lat, lon, h], frame=3)


def _route_items(geo: np.ndarray, spray: np.ndarray, speeds: np.ndarray) -> list[dict]:
    """The items of a route of waypoints ``geo`` (W, 3), its legs' ``spray`` (W − 1,) and
    ``speeds`` (W − 1,) [m/s]: each leg's speed and sprayer state set before it, the sprayer
    off at the end."""
    items, on, speed = [], False, None
    for k in range(len(geo) - 1):
        if speeds[k] != speed:
            speed = float(speeds[k])
            items.append(_simple(DO_CHANGE_SPEED, [1, speed, -1, 0, 0, 0, 0]))
        if bool(spray[k]) != on:
            on = bool(spray[k])
            items.append(_simple(DO_SPRAYER, [int(on), 0, 0, 0, 0, 0, 0]))
        items.append(_nav(NAV_WAYPOINT, geo[k + 1]))
    if on:
        items.append(_simple(DO_SPRAYER, [0, 0, 0, 0, 0, 0, 0]))
    return items


def job_plan(home, route, mission, speed: float) -> dict:
    """The ``.plan`` (a JSON-ready dict) of ``route`` (a
    :class:`~agriuav_jax.mission.spraying.SprayPlan` without refills: its ``waypoints``
    (W, 3) [m], ``spray`` and ``speeds``, ``rows``, ``height``) flown for ``mission`` (its
    ``polygon``, ``angle``, ``spacing``) from ``home`` = ``(lat [deg], lon [deg], alt [m
    AMSL])`` at the cruise ``speed`` [m/s] (module docstring)."""
    lat0, lon0, alt0 = (float(v) for v in home)
    geo = to_geodetic(home, np.asarray(route.waypoints, float))
    route_items = _route_items(geo, np.asarray(route.spray, bool), np.asarray(route.speeds, float))
    items = [_nav(NAV_TAKEOFF, geo[0])]
    if mission.polygon is not None:

        def ground(xy):  # [lat, lon] pairs of local (n, 2) points at the route's height
            up = np.column_stack([xy, np.full(len(xy), route.height)])
            return to_geodetic(home, up)[:, :2].tolist()

        rows = np.asarray(route.rows, float).reshape(-1, 2)
        items.append({
            "type": "ComplexItem",
            "complexItemType": "survey",
            "version": 5,
            "angle": float(mission.angle),
            "entryLocation": 0,
            "flyAlternateTransects": False,
            "splitConcavePolygons": False,
            "polygon": ground(np.asarray(mission.polygon, float)),
            "TransectStyleComplexItem": {
                "CameraCalc": {
                    "AdjustedFootprintFrontal": float(mission.spacing),
                    "AdjustedFootprintSide": float(mission.spacing),
                    "CameraName": "Manual (no camera specs)",
                    "DistanceToSurface": float(route.height),
                    "DistanceToSurfaceRelative": True,
                    "version": 1,
                },
                "CameraShots": 0,
                "CameraTriggerInTurnAround": False,
                "FollowTerrain": False,
                "HoverAndCapture": False,
                "Refly90Degrees": False,
                "TurnAroundDistance": 0.0,
                "VisualTransectPoints": ground(rows) if len(rows) else [],
                "Items": route_items,
                "version": 1,
            },
        })  # fmt: skip
    else:
        items += route_items
    items.append(_simple(NAV_RTL, [0, 0, 0, 0, 0, 0, 0]))
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "agriuav-jax",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "version": 2,
            "firmwareType": 12,  # PX4
            "vehicleType": 2,  # a quadrotor
            "cruiseSpeed": float(speed),
            "hoverSpeed": float(speed),
            "plannedHomePosition": [lat0, lon0, alt0],
            "items": items,
        },
    }
