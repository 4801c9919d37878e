"""QGroundControl ``.plan`` files in this simulator's frame (issue 30 §1; docs/missions.md).

A plan (QGroundControl's documented JSON: ``fileType`` "Plan", a ``mission`` with its
``plannedHomePosition`` ``[lat, lon, alt AMSL]`` and its ``items``) becomes a :class:`Plan`:
the positions the vehicle flies through, in metres in the local North-West-Up frame at the
planned home (x north, y west, z up from home; the simulator's frame), with the speed and
the sprayer's state in force at each, and the plan's survey areas.

**Geodetic to local.** PROJ's topocentric conversion (pyproj): latitude, longitude and
ellipsoidal height to Earth-centred Cartesian (WGS 84), then to the east-north-up frame
whose origin is the home position, then turned to north-west-up. Heights are the plan's:
relative to home (``frame`` 3, QGroundControl's default), above mean sea level (``frame``
0, taken relative to the home's altitude), or above the terrain (``frame`` 10) on a flat
ground at the home's altitude (``terrain="flat"``, the CLI's ``--terrain flat``); without a
terrain, frame 10 is refused, naming the item.

**Items.** Simple items by their MAVLink command:

- ``NAV_TAKEOFF`` (22), ``NAV_WAYPOINT`` (16), ``NAV_LAND`` (21): positions (``params[4:7]``:
  latitude, longitude, altitude); a take-off with no latitude/longitude climbs over home;
  ``NAV_RETURN_TO_LAUNCH`` (20) flies back over home at the current height and lands;
- ``NAV_LOITER_TIME`` (19) and ``NAV_LOITER_TURNS`` (18): a position held for
  ``params[0]`` seconds, or for the time of ``params[0]`` turns of radius ``params[2]`` at
  the speed in force (the plan's hover speed without one), at rest there; a waypoint's hold
  time (``params[0]``) likewise; ``NAV_DELAY`` (93): a hold of ``params[0]`` seconds where
  the vehicle is (a hold at the last position ends the mission there);
- ``DO_JUMP`` (177): back to the item whose ``doJumpId`` is ``params[0]``, ``params[1]``
  times more (a repeat of −1, forever, is refused; the items read stay under
  :data:`MAX_ITEMS_READ`);
- ``CONDITION_YAW`` (115), ``DO_SET_ROI_LOCATION`` (195), ``DO_SET_ROI`` (201, modes 0 and
  3) and ``DO_SET_ROI_NONE`` (197): the heading asked at each waypoint from there on
  (:attr:`Waypoint.yaw`: towards the region of interest, or the yaw given; a waypoint's own
  yaw, ``params[3]``, where no region of interest is set). The controllers of this project
  hold the paper's yaw setpoint ψ_ref = 0 (SPEC §5): the heading is kept with the plan,
  in the per-waypoint metrics, not flown;
- ``DO_GRIPPER`` (211) and ``DO_WINCH`` (42600): a payload released (gripper release,
  winch deliver or abandon-line) or taken on (grab, load-payload) where the vehicle is,
  after the time it has held there (:attr:`Waypoint.payload`); the mass comes from the
  user (``agriuav simulate --plan --payload KG``);
- ``DO_CHANGE_SPEED`` (178): the ground speed ``params[1]`` [m/s] from there on (−1: the
  plan's default);
- ``DO_SPRAYER`` (216): the sprayer on (``params[0]`` 1) or off (0); ``DO_SET_SERVO``
  (183): on at a PWM of 1500 µs or more, off below (a sprayer pump on a servo output, as
  ArduPilot's and PX4's users wire it);
- the camera commands a survey generates (``DO_SET_CAM_TRIGG_DIST`` 206,
  ``DO_DIGICAM_CONTROL`` 203, ``SET_CAMERA_MODE`` 530, ``IMAGE_START_CAPTURE`` 2000,
  ``IMAGE_STOP_CAPTURE`` 2001) do not change the flight; the camera's triggering
  (206 at a distance > 0, or 2000, until 206 at 0, or 2001) is kept per waypoint.

**Where the pump runs** (:attr:`Plan.spray_mode`, issue 49 §1). A plan that commands its
sprayer (``DO_SPRAYER`` or ``DO_SET_SERVO`` anywhere) is sprayed as it commands:
``"sprayer"``. A survey saved by QGroundControl has no sprayer command, only its camera
triggering, and sprayer users fly it as it is, the pump on the camera's trigger output:
``"camera"``, the spray on where the camera triggers. A survey without camera triggering is
sprayed along each of its transects (its legs between a transect's two ends): ``"transects"``.
A plan with none of these never sprays: ``"none"``.

**MAVLink's "keep the current value".** A parameter QGroundControl saves as ``null`` (NaN in
MAVLink) keeps what is in force: a waypoint's altitude keeps the height, a
``DO_CHANGE_SPEED``'s speed keeps the speed, a waypoint's latitude and longitude keep the
position (a take-off's: over home), its yaw (``params[3]``) asks none. A waypoint's
acceptance radius (``params[1]``, 0 or unset: :data:`ACCEPTANCE_RADIUS`) is how close the
flight must come to it to have reached it (the per-waypoint metrics of ``agriuav simulate
--plan``); the reference flies through each waypoint itself.

Survey complex items (``complexItemType`` "survey"): the ``polygon``, the transect
``angle`` [deg, QGroundControl's], the spacing (``CameraCalc.AdjustedFootprintSide`` [m],
the side footprint, which is the spacing for a manual camera and a sprayer's swath), the
height (``CameraCalc.DistanceToSurface`` [m]), the ``TurnAroundDistance`` [m] and the
transects QGroundControl generated (``VisualTransectPoints``); the positions flown are the
survey's own simple ``Items``.

Anything else is refused with a ``ValueError`` naming the item (``mission.items[i]``) and
the field (an unknown command, a missing home, a spacing ≤ 0, a polygon of fewer than three
corners or one whose edges cross, a latitude beyond ±90°...).
"""

