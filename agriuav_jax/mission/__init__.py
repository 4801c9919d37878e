"""Missions: what the vehicle is sent to fly, and the jobs built on them (docs/missions.md,
docs/spraying.md).

What a ground station plans:

- :mod:`~agriuav_jax.mission.plan`: QGroundControl ``.plan`` files (their simple items and
  survey complex items) in this simulator's local frame at the planned home.
- :mod:`~agriuav_jax.mission.boundary`: a field's boundary as farm software saves it
  (GeoJSON and fiboa, Shapefile, GeoPackage, KML through GDAL), holes and parts kept.
- :mod:`~agriuav_jax.mission.coverage`: a field given directly, its coverage rows clipped to
  it (shapely).
- :mod:`~agriuav_jax.mission.trajectory`: a jerk-limited, time-optimal trajectory through
  waypoints (ruckig), as a reference the rollout follows.
- :mod:`~agriuav_jax.mission.tank`: the tank draining while the vehicle sprays, at an
  application rate [L/ha]: the mass history of a sortie, and where it runs dry.
- :mod:`~agriuav_jax.mission.dose`: where the liquid lands: the dose map [L/ha] on a ground
  grid (differentiable), its CV, under- and over-dosed shares, drift and the effective
  swath.

What goes back to the field's software:

- :mod:`~agriuav_jax.mission.plan_writer`: the job as a QGroundControl plan.
- :mod:`~agriuav_jax.mission.as_applied`: the flown path as GeoJSON, the dose map as a
  GeoTIFF in the field's UTM zone.

The jobs, flown through :mod:`agriuav_jax.sim`:

- :mod:`~agriuav_jax.mission.settings`: what a spray job is asked, its defaults and checks
  written once: :class:`FieldMission` (the field, rows, tank, limits) and
  :class:`SprayWeather` (the draws' wind and fill).
- :mod:`~agriuav_jax.mission.budget`: what a spray job will cost, estimated from its
  inputs before it is planned, against limits; whether a sprayer can fly it at all.
- :mod:`~agriuav_jax.mission.spraying`: a field sprayed end to end: rows → trajectory →
  sortie → one rollout → dose and its metrics (``agriuav spray``).
- :mod:`~agriuav_jax.mission.spray_campaign`: N sorties over drawn winds, turbulence and
  fills through the ensemble's chunk store (``agriuav spray --n``).
- :mod:`~agriuav_jax.mission.plan_flight`: any plan flown as it is, the mass stepping at
  its payload releases, with per-leg and per-waypoint tracking (``agriuav simulate --plan``).
- :mod:`~agriuav_jax.mission.paper`: the paper's four mass scenarios (§4) on one batched
  call, and its metrics table (``agriuav reproduce``).
"""

from .boundary import FieldBoundary as FieldBoundary
from .boundary import read_field as read_field
from .coverage import check_polygon as check_polygon
from .coverage import coverage_rows as coverage_rows
from .coverage import headland_laps as headland_laps
from .coverage import rectangle_field as rectangle_field
from .coverage import rows_spacing as rows_spacing
from .dose import Grid as Grid
from .dose import Pattern as Pattern
from .dose import deposit as deposit
from .dose import dose_metrics as dose_metrics
from .dose import effective_swath as effective_swath
from .dose import soft_under as soft_under
from .paper import metrics_table as metrics_table
from .paper import run_scenarios as run_scenarios
from .plan import Plan as Plan
from .plan import Survey as Survey
from .plan import Waypoint as Waypoint
from .plan import plan_from_dict as plan_from_dict
from .plan import read_plan as read_plan
from .plan import to_local as to_local
from .plan_flight import PlanFlight as PlanFlight
from .plan_flight import fly_plan as fly_plan
from .settings import FieldMission as FieldMission
from .settings import SprayWeather as SprayWeather
from .spray_campaign import SprayCampaign as SprayCampaign
from .spray_campaign import run_spray_campaign as run_spray_campaign
from .spraying import SortieSetup as SortieSetup
from .spraying import SprayedField as SprayedField
from .spraying import SprayPlan as SprayPlan
from .spraying import fly_field as fly_field
from .spraying import plan_field as plan_field
from .tank import Application as Application
from .tank import Sortie as Sortie
from .tank import drain as drain
from .trajectory import TURNS as TURNS
from .trajectory import PiecewiseJerk as PiecewiseJerk
from .trajectory import fly as fly
from .trajectory import spray_pieces as spray_pieces
from .trajectory import stop_and_turn as stop_and_turn
from .trajectory import turn_velocities as turn_velocities

__all__ = [
    "FieldMission",
    "SprayWeather",
    "SprayPlan",
    "SortieSetup",
    "SprayedField",
    "SprayCampaign",
    "fly_field",
    "fly_plan",
    "PlanFlight",
    "plan_field",
    "run_spray_campaign",
    "run_scenarios",
    "metrics_table",
    "Application",
    "Grid",
    "Pattern",
    "PiecewiseJerk",
    "TURNS",
    "Sortie",
    "Plan",
    "Survey",
    "Waypoint",
    "check_polygon",
    "FieldBoundary",
    "read_field",
    "coverage_rows",
    "headland_laps",
    "deposit",
    "fly",
    "dose_metrics",
    "drain",
    "effective_swath",
    "plan_from_dict",
    "read_plan",
    "rectangle_field",
    "rows_spacing",
    "soft_under",
    "spray_pieces",
    "stop_and_turn",
    "turn_velocities",
    "to_local",
]
