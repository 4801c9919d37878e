"""Missions: what a ground station plans for the vehicle to fly (issue 30 §1).

- :mod:`~agriuav_jax.mission.plan`: QGroundControl ``.plan`` files (their simple items and
  survey complex items) in this simulator's local frame at the planned home.
- :mod:`~agriuav_jax.mission.field`: a field given directly, its coverage rows clipped to
  it (shapely).
- :mod:`~agriuav_jax.mission.trajectory`: a jerk-limited, time-optimal trajectory through
  waypoints (ruckig), as a reference the rollout follows.
- :mod:`~agriuav_jax.mission.tank`: the tank draining while the vehicle sprays, at an
  application rate [L/ha]: the mass history of a sortie, and where it runs dry.
- :mod:`~agriuav_jax.mission.deposit`: where the liquid lands: the dose map [L/ha] on a
  ground grid (differentiable), its CV, under- and over-dosed shares, drift and the
  effective swath.
"""

from .deposit import Grid as Grid
from .deposit import Pattern as Pattern
from .deposit import deposit as deposit
from .deposit import dose_metrics as dose_metrics
from .deposit import effective_swath as effective_swath
from .deposit import soft_under as soft_under
from .field import check_polygon as check_polygon
from .field import coverage_rows as coverage_rows
from .field import rectangle_field as rectangle_field
from .plan import Plan as Plan
from .plan import Survey as Survey
from .plan import Waypoint as Waypoint
from .plan import plan_from_dict as plan_from_dict
from .plan import read_plan as read_plan
from .plan import to_local as to_local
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
    "coverage_rows",
    "deposit",
    "fly",
    "dose_metrics",
    "drain",
    "effective_swath",
    "plan_from_dict",
    "read_plan",
    "rectangle_field",
    "soft_under",
    "spray_pieces",
    "stop_and_turn",
    "turn_velocities",
    "to_local",
]