from __future__ import annotations

import dataclasses
import functools
import os

import numpy as np

from ..io import as_number, read_json, short_repr, user_file
from .coverage import check_polygon

__all__ = ["Plan", "Survey", "Waypoint", "plan_from_dict", "read_plan", "to_local", "to_geodetic"]

#: MAVLink commands (MAV_CMD) a plan may hold.
NAV_WAYPOINT, NAV_RTL, NAV_LAND, NAV_TAKEOFF = 16, 20, 21, 22
DO_CHANGE_SPEED, DO_SET_SERVO, DO_SPRAYER = 178, 183, 216
DO_SET_CAM_TRIGG_DIST, IMAGE_START_CAPTURE, IMAGE_STOP_CAPTURE = 206, 2000, 2001
CAMERA_COMMANDS = {206, 203, 530, 2000, 2001}
#: How close [m] a leg's ends must lie to a transect's two ends to be that transect.
TRANSECT_TOLERANCE = 0.5
#: The longest hold a plan's item may ask [s] (a day: beyond it, a typo).
MAX_HOLD = 86400.0
#: The highest a plan may fly above home [m]: a multicopter's mission ceiling, ten times
#: the 120 m most regulators allow (a plan at 100 km is a typo, not a flight).
MAX_HEIGHT = 1200.0
#: The fastest a plan may ask [m/s] (``DO_CHANGE_SPEED``, its cruise and hover speeds):
#: twice PX4's ``MPC_XY_VEL_MAX`` default (12 m/s).
MAX_SPEED = 24.0
#: The most positions a plan may hold, its surveys' items included (a route's own limit,
#: ``agriuav spray --max-waypoints``, is checked after).
MAX_WAYPOINTS = 50_000
#: The most items a plan's jumps may make the reader go through (counted before any is read).
MAX_ITEMS_READ = 10_000
NAV_LOITER_TURNS, NAV_LOITER_TIME, NAV_DELAY, DO_JUMP = 18, 19, 93, 177
CONDITION_YAW, DO_SET_ROI_LOCATION, DO_SET_ROI_NONE, DO_SET_ROI = 115, 195, 197, 201
DO_GRIPPER, DO_WINCH = 211, 42600
#: ``WINCH_ACTIONS`` that leave the payload behind (DELIVER, ABANDON_LINE) or take one on
#: (LOAD_PAYLOAD); the others (relax, length, rate, lock, hold, retract, load line) do not
#: change the mass.
WINCH_RELEASE, WINCH_LOAD = (4, 8), 9
#: The acceptance radius [m] of a waypoint that gives none (ArduPilot's ``WPNAV_RADIUS``).
ACCEPTANCE_RADIUS = 2.0
_NAV = {NAV_WAYPOINT: "waypoint", NAV_LAND: "land", NAV_TAKEOFF: "takeoff", NAV_RTL: "rtl",
        NAV_LOITER_TIME: "loiter", NAV_LOITER_TURNS: "loiter"}  # fmt: skip

#: MAV_FRAME of a position: heights relative to home (3) or above mean sea level (0);
#: 2 (MISSION) for commands without a position.
_FRAMES = {0: "amsl", 3: "relative", 2: "mission", 10: "terrain"}


