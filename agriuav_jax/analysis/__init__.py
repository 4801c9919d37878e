"""The closed loop analysed (docs/certificate.md).

- :mod:`~agriuav_jax.analysis.linearize`: the simulator's exact step linearised at a hover
  trim over a hyperperiod of the loops (``jacfwd``), with any registered controller.
- :mod:`~agriuav_jax.analysis.margins`: gain, phase, delay and disk margins at the plant
  input of the lifted loop, and a certified lower bound of the multi-loop disk margin.
- :mod:`~agriuav_jax.analysis.lyapunov`: a common Lyapunov matrix of a mass grid's
  hyperperiod matrices over a window (Lyapunov equations first, then an SDP).
- :mod:`~agriuav_jax.analysis.certificate`: decay rates, the common Lyapunov matrix and
  margins over a mass range: the closed-loop certificate (:func:`certify`).
- :mod:`~agriuav_jax.analysis.stl`: requirements in Signal Temporal Logic over a rollout's
  signals, with exact and smooth robustness.
- :mod:`~agriuav_jax.analysis.falsifier`: worst payload histories by gradient over a family's
  parameters, against the z error or an STL requirement.
"""

from .certificate import Requirements as Requirements
from .certificate import certify as certify
from .falsifier import falsify as falsify
from .stl import parse as parse_requirement
from .stl import robustness as robustness

__all__ = ["Requirements", "certify", "falsify", "parse_requirement", "robustness"]
