"""The flight software: controllers behind one interface, their registry, and the estimators
they can take (docs/controllers.md).

- :mod:`~agriuav_jax.flight.base`: the :class:`Controller` interface and what it reads.
- :mod:`~agriuav_jax.flight.pdc_pid`: ``"paper"``, the paper's PID + T-S fuzzy PDC (default).
- :mod:`~agriuav_jax.flight.mass_estimator`: the online mass (hover-thrust) estimator.
- :mod:`~agriuav_jax.flight.adaptive`: ``"paper-adaptive"``, the paper's loops with it.

Adding a controller is one module that builds a :class:`Controller` and one line in
:data:`CONTROLLERS`; the stepper looks the controller up from its parameters' class
(:func:`controller_of`) and never branches on which one runs.
"""

from __future__ import annotations

from .adaptive import PAPER_ADAPTIVE, AdaptiveGains
from .base import AttitudeInput, Controller, PositionInput
from .mass_estimator import MassEstimate, MassEstimatorParams
from .pdc_pid import PAPER

__all__ = [
    "CONTROLLERS",
    "DEFAULT",
    "PAPER",
    "PAPER_ADAPTIVE",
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
CONTROLLERS: dict[str, Controller] = {c.name: c for c in (PAPER, PAPER_ADAPTIVE)}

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