@dataclasses.dataclass(frozen=True)
class Waypoint:
    """One position the plan flies through: ``position`` (3,) [m], local North-West-Up from
    home; ``kind`` "takeoff", "waypoint", "loiter", "land", "rtl" or "survey"; ``speed`` [m/s] in
    force on the way to it (``None``: the plan's default); ``spray``: the pump's state on
    the way to it (:attr:`Plan.spray_mode`); ``item``: the index in ``mission.items`` it
    comes from; ``camera``: whether the camera was triggering on the way to it; ``hold``
    [s]: at rest there before flying on (a waypoint's hold time, a loiter, a delay);
    ``radius`` [m]: its acceptance radius (``params[1]``; :data:`ACCEPTANCE_RADIUS` where
    it gives none); ``yaw`` [deg, compass]: the heading asked there (towards the region of
    interest, a ``CONDITION_YAW`` or the waypoint's own yaw; ``None``: none asked);
    ``payload``: what the vehicle does with its payload there, ``(seconds after arriving,
    change, item)``, change −1 a release (``DO_GRIPPER`` release, ``DO_WINCH`` deliver), +1
    a payload taken on, ``item`` the index of the command in ``mission.items``."""

    position: np.ndarray
    kind: str
    speed: float | None
    spray: bool
    item: int
    camera: bool = False
    hold: float = 0.0
    radius: float = ACCEPTANCE_RADIUS
    yaw: float | None = None
    payload: tuple[tuple[float, int, int], ...] = ()


@dataclasses.dataclass(frozen=True)
class Survey:
    """A survey area: ``polygon`` (M, 2) [m] (north, west) corners; ``angle`` [deg] the
    transect angle as QGroundControl gives it; ``spacing`` [m] between transects;
    ``altitude`` [m] above home; ``turnaround`` [m] flown past each transect's end;
    ``transects`` (K, 2) [m] the points QGroundControl generated (``VisualTransectPoints``);
    ``item``: its index in ``mission.items``."""

    polygon: np.ndarray
    angle: float
    spacing: float
    altitude: float
    turnaround: float
    transects: np.ndarray
    item: int


@dataclasses.dataclass(frozen=True)
class Plan:
    """A QGroundControl plan in the local frame: ``home`` ``(lat [deg], lon [deg], alt
    [m AMSL])``; ``waypoints`` in flight order; ``surveys``; ``cruise_speed`` and
    ``hover_speed`` [m/s] (the plan's defaults); ``spray_mode`` what switches the pump
    (module docstring: ``"sprayer"``, ``"camera"``, ``"transects"`` or ``"none"``)."""

    home: tuple[float, float, float]
    waypoints: tuple[Waypoint, ...]
    surveys: tuple[Survey, ...]
    cruise_speed: float
    hover_speed: float
    spray_mode: str = "sprayer"

    def positions(self) -> np.ndarray:
        """(N, 3) [m]: every waypoint's position, in flight order."""
        return np.stack([w.position for w in self.waypoints])


def to_local(home, lat, lon, height) -> np.ndarray:
    """Geodetic ``lat``, ``lon`` [deg] (arrays of one shape) at ``height`` [m] above the
    home's ellipsoidal height, to local North-West-Up [m] at ``home`` = ``(lat, lon, alt)``:
    (*shape, 3). PROJ's topocentric conversion (module docstring)."""
    h0 = float(home[2])
    lat, lon, h = np.broadcast_arrays(*(np.asarray(v, float) for v in (lat, lon, height)))
    east, north, up = _topocentric(home).transform(lat, lon, h0 + h)
    return np.stack([north, -np.asarray(east), up], axis=-1)


def to_geodetic(home, local) -> np.ndarray:
    """Local North-West-Up ``local`` (..., 3) [m] at ``home`` = ``(lat, lon, alt)`` back to
    geodetic (..., 3): latitude, longitude [deg] and the height [m] above the home's
    ellipsoidal height; the inverse of :func:`to_local` (the same PROJ pipeline)."""
    p = np.asarray(local, float)
    lat, lon, h = _topocentric(home).transform(
        p[..., 1] * -1.0, p[..., 0], p[..., 2], direction="INVERSE"
    )
    return np.stack([lat, lon, np.asarray(h) - float(home[2])], axis=-1)


def _topocentric(home):
    """PROJ's pipeline from latitude, longitude [deg] and ellipsoidal height [m] to east,
    north, up [m] at ``home`` = ``(lat, lon, alt)`` (module docstring), as a Transformer
    (one per home, kept: a plan converts each of its items at one home)."""
    return _topocentric_at(*(float(v) for v in home))


@functools.lru_cache(maxsize=16)
def _topocentric_at(lat0: float, lon0: float, h0: float):
    from pyproj import Transformer

    pipeline = (
        "+proj=pipeline +step +proj=axisswap +order=2,1 "
        "+step +proj=unitconvert +xy_in=deg +xy_out=rad "
        "+step +proj=cart +ellps=WGS84 "
        f"+step +proj=topocentric +ellps=WGS84 +lat_0={lat0!r} +lon_0={lon0!r} +h_0={h0!r}"
    )
    return Transformer.from_pipeline(pipeline)


def _field(obj, key: str, where: str, kind=None):
    if not isinstance(obj, dict):
        raise ValueError(f"{where} must be a JSON object, got {short_repr(obj)}")
    if key not in obj:
        raise ValueError(f"{where}.{key} is missing")
    value = obj[key]
    if kind is not None and not isinstance(value, kind):
        raise ValueError(f"{where}.{key} must be a {kind.__name__}, got {short_repr(value)}")
    return value


