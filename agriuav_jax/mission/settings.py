"""What a spray job is asked (issue 48 §3): the field mission's settings and the weather its
sorties are drawn in, each default written once here and checked in one place.

:class:`FieldMission` (the field, its rows, the tank and the trajectory's limits) and
:class:`SprayWeather` (the range the mean wind and the fill are drawn from) are what
``agriuav spray`` builds from its flags, what a recipe's ``[deposit]`` builds from its keys
(:class:`~agriuav_jax.tuning.deposit_task.DepositConfig` takes its defaults from them), and
what the spray campaign and the deposit tuner fly. Their ``check`` raises ``ValueError``
naming ``FieldMission.field`` or ``SprayWeather.field``; the CLI and the recipe say it in
their own words (:func:`agriuav_jax.io.in_own_words`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..io import as_number
from .coverage import field_shape
from .trajectory import TURNS

#: What turns the pump on: a field's rows, or a plan's sprayer, camera or transects.
SWITCHING = ("rows", "sprayer", "camera", "transects")

__all__ = [
    "FieldMission",
    "SWITCHING",
    "SprayWeather",
    "PX4_ACCEL",
    "PX4_JERK",
    "WIND_MAX",
    "default",
    "defaults",
]

#: PX4's defaults for auto missions: MPC_ACC_HOR [m/s²] and MPC_JERK_AUTO [m/s³].
PX4_ACCEL, PX4_JERK = 3.0, 4.0


@dataclasses.dataclass(frozen=True)
class FieldMission:
    """A field to spray: ``polygon`` (M, 2) [m] (north, west from home), rows along
    ``angle`` [deg from north towards east] ``spacing`` [m] apart (the swath), a
    ``headland`` [m] left along the boundary, the application ``rate`` [L/ha], the tank
    ``fill`` (0, 1] of its capacity at take-off, and the trajectory's ``accel`` [m/s²] and
    ``jerk`` [m/s³] limits (PX4's auto-mission defaults), and the ``turn`` style at the row
    ends (:data:`~agriuav_jax.mission.TURNS`: ``"stop"``, stop-and-turn, or ``"radius"``,
    through the turn at the speed its radius allows: :func:`~agriuav_jax.mission.fly`).
    ``speed`` [m/s] and ``height`` [m] default to the vehicle's ``[spray]``. A plan's own
    path: ``waypoints`` (W, 3) [m] and ``spray`` (W - 1,) per leg (:func:`mission_of_plan`),
    flown instead of the rows, with ``speeds`` (W - 1,) [m/s] the speed limit of each leg
    (a plan's ``DO_CHANGE_SPEED``; NaN, or ``None`` for every leg: ``speed``) and ``holds``
    (W,) [s] the time at rest at each waypoint (a plan's loiters, delays and hold times;
    ``None``: none). ``refill``
    [s]: when the tank runs dry, fly home, land, refill the tank (full) for that long and
    fly on from where it ran dry (``None``: the sortie ends dry). ``switching``: what turns
    the pump on, ``"rows"`` along a field's rows, or a plan's
    :attr:`~agriuav_jax.mission.plan.Plan.spray_mode` (``"sprayer"``, ``"camera"``,
    ``"transects"``); written in ``metrics.json``. ``home``: ``(lat [deg], lon [deg], alt
    [m AMSL])`` of the local frame's origin where it is known (a plan's, or ``--home``): the
    job is then written back on the Earth (``mission.plan``). ``parts``: a field with holes
    or of several parts (a farm's boundary file, :mod:`~agriuav_jax.mission.boundary`),
    each part its rings [m], the outer boundary (M, 2) first and its holes after it; then
    ``polygon`` is the first part's outer boundary (``None``: the field is ``polygon``).
    ``headland_passes``: laps flown around the boundary (and each hole) with the spray on
    before the rows, lap ``i`` at ``(i + 1/2) · spacing`` inside it
    (:func:`~agriuav_jax.mission.coverage.headland_laps`); the headland is then their strip,
    so ``headland`` must be ``headland_passes × spacing`` (0, default: no laps, the
    headland left unsprayed where the vehicle turns). ``lead_in`` [s]: a hover at the
    route's first waypoint before it sets off, the spray off (time for the flight software's
    own wind estimate when it compensates the drift; 0, default: none; a field's rows
    only)."""

    polygon: np.ndarray
    angle: float = 0.0
    spacing: float = 9.0
    headland: float = 4.5
    rate: float = 20.0
    fill: float = 1.0
    accel: float = PX4_ACCEL
    jerk: float = PX4_JERK
    speed: float | None = None
    height: float | None = None
    waypoints: np.ndarray | None = None
    spray: np.ndarray | None = None
    speeds: np.ndarray | None = None
    holds: np.ndarray | None = None
    turn: str = "stop"
    refill: float | None = None
    switching: str = "rows"
    home: tuple[float, float, float] | None = None
    parts: tuple | None = None
    headland_passes: int = 0
    lead_in: float = 0.0

    def shape(self):
        """The field as a shapely ``Polygon`` or ``MultiPolygon`` [m] (its ``parts``, else
        its ``polygon``: :func:`~agriuav_jax.mission.coverage.field_shape`)."""
        return field_shape(self.polygon, self.parts, "FieldMission")

    def check(self) -> FieldMission:
        """Itself, or ``ValueError`` naming the field out of range (``FieldMission.turn``
        ...; the CLI says its flag, a recipe its key)."""
        if self.home is not None:
            if len(self.home) != 3:
                raise ValueError(f"FieldMission.home must be (lat, lon, alt), got {self.home!r}")
            lat, lon, alt = (as_number(v, "FieldMission.home") for v in self.home)
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                raise ValueError(
                    "FieldMission.home must lie in [-90, 90] deg of latitude and [-180, 180] "
                    f"of longitude, got {self.home!r}"
                )
        if self.switching not in SWITCHING:
            raise ValueError(
                f"FieldMission.switching must be one of {list(SWITCHING)}, got {self.switching!r}"
            )
        if self.turn not in TURNS:
            raise ValueError(f"FieldMission.turn must be one of {list(TURNS)}, got {self.turn!r}")
        if self.refill is not None and not (
            0.0 < as_number(self.refill, "FieldMission.refill") <= 86400.0
        ):  # > 0: the refill is the hold at home, which a zero dwell would not make
            raise ValueError(
                f"FieldMission.refill must be a time in (0, 86400] s, got {self.refill!r}"
            )
        if not abs(as_number(self.angle, "FieldMission.angle")) <= 3600.0:
            raise ValueError(
                "FieldMission.angle must lie in [-3600, 3600] deg (it is taken modulo 360: "
                f"beyond, a typo), got {self.angle!r}"
            )
        for name in ("spacing", "rate", "accel", "jerk", "speed", "height"):
            v = getattr(self, name)
            if v is not None and not as_number(v, f"FieldMission.{name}") > 0.0:
                raise ValueError(f"FieldMission.{name} must be > 0, got {v!r}")
        if not as_number(self.headland, "FieldMission.headland") >= 0.0:
            raise ValueError(f"FieldMission.headland must be >= 0 m, got {self.headland!r}")
        self._check_laps()
        if not 0.0 <= as_number(self.lead_in, "FieldMission.lead_in") <= 600.0:
            raise ValueError(f"FieldMission.lead_in must be in [0, 600] s, got {self.lead_in!r}")
        if self.lead_in and self.waypoints is not None:
            raise ValueError(
                "FieldMission.lead_in: a plan's own path keeps its own holds; the lead-in is "
                "a field's rows'"
            )
        if self.holds is not None:
            h = np.asarray(self.holds, float)
            n = None if self.waypoints is None else len(self.waypoints)
            if h.shape != (n,) or not np.all(np.isfinite(h) & (h >= 0.0)):
                raise ValueError(
                    f"FieldMission.holds must be one finite time >= 0 s per waypoint ({n},), "
                    f"got shape {h.shape}"
                )
        if not 0.0 < as_number(self.fill, "FieldMission.fill") <= 1.0:
            raise ValueError(f"FieldMission.fill must be in (0, 1], got {self.fill!r}")
        return self

    def _check_laps(self) -> None:
        """``ValueError`` naming ``FieldMission.headland_passes`` or ``.headland`` unless the
        laps are an integer in [0, 10] and, where there are laps, the headland is their
        strip (``headland_passes × spacing``, to 1e-6 of the spacing)."""
        from .coverage import MAX_LAPS

        n = self.headland_passes
        if isinstance(n, bool) or not (
            isinstance(n, (int, np.integer)) and 0 <= int(n) <= MAX_LAPS
        ):
            raise ValueError(
                f"FieldMission.headland_passes must be an integer in [0, {MAX_LAPS}], got {n!r}"
            )
        if n and self.waypoints is not None:
            raise ValueError(
                "FieldMission.headland_passes: a plan's own path (waypoints) has no headland "
                "laps; they belong to a field's rows"
            )
        strip = int(n) * float(self.spacing)
        if n and abs(float(self.headland) - strip) > 1e-6 * float(self.spacing):
            raise ValueError(
                f"FieldMission.headland must be headland_passes × spacing = {strip:g} m with "
                f"{n} headland laps (they fill the strip at the rows' spacing), got "
                f"{self.headland!r}"
            )


#: The hover before the route that drift compensation is given by default [s]: the flight
#: software's wind estimate settles, and the route's shift reaches it, before the first row
#: (docs/plan-optimisation.md: without it the first row sprayed where the second did).
DRIFT_LEAD_IN = 30.0

#: The strongest mean wind a campaign may draw [m/s] (Beaufort 11: no one sprays in it).
WIND_MAX = 30.0


@dataclasses.dataclass(frozen=True)
class SprayWeather:
    """The weather and tank a spray Monte-Carlo draws from (:func:`~agriuav_jax.mission.
    spraying.weather_draws`): the mean wind's speed uniform in [0, ``wind_max``] [m/s] (its
    heading uniform), and the fill at take-off uniform in [``fill_min``, 1] of the tank."""

    wind_max: float = 6.0
    fill_min: float = 1.0

    def check(self) -> SprayWeather:
        """Itself, or ``ValueError`` naming ``SprayWeather.wind_max`` or ``.fill_min``."""
        if not 0.0 <= as_number(self.wind_max, "SprayWeather.wind_max") <= WIND_MAX:
            raise ValueError(
                f"SprayWeather.wind_max must be in [0, {WIND_MAX:g}] m/s, got {self.wind_max!r}"
            )
        if not 0.0 < as_number(self.fill_min, "SprayWeather.fill_min") <= 1.0:
            raise ValueError(f"SprayWeather.fill_min must be in (0, 1], got {self.fill_min!r}")
        return self


def defaults(cls: type) -> dict:
    """Every setting's default of the dataclass ``cls``, by name: where the others read them."""
    return {f.name: f.default for f in dataclasses.fields(cls)}


def default(cls: type, name: str):
    """The default of setting ``name`` of the dataclass ``cls`` (:func:`defaults`)."""
    return defaults(cls)[name]
