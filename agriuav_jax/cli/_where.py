"""Where a field command works (``agriuav spray``, ``agriuav plan``): ``--field WxL``,
``--field-file F`` or ``--plan F.plan`` and ``--home``, and the
:class:`~agriuav_jax.mission.settings.FieldMission` they and the rows' flags ask for."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from ..mission.settings import DRIFT_LEAD_IN, FieldMission


def field_size(text: str) -> tuple[float, float]:
    """``WxL`` [m] as (width, length); argparse's error otherwise."""
    import argparse

    m = re.fullmatch(r"\s*([0-9.eE+]+)\s*[xX]\s*([0-9.eE+]+)\s*", text)
    if not m:
        raise argparse.ArgumentTypeError(
            f"--field must be WxL in metres (e.g. 200x100), got {text!r}"
        )
    try:
        w, length = float(m.group(1)), float(m.group(2))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--field must be WxL in metres, got {text!r}") from None
    if not (w > 0 and length > 0 and w < 1e5 and length < 1e5):
        raise argparse.ArgumentTypeError(f"--field sides must be in (0, 1e5) m, got {text!r}")
    return w, length


def home(text: str) -> tuple[float, float, float]:
    """``LAT,LON[,ALT]`` [deg, deg, m AMSL] as (lat, lon, alt); argparse's error otherwise."""
    import argparse
    import math

    try:
        v = [float(x) for x in text.split(",")]
    except ValueError:
        v = []
    if len(v) == 2:
        v.append(0.0)
    if not (len(v) == 3 and all(math.isfinite(x) for x in v)
            and -90 <= v[0] <= 90 and -180 <= v[1] <= 180):  # fmt: skip
        raise argparse.ArgumentTypeError(
            f"--home must be LAT,LON[,ALT] in [-90, 90] and [-180, 180] deg, got {text!r}"
        )
    return v[0], v[1], v[2]


def add_where(s) -> None:
    """Where to spray: ``--field WxL``, ``--field-file F`` or ``--plan F.plan`` (one of
    them; a ``--plan`` may take its field from a ``--field-file``)."""
    where = s.add_mutually_exclusive_group()
    where.add_argument(
        "--field",
        type=field_size,
        metavar="WxL",
        help="a W (east) by L (north) [m] rectangle from home, e.g. 200x100",
    )
    s.add_argument(
        "--field-file",
        type=Path,
        metavar="F",
        help="a field boundary from farm software: GeoJSON (fiboa too), Shapefile, "
        "GeoPackage, KML (GDAL); holes and multipolygons kept, the rows split around them; "
        "the local frame at --home, else at the boundary's first vertex; with --plan, the "
        "field the plan's flight is judged on (docs/missions.md)",
    )
    s.add_argument(
        "--feature",
        default=None,
        metavar="ID",
        help="with --field-file: the feature that is the field, by its id attribute (fiboa's "
        "id; a KML placemark's name), else its feature id (default: the file's only polygon)",
    )
    where.add_argument(
        "--plan",
        type=Path,
        metavar="F.plan",
        help="a QGroundControl plan: its waypoints flown with the sprayer's state it sets "
        "(DO_SPRAYER/DO_SET_SERVO; a survey without them: the pump on its camera triggering, "
        "or along its transects) and each leg at the speed it sets (DO_CHANGE_SPEED; "
        "the vehicle's [spray] speed before the first), the field and swath of its survey "
        "(docs/missions.md); --angle and --spacing are the survey's",
    )
    s.add_argument(
        "--home",
        type=home,
        default=None,
        metavar="LAT,LON[,ALT]",
        help="where a --field's home is on the Earth [deg, deg, m AMSL] (a --field-file's "
        "local origin, default its first vertex): the job is then "
        "also written back as DIR/mission.plan (a --plan's home is its own)",
    )


def laps(text: str) -> int:
    """``--headland-passes``: an integer in [0, 10]; argparse's error otherwise."""
    import argparse

    from ..mission.coverage import MAX_LAPS

    try:
        n = int(text)
    except ValueError:
        n = -1
    if not 0 <= n <= MAX_LAPS:
        raise argparse.ArgumentTypeError(
            f"--headland-passes must be an integer in [0, {MAX_LAPS}], got {text!r}"
        )
    return n


def add_headland(s, default: float, what: str) -> None:
    """``--headland`` [m] (``default`` without laps, ``what`` says what the strip is) and
    ``--headland-passes N``: laps around the boundary with the spray on, the strip then
    ``N × --spacing`` wide (:attr:`~agriuav_jax.mission.settings.FieldMission.headland_passes`)."""
    from ._common import nonneg_float

    s.add_argument(
        "--headland",
        type=nonneg_float("--headland"),
        default=None,
        help=f"strip left along the boundary [m], {what} (default {default:g}; with "
        "--headland-passes N, N × --spacing: the laps' strip)",
    )
    s.add_argument(
        "--headland-passes",
        type=laps,
        default=0,
        metavar="N",
        help="laps flown around the boundary (and each hole) with the spray on before the "
        "rows, lap i at (i + 1/2) × --spacing inside it, so that the field's edges get their "
        "dose; the metrics then also cover the whole field (field_cv ...), and agriuav plan's "
        "loss is taken over it (default 0: none)",
    )