def _lat_lon(pair, where: str) -> tuple[float, float]:
    if not isinstance(pair, list) or len(pair) < 2:
        raise ValueError(f"{where} must be [latitude, longitude], got {short_repr(pair)}")
    lat, lon = as_number(pair[0], f"{where}[0] (latitude)"), as_number(pair[1], f"{where}[1]")
    if not -90.0 <= lat <= 90.0:
        raise ValueError(f"{where}[0] (latitude) must lie in [-90, 90] deg, got {lat!r}")
    if not -180.0 <= lon <= 180.0:
        raise ValueError(f"{where}[1] (longitude) must lie in [-180, 180] deg, got {lon!r}")
    return lat, lon


def _home(mission: dict) -> tuple[float, float, float]:
    where = "mission.plannedHomePosition"
    raw = mission.get("plannedHomePosition")
    if raw is None:
        raise ValueError(f"{where} is missing: a plan needs its home position")
    if not isinstance(raw, list) or len(raw) != 3:
        raise ValueError(f"{where} must be [latitude, longitude, altitude], got {short_repr(raw)}")
    lat, lon = _lat_lon(raw[:2], where)
    return lat, lon, as_number(raw[2], f"{where}[2] (altitude)")


class _Reader:
    """The flight state while the items are read: the current height, speed and sprayer."""

    def __init__(self, home, survey_height: float | None = None, hover: float = 5.0,
                 terrain: str | None = None):  # fmt: skip
        self.home = home
        self.terrain = terrain  # "flat": heights above the terrain are above home
        self.hover = hover  # the plan's hover speed [m/s]: a loiter's turns without a speed
        self.height = 0.0
        self.speed: float | None = None
        self.spray = False
        self.sprayer = False  # a DO_SPRAYER or DO_SET_SERVO was read
        self.camera = False  # the camera triggering
        self.survey_height = survey_height
        self.waypoints: list[Waypoint] = []
        self.surveys: list[Survey] = []
        self.roi: np.ndarray | None = None  # the region of interest (3,) [m], if one is set
        self.heading: float | None = None  # a CONDITION_YAW's heading [deg], if one is set
        self.pending: list[tuple[float, int, int]] = []  # payload changes before any position

    def add(self, position: np.ndarray, kind: str, item: int, hold: float = 0.0,
            radius: float = ACCEPTANCE_RADIUS, yaw: float | None = None) -> None:  # fmt: skip
        if self.roi is not None:  # facing the region of interest from there
            d = self.roi[:2] - position[:2]
            yaw = float(np.degrees(np.arctan2(-d[1], d[0]))) if np.any(d) else yaw
        elif yaw is None:
            yaw = self.heading
        if len(self.waypoints) >= MAX_WAYPOINTS:
            raise ValueError(
                f"mission.items[{item}]: the plan holds more than {MAX_WAYPOINTS} positions (its "
                "surveys' items and its jumps included), more than a plan is read for"
            )
        payload, self.pending = tuple(self.pending), []
        w = Waypoint(position, kind, self.speed, self.spray, item, self.camera, hold, radius,
                     yaw, payload)  # fmt: skip
        self.waypoints.append(w)

    def look(self, command: int, params: list, where: str) -> None:
        """The heading asked from here on: ``CONDITION_YAW`` (115: ``params[0]`` [deg],
        absolute, or relative (``params[3]`` 1) in the direction ``params[2]``, −1
        counter-clockwise), ``DO_SET_ROI_LOCATION`` (195, or ``DO_SET_ROI`` (201) in mode 3,
        a location: ``params[4:7]``), ``DO_SET_ROI_NONE`` (197, or 201 in mode 0)."""
        if command == CONDITION_YAW:
            angle = as_number(_param(params, 0, where), f"{where}.params[0] (angle)")
            if not 0.0 <= angle <= 360.0:
                raise ValueError(f"{where}.params[0] (angle) must lie in [0, 360] deg, got {angle}")
            relative = not _unset(_param(params, 3, where)) and params[3] == 1
            turn = -1.0 if not _unset(_param(params, 2, where)) and params[2] == -1 else 1.0
            base = (self.waypoints[-1].yaw if self.waypoints else None) or 0.0
            self.heading = (base + turn * angle) % 360.0 if relative else angle % 360.0
            self.roi = None
            return
        mode = 3 if command == DO_SET_ROI_LOCATION else 0 if command == DO_SET_ROI_NONE else None
        if mode is None:
            mode = as_number(_param(params, 0, where), f"{where}.params[0] (ROI mode)")
            if mode not in (0.0, 3.0):
                raise ValueError(
                    f"{where}.params[0] (ROI mode) must be 0 (none) or 3 (a location), got {mode:g}"
                )
        if mode == 0:
            self.roi = None
            return
        height = self.height
        if not _unset(_param(params, 6, where)):
            height = as_number(params[6], f"{where}.params[6] (altitude)")
        lat, lon = _lat_lon(params[4:6], f"{where}.params[4:6]")
        self.roi = to_local(self.home, lat, lon, height)

    def payload(self, command: int, params: list, i: int, where: str) -> None:
        """A payload released or taken on where the vehicle is, after the time it has held
        there so far: ``DO_GRIPPER`` (211: ``params[1]`` 0 release, 1 grab), ``DO_WINCH``
        (42600: ``params[1]`` a ``WINCH_ACTIONS``, :data:`WINCH_RELEASE` and
        :data:`WINCH_LOAD` change the mass)."""
        action = as_number(_param(params, 1, where), f"{where}.params[1] (action)")
        if command == DO_GRIPPER:
            if action not in (0.0, 1.0):
                raise ValueError(f"{where}.params[1] (action) must be 0 (release) or 1 (grab), "
                                 f"got {action:g}")  # fmt: skip
            change = -1 if action == 0.0 else 1
        else:
            if not (action == int(action) and 0 <= action <= 9):
                raise ValueError(f"{where}.params[1] (winch action) must be 0 to 9, got {action:g}")
            change = -1 if action in WINCH_RELEASE else 1 if action == WINCH_LOAD else 0
        if change == 0:
            return
        if not self.waypoints:
            self.pending.append((0.0, change, i))
            return
        last = self.waypoints[-1]
        event = (last.hold, change, i)
        self.waypoints[-1] = dataclasses.replace(last, payload=(*last.payload, event))

    def hold(self, command: int, params: list, where: str) -> float:
        """The seconds a navigation item holds at its position: a waypoint's hold time
        (``params[0]``), a loiter's time (19: ``params[0]`` [s]) or turns (18: ``params[0]``
        turns of ``params[2]`` [m] radius at the speed in force, else the hover speed)."""
        if command not in (NAV_WAYPOINT, NAV_LOITER_TIME, NAV_LOITER_TURNS):
            return 0.0
        first = _param(params, 0, where)
        what = {NAV_WAYPOINT: "hold", NAV_LOITER_TIME: "time", NAV_LOITER_TURNS: "turns"}[command]
        value = 0.0 if _unset(first) else as_number(first, f"{where}.params[0] ({what})")
        if not 0.0 <= value <= MAX_HOLD:
            raise ValueError(
                f"{where}.params[0] ({what}) must lie in [0, {MAX_HOLD:g}], got {value}"
            )
        if command != NAV_LOITER_TURNS:
            return value
        radius = as_number(_param(params, 2, where), f"{where}.params[2] (radius)")
        seconds = value * 2.0 * np.pi * abs(radius) / (self.speed or self.hover)
        if seconds > MAX_HOLD:
            raise ValueError(
                f"{where}: {value:g} turns of {abs(radius):g} m take {seconds:.0f} s, over "
                f"{MAX_HOLD:g} s"
            )
        return seconds

    def radius_yaw(self, command: int, params: list, where: str) -> tuple[float, float | None]:
        """A waypoint's acceptance radius (``params[1]`` [m]; unset or 0: the default) and
        yaw (``params[3]`` [deg]; unset: none asked); other items' are the defaults."""
        if command != NAV_WAYPOINT or len(params) < 4:
            return ACCEPTANCE_RADIUS, None
        radius = ACCEPTANCE_RADIUS
        if not _unset(params[1]):
            radius = as_number(params[1], f"{where}.params[1] (acceptance radius)")
            if not 0.0 <= radius <= 1000.0:
                raise ValueError(
                    f"{where}.params[1] (acceptance radius) must lie in [0, 1000] m, got {radius}"
                )
            radius = radius or ACCEPTANCE_RADIUS
        yaw = None
        if not _unset(params[3]):
            yaw = as_number(params[3], f"{where}.params[3] (yaw)")
            if not -360.0 <= yaw <= 360.0:
                raise ValueError(f"{where}.params[3] (yaw) must lie in [-360, 360] deg, got {yaw}")
            yaw %= 360.0
        return radius, yaw

    def position(self, item: dict, where: str, kind: str, in_survey: bool = False) -> np.ndarray:
        frame = item.get("frame", 3)
        if frame == 10 and self.terrain != "flat":
            raise ValueError(
                f"{where}.frame 10 (above the terrain) needs a terrain: terrain='flat' flies it "
                "over a flat ground at the home's altitude"
            )
        if frame not in (0, 3, 10):
            raise ValueError(
                f"{where}.frame must be 3 (heights relative to home), 0 (above mean sea "
                f"level) or 10 (above the terrain), got {short_repr(frame)}"
            )
        params = _field(item, "params", where, list)
        if len(params) != 7:
            raise ValueError(f"{where}.params must hold 7 values, got {len(params)}")
        if _unset(params[6]):  # MAVLink's NaN: the height in force
            height = self.height
        else:
            height = as_number(params[6], f"{where}.params[6] (altitude)")
            if frame == 0:
                height -= self.home[2]
        if in_survey and self.survey_height is not None:
            height = self.survey_height  # the survey flown at another height (--height)
        if not height >= 0.0:
            raise ValueError(
                f"{where}.params[6] (altitude) puts the vehicle {-height:.4g} m under the "
                "ground at home: the ground is flat at z = 0 and a path may not go under it"
            )
        if height > MAX_HEIGHT:
            raise ValueError(
                f"{where}.params[6] (altitude) is {height:.4g} m above home, over the "
                f"{MAX_HEIGHT:g} m a plan may fly (a typo? QGroundControl's heights are metres)"
            )
        self.height = height
        if _unset(params[4]) and _unset(params[5]):  # MAVLink's NaN: where the vehicle is
            if kind == "takeoff" or not self.waypoints:
                return np.array([0.0, 0.0, height])  # straight up over home
            return np.array([*self.waypoints[-1].position[:2], height])
        lat, lon = _lat_lon(params[4:6], f"{where}.params[4:6]")
        return to_local(self.home, lat, lon, height)

    def simple(self, item: dict, i: int, where: str, in_survey: int | None = None) -> None:
        command = _field(item, "command", where)
        if isinstance(command, bool) or not isinstance(command, int):
            raise ValueError(f"{where}.command must be an integer, got {short_repr(command)}")
        params = item.get("params", [])
        if command in _NAV:
            kind = "survey" if in_survey is not None else _NAV[command]
            if command == NAV_RTL:  # back over home at the current height, then land there
                self.add(np.array([0.0, 0.0, self.height]), kind, i)
                self.height = 0.0
                pos, kind = np.zeros(3), "land"
            else:
                pos = self.position(item, where, kind, in_survey is not None)
            radius, yaw = self.radius_yaw(command, params, where)
            self.add(pos, kind, i, self.hold(command, params, where), radius, yaw)
        elif command in (CONDITION_YAW, DO_SET_ROI_LOCATION, DO_SET_ROI_NONE, DO_SET_ROI):
            self.look(command, params, where)
        elif command in (DO_GRIPPER, DO_WINCH):
            self.payload(command, params, i, where)
        elif command == NAV_DELAY:  # at rest where it is, for params[0] seconds
            delay = as_number(_param(params, 0, where), f"{where}.params[0] (delay)")
            if not 0.0 <= delay <= MAX_HOLD:
                raise ValueError(
                    f"{where}.params[0] (delay) must lie in [0, {MAX_HOLD:g}] s (a time of day, "
                    f"-1, is not flown), got {delay}"
                )
            if self.waypoints:
                last = self.waypoints[-1]
                self.waypoints[-1] = dataclasses.replace(last, hold=last.hold + delay)
        elif command == DO_CHANGE_SPEED:
            if _unset(_param(params, 1, where)):  # MAVLink's NaN: the speed in force
                return
            speed = as_number(_param(params, 1, where), f"{where}.params[1] (speed)")
            if speed != -1.0 and not 0.0 < speed <= MAX_SPEED:
                raise ValueError(
                    f"{where}.params[1] (speed) must be in (0, {MAX_SPEED:g}] m/s (or -1), got "
                    f"{speed}"
                )
            self.speed = None if speed == -1.0 else speed
        elif command == DO_SPRAYER:
            on = as_number(_param(params, 0, where), f"{where}.params[0] (sprayer)")
            if on not in (0.0, 1.0):
                raise ValueError(f"{where}.params[0] (sprayer) must be 0 or 1, got {on}")
            self.spray, self.sprayer = on == 1.0, True
        elif command == DO_SET_SERVO:
            pwm = as_number(_param(params, 1, where), f"{where}.params[1] (PWM)")
            if not 0.0 <= pwm <= 3000.0:
                raise ValueError(f"{where}.params[1] (PWM) must lie in [0, 3000] µs, got {pwm}")
            self.spray, self.sprayer = pwm >= 1500.0, True
        elif command == DO_SET_CAM_TRIGG_DIST:
            distance = as_number(_param(params, 0, where), f"{where}.params[0] (distance)")
            if distance < 0.0:
                raise ValueError(f"{where}.params[0] (distance) must be >= 0 m, got {distance}")
            self.camera = distance > 0.0
        elif command in (IMAGE_START_CAPTURE, IMAGE_STOP_CAPTURE):
            self.camera = command == IMAGE_START_CAPTURE
        elif command not in CAMERA_COMMANDS:
            known = sorted(
                {*_NAV, NAV_DELAY, DO_JUMP, DO_CHANGE_SPEED, DO_SET_SERVO, DO_SPRAYER,
                 *CAMERA_COMMANDS, CONDITION_YAW, DO_SET_ROI_LOCATION, DO_SET_ROI_NONE,
                 DO_SET_ROI, DO_GRIPPER, DO_WINCH}
            )  # fmt: skip
            raise ValueError(f"{where}.command {command} is not one this simulator flies ({known})")

    def survey(self, item: dict, i: int, where: str) -> None:
        kind = _field(item, "complexItemType", where, str)
        if kind != "survey":
            raise ValueError(f"{where}.complexItemType must be 'survey', got {short_repr(kind)}")
        polygon = _field(item, "polygon", where, list)
        if len(polygon) < 3:
            raise ValueError(f"{where}.polygon needs at least 3 corners, got {len(polygon)}")
        corners = [_lat_lon(p, f"{where}.polygon[{k}]") for k, p in enumerate(polygon)]
        angle = as_number(_field(item, "angle", where), f"{where}.angle")
        ts = _field(item, "TransectStyleComplexItem", where, dict)
        tw = f"{where}.TransectStyleComplexItem"
        calc = _field(ts, "CameraCalc", tw, dict)
        spacing = as_number(
            _field(calc, "AdjustedFootprintSide", f"{tw}.CameraCalc"),
            f"{tw}.CameraCalc.AdjustedFootprintSide (spacing)",
        )
        if spacing <= 0.0:
            raise ValueError(
                f"{tw}.CameraCalc.AdjustedFootprintSide (spacing) must be > 0 m, got {spacing}"
            )
        altitude = as_number(
            _field(calc, "DistanceToSurface", f"{tw}.CameraCalc"),
            f"{tw}.CameraCalc.DistanceToSurface (height)",
        )
        if self.survey_height is not None:
            altitude = self.survey_height
        if not 0.0 < altitude <= MAX_HEIGHT:
            raise ValueError(
                f"{tw}.CameraCalc.DistanceToSurface (height) must be in (0, {MAX_HEIGHT:g}] m, "
                f"got {altitude}"
            )
        turnaround = as_number(_field(ts, "TurnAroundDistance", tw), f"{tw}.TurnAroundDistance")
        if turnaround < 0.0:
            raise ValueError(f"{tw}.TurnAroundDistance must be >= 0 m, got {turnaround}")
        visual = _field(ts, "VisualTransectPoints", tw, list)
        points = [_lat_lon(p, f"{tw}.VisualTransectPoints[{k}]") for k, p in enumerate(visual)]
        lat, lon = np.array(corners).T
        poly = to_local(self.home, lat, lon, altitude)[:, :2]
        check_polygon(poly, f"{where}.polygon")  # no edge crossing another
        if points:
            plat, plon = np.array(points).T
            transects = to_local(self.home, plat, plon, altitude)[:, :2]
        else:
            transects = np.zeros((0, 2))
        self.surveys.append(Survey(poly, angle, spacing, altitude, turnaround, transects, i))
        for k, sub in enumerate(_field(ts, "Items", tw, list)):
            sw = f"{tw}.Items[{k}]"
            if _field(sub, "type", sw) != "SimpleItem":
                got = short_repr(sub.get("type"))
                raise ValueError(f"{sw}.type must be 'SimpleItem', got {got}")
            self.simple(sub, i, sw, in_survey=i)


