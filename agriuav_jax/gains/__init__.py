"""Gains: designed by the LMI, and written to and read from files.

- :mod:`~agriuav_jax.gains.synthesis`: the corrected eq. 30 LMI with Clarabel and its checked
  certificate (SPEC §6; NumPy/cvxpy, never traced).
- :mod:`~agriuav_jax.gains.files`: gains files of any registered controller (JSON), with the
  vehicle they were made for.
- :mod:`~agriuav_jax.gains.autopilot`: QGroundControl ``.params`` files of the px4 gains.
"""

from .autopilot import read_px4_params as read_px4_params
from .autopilot import write_px4_params as write_px4_params
from .files import gains_to_dict as gains_to_dict
from .files import gains_vehicle as gains_vehicle
from .files import load_gains as load_gains
from .files import save_gains as save_gains
from .synthesis import Certificate as Certificate
from .synthesis import LMIError as LMIError
from .synthesis import synthesize as synthesize

__all__ = [
    "read_px4_params",
    "write_px4_params",
    "gains_to_dict",
    "gains_vehicle",
    "load_gains",
    "save_gains",
    "Certificate",
    "LMIError",
    "synthesize",
]