def headland_of(args, spacing: float) -> float:
    """The headland [m] the flags ask: ``--headland``, else the laps' strip
    (``--headland-passes × spacing``), else :class:`FieldMission`'s default."""
    if args.headland is not None:
        return args.headland
    if args.headland_passes:
        return args.headland_passes * spacing
    return FieldMission.headland


#: The hover before the route that ``--drift-compensation`` gives by default [s].
LEAD_IN = DRIFT_LEAD_IN


def add_guidance(s) -> None:
    """``--drift-compensation`` and its ``--lead-in`` (issue 50 §3)."""
    from ._common import nonneg_float

    s.add_argument(
        "--drift-compensation",
        action="store_true",
        help="the flight software moves the route upwind by the drift its own wind "
        "estimate predicts (the wind from the drag it holds against, × height / the "
        "pattern's settling speed; never the true wind), after a --lead-in hover for that "
        "estimate (default off)",
    )
    s.add_argument(
        "--lead-in",
        type=nonneg_float("--lead-in"),
        default=None,
        metavar="SECONDS",
        help="hover at the first row's start before the route, the spray off [s] (default "
        f"{LEAD_IN:g} with --drift-compensation, else 0)",
    )


def lead_in_of(args) -> float:
    """The hover before the route [s] the flags ask: ``--lead-in``, else :data:`LEAD_IN`
    with ``--drift-compensation``, else none."""
    given = getattr(args, "lead_in", None)
    if given is not None:
        return given
    return LEAD_IN if getattr(args, "drift_compensation", False) else 0.0


def mission_of(args):
    """The :class:`~agriuav_jax.mission.settings.FieldMission` the flags ask for, where it
    is in words (for the summary line) and what ``metrics.json`` records of the field: its
    headland [m] and laps, and a boundary file's feature, geodesic area [m²], CRS, parts
    and holes."""
    mission, where, record = _mission_and_record(args)
    laps = {"headland_m": mission.headland, "headland_passes": mission.headland_passes}
    return mission, where, {**laps, **record}


def _mission_and_record(args):
    from ..mission import rectangle_field
    from ..mission.spraying import mission_of_plan

    if args.plan is not None and args.home is not None:
        raise ValueError("--home goes with --field or --field-file: a --plan has its own home")
    if args.feature is not None and args.field_file is None:
        raise ValueError("--feature goes with --field-file")
    if args.field is None and args.field_file is None and args.plan is None:
        raise ValueError("where to spray: give --field WxL, --field-file F or --plan F.plan")
    if args.field is not None and args.field_file is not None:
        raise ValueError("--field and --field-file are two fields: give one")
    if args.plan is not None and args.headland_passes:
        raise ValueError(
            "--headland-passes goes with --field or --field-file: a --plan flies its own path"
        )
    if args.field_file is not None:
        return _mission_of_file(args)
    if args.plan is not None:
        mission = mission_of_plan(
            args.plan, headland_of(args, 0.0), args.rate, args.fill, args.height, args.terrain
        )
        mission = dataclasses.replace(mission, turn=args.turn, refill=args.refill).check()
        where = f"plan {args.plan.name}"
    else:
        mission = _flagged(args, polygon=rectangle_field(*args.field), home=args.home)
        where = f"{args.field[0]:g} x {args.field[1]:g} m"
    return mission, where, {}


def _flagged(args, **field) -> FieldMission:
    """The :class:`~agriuav_jax.mission.settings.FieldMission` of ``field`` (its polygon,
    parts, home) with the rows, tank and limits the flags set, checked."""
    return FieldMission(
        **field, angle=args.angle, spacing=args.spacing,
        headland=headland_of(args, args.spacing), headland_passes=args.headland_passes,
        lead_in=lead_in_of(args),
        rate=args.rate, fill=args.fill, turn=args.turn, refill=args.refill, height=args.height,
    ).check()  # fmt: skip


def _mission_of_file(args):
    """``--field-file``: the field of a boundary file
    (:func:`~agriuav_jax.mission.boundary.read_field`) as a
    :class:`~agriuav_jax.mission.settings.FieldMission`, where it is in words and its
    record (:func:`mission_of`)."""
    from ..mission.boundary import read_field
    from ..mission.spraying import mission_of_plan

    plan = None
    if args.plan is not None:  # the plan flown, judged on the file's field at its home
        plan = mission_of_plan(
            args.plan, headland_of(args, 0.0), args.rate, args.fill, args.height, args.terrain
        )
    b = read_field(args.field_file, args.feature, args.home if plan is None else plan.home)
    simple = len(b.parts) == 1 and len(b.parts[0]) == 1
    field = dict(polygon=b.parts[0][0], parts=None if simple else b.parts, home=b.home)
    if plan is not None:
        mission = dataclasses.replace(plan, **field, turn=args.turn, refill=args.refill).check()
    else:
        mission = _flagged(args, **field)
    holes = sum(len(p) - 1 for p in b.parts)
    shape = f", {len(b.parts)} parts" if len(b.parts) > 1 else ""
    shape += f", {holes} hole{'s' * (holes > 1)}" if holes else ""
    record = {"feature": b.feature, "field_area_m2": b.area_m2, "field_crs": b.crs,
              "field_parts": len(b.parts), "field_holes": holes}  # fmt: skip
    where = f"{args.field_file.name} ({b.feature}: {b.area_m2 / 1e4:.2f} ha{shape})"
    if plan is not None:
        where = f"plan {args.plan.name} on {where}"
    return mission, where, record