def _param(params, k: int, where: str):
    if not isinstance(params, list) or len(params) <= k:
        raise ValueError(f"{where}.params[{k}] is missing")
    return params[k]


def plan_from_dict(
    data, where: str = "plan", survey_height: float | None = None, terrain: str | None = None
) -> Plan:
    """A :class:`Plan` from a parsed ``.plan`` file (module docstring), its surveys flown at
    ``survey_height`` [m] above home where given (their own ``DistanceToSurface`` by
    default), heights above the ``terrain`` (``"flat"``, or ``None``: frame 10 refused).
    **Raises:** ``ValueError`` naming ``mission.items[i]`` and the field of whatever it
    cannot fly."""
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a JSON object, got {short_repr(data)}")
    if data.get("fileType") != "Plan":
        got = short_repr(data.get("fileType"))
        raise ValueError(f"{where}: fileType must be 'Plan', got {got}")
    mission = _field(data, "mission", where, dict)
    home = _home(mission)
    items = _field(mission, "items", "mission", list)
    if not items:
        raise ValueError("mission.items is empty: a plan needs at least one item")
    cruise = as_number(mission.get("cruiseSpeed", 15.0), "mission.cruiseSpeed")
    hover = as_number(mission.get("hoverSpeed", 5.0), "mission.hoverSpeed")
    for name, v in (("cruiseSpeed", cruise), ("hoverSpeed", hover)):
        if not 0.0 < v <= MAX_SPEED:
            raise ValueError(f"mission.{name} must be in (0, {MAX_SPEED:g}] m/s, got {v}")
    if survey_height is not None and not as_number(survey_height, "survey_height") > 0.0:
        raise ValueError(f"survey_height must be > 0 m, got {survey_height!r}")
    if terrain not in (None, "flat"):
        raise ValueError(f"terrain must be 'flat' or None, got {terrain!r}")
    reader = _Reader(home, survey_height, hover, terrain)
    for _ in _in_flight_order(items):  # the jumps checked and counted first: a refusal is quick
        pass
    for i, item in _in_flight_order(items):
        iw = f"mission.items[{i}]"
        kind = _field(item, "type", iw)
        if kind == "SimpleItem":
            reader.simple(item, i, iw)
        elif kind == "ComplexItem":
            reader.survey(item, i, iw)
        else:
            got = short_repr(kind)
            raise ValueError(f"{iw}.type must be 'SimpleItem' or 'ComplexItem', got {got}")
    if not reader.waypoints:
        raise ValueError("mission.items: the plan has no position to fly to")
    mode, waypoints = _switched(reader)
    return Plan(home, waypoints, tuple(reader.surveys), cruise, hover, mode)


