"""The flight software: controllers behind one interface, their registry, and the estimators
they can take (docs/controllers.md).

- :mod:`~agriuav_jax.flight.base`: the :class:`Controller` and mass-estimator interfaces and
  what they read.
- :mod:`~agriuav_jax.flight.laws`: the paper's control laws (PID position loop, eq. 32–34;
  T-S fuzzy PDC attitude loop, eq. 26–31) and their gains.
- :mod:`~agriuav_jax.flight.state_estimator`: the delayed-fix Kalman filter of position and
  velocity (``[estimator] kind = "kalman"`` of the conditions).
- :mod:`~agriuav_jax.flight.pdc_pid`: ``"paper"``, the paper's PID + T-S fuzzy PDC (default).
- :mod:`~agriuav_jax.flight.mass_estimator`: our online mass estimator;
  :mod:`~agriuav_jax.flight.hover_thrust`: PX4- and ArduPilot-style ones;
  :mod:`~agriuav_jax.flight.oracle`: the true mass (benchmarks); registry in
  :mod:`~agriuav_jax.flight.estimators`.
- :mod:`~agriuav_jax.flight.adaptive`: ``"paper-adaptive"``, the paper's loops with it.
- :mod:`~agriuav_jax.flight.se3`: ``"se3"``, the geometric controller on SE(3) (Lee, Leok
  and McClamroch 2010, as RotorPy implements it).
- :mod:`~agriuav_jax.flight.px4`: ``"px4"``, PX4's multicopter cascade with PX4's parameter
  names, units and defaults.
- :mod:`~agriuav_jax.flight.indi`: ``"indi"``, incremental nonlinear dynamic inversion
  (Smeur, Chu and de Croon), inner and cascaded outer loop, no mass estimate.
- :mod:`~agriuav_jax.flight.lqr`: ``"lqr"``, a discrete LQR with integral action whose
  weights are its parameters (python-control's ``dlqr``, differentiable).

Adding a controller is one module that builds a :class:`Controller` and one line in
:data:`CONTROLLERS`; the stepper looks the controller up from its parameters' class
(:func:`controller_of`) and never branches on which one runs.
"""

from __future__ import annotations

from .adaptive import PAPER_ADAPTIVE, AdaptiveGains
from .base import AttitudeInput, Controller, PositionInput
from .indi import INDI, IndiGains
from .lqr import LQR, LQRGains
from .mass_estimator import MassEstimate, MassEstimatorParams
from .pdc_pid import PAPER
from .px4 import PX4_CASCADE, Px4Gains
from .se3 import SE3, SE3Gains

__all__ = [
    "CONTROLLERS",
    "DEFAULT",
    "PAPER",
    "PAPER_ADAPTIVE",
    "SE3",
    "LQR",
    "INDI",
    "IndiGains",
    "PX4_CASCADE",
    "Px4Gains",
    "LQRGains",
    "SE3Gains",
    "Controller",
    "PositionInput",
    "AttitudeInput",
    "AdaptiveGains",
    "MassEstimatorParams",
    "MassEstimate",
    "controller_of",
    "get_controller",
]

#: The registry: the name a gains file gives -> the controller.
CONTROLLERS: dict[str, Controller] = {
    c.name: c for c in (PAPER, PAPER_ADAPTIVE, SE3, LQR, PX4_CASCADE, INDI)
}

#: The controller of a gains file that names none (every file written before the registry).
DEFAULT = "paper"


def get_controller(name: str) -> Controller:
    """The registered controller ``name``; ``ValueError`` listing the names otherwise."""
    try:
        return CONTROLLERS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown controller {name!r}; registered: {', '.join(sorted(CONTROLLERS))}"
        ) from None


def controller_of(gains) -> Controller:
    """The controller whose parameters ``gains`` are (looked up by their class)."""
    for c in CONTROLLERS.values():
        if type(gains) is c.params_type:
            return c
    raise ValueError(
        f"{type(gains).__name__} are the parameters of no registered controller "
        f"({', '.join(sorted(CONTROLLERS))})"
    )