def _in_flight_order(items: list):
    """``(i, item)`` in the order the vehicle reads them: each ``DO_JUMP`` (177) sends it
    back to the item whose ``doJumpId`` is its ``params[0]``, ``params[1]`` times more
    (module docstring); the jumps themselves are not yielded."""
    ids = {it.get("doJumpId"): k for k, it in enumerate(items) if isinstance(it, dict)}
    left: dict[int, int] = {}
    i = read = 0
    while i < len(items):
        item = items[i]
        if not (isinstance(item, dict) and item.get("command") == DO_JUMP):
            yield i, item
            i += 1
            read += 1
            if read > MAX_ITEMS_READ:
                raise ValueError(f"mission.items: the jumps read more than {MAX_ITEMS_READ} items")
            continue
        where = f"mission.items[{i}]"
        params = _field(item, "params", where, list)
        target, repeat = (
            as_number(_param(params, k, where), f"{where}.params[{k}]") for k in (0, 1)
        )
        if target not in ids or ids[target] >= i:
            raise ValueError(
                f"{where}.params[0] (item) must be the doJumpId of an earlier item, got {target:g}"
            )
        if not (repeat >= 0 and repeat == int(repeat)):
            raise ValueError(
                f"{where}.params[1] (repeat) must be a whole number >= 0 (-1, forever, is not "
                f"flown), got {repeat:g}"
            )
        left.setdefault(i, int(repeat))
        if left[i] > 0:
            left[i] -= 1
            i = ids[target]
        else:
            i += 1


def _unset(value) -> bool:
    """A parameter saved as ``null`` (MAVLink's NaN): keep what is in force."""
    return value is None or (isinstance(value, float) and value != value)


def _switched(reader: _Reader) -> tuple[str, tuple[Waypoint, ...]]:
    """The plan's spray mode and its waypoints with the pump's state it gives (module
    docstring, "Where the pump runs")."""
    wps = reader.waypoints
    if reader.sprayer:
        return "sprayer", tuple(wps)
    if any(w.camera for w in wps):
        return "camera", tuple(dataclasses.replace(w, spray=w.camera) for w in wps)
    if reader.surveys:
        on = [False] + [
            _along_a_transect(reader.surveys, a, b) for a, b in zip(wps, wps[1:], strict=False)
        ]
        return "transects", tuple(
            dataclasses.replace(w, spray=s) for w, s in zip(wps, on, strict=True)
        )
    return "none", tuple(wps)


def _along_a_transect(surveys, a: Waypoint, b: Waypoint) -> bool:
    """Whether the leg from ``a`` to ``b`` runs along one transect of their survey: both
    survey waypoints of one item, their ends within :data:`TRANSECT_TOLERANCE` of a
    transect's two ends (``VisualTransectPoints`` in pairs)."""
    if a.kind != "survey" or b.kind != "survey" or a.item != b.item:
        return False
    survey = next(s for s in surveys if s.item == a.item)
    ends = survey.transects[: len(survey.transects) // 2 * 2].reshape(-1, 2, 2)
    leg = np.stack([a.position[:2], b.position[:2]])
    near = lambda x, y: np.all(np.linalg.norm(x - y, axis=-1) < TRANSECT_TOLERANCE)  # noqa: E731
    return any(near(leg, t) or near(leg, t[::-1]) for t in ends)


@user_file("plan file")
def read_plan(
    path: str | os.PathLike, survey_height: float | None = None, terrain: str | None = None
) -> Plan:
    """A QGroundControl ``.plan`` file as a :class:`Plan` (module docstring), its surveys at
    ``survey_height`` [m] where given, over the ``terrain`` (``"flat"`` or ``None``).
    **Raises:** ``ValueError`` naming the file, the item and the field."""
    try:
        data = read_json(path, "plan file")
        return plan_from_dict(data, survey_height=survey_height, terrain=terrain)
    except ValueError as exc:
        if str(exc).startswith("plan file"):
            raise
        raise ValueError(f"plan file {path}: {exc}") from None
