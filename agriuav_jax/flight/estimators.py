"""The registry of mass estimators a controller can take (``estimator.kind``).

- ``kalman`` (default, :mod:`~agriuav_jax.flight.mass_estimator`): ours, a Kalman filter on
  1/m, gated and re-opened.
- ``px4`` (:mod:`~agriuav_jax.flight.hover_thrust`): PX4's zero-order hover-thrust EKF with
  its default parameters and limits.
- ``ardupilot`` (:mod:`~agriuav_jax.flight.hover_thrust`): ArduPilot's hover-throttle
  learning (10 s low-pass, level hover only).
- ``oracle`` (:mod:`~agriuav_jax.flight.oracle`): the true mass (benchmarks only).
"""

from __future__ import annotations

from .base import MassEstimator
from .hover_thrust import ARDUPILOT, PX4
from .mass_estimator import KALMAN
from .oracle import ORACLE

__all__ = ["ESTIMATORS", "estimator_of", "get_estimator", "estimator_from_dict"]

#: kind -> estimator.
ESTIMATORS: dict[str, MassEstimator] = {e.kind: e for e in (KALMAN, PX4, ARDUPILOT, ORACLE)}


def get_estimator(kind: str, where: str = "estimator") -> MassEstimator:
    """The estimator ``kind``; ``ValueError`` naming ``where`` and the kinds otherwise."""
    try:
        return ESTIMATORS[kind]
    except (KeyError, TypeError):
        raise ValueError(
            f"{where}: field 'estimator.kind' = {kind!r} is not one of "
            f"{', '.join(sorted(ESTIMATORS))}"
        ) from None


def estimator_of(params) -> MassEstimator:
    """The estimator whose parameters ``params`` are (by their class)."""
    for e in ESTIMATORS.values():
        if type(params) is e.params_type:
            return e
    raise ValueError(f"{type(params).__name__} are the parameters of no mass estimator")


def estimator_from_dict(data, where: str):
    """The parameters of a gains file's ``estimator`` field (``kind`` default ``kalman``)."""
    kind = data.get("kind", "kalman") if isinstance(data, dict) else "kalman"
    in_files = sorted(k for k in ESTIMATORS if k != ORACLE.kind)  # the oracle: benchmarks only
    if not (isinstance(kind, str) and kind in in_files):
        raise ValueError(
            f"{where}: field 'estimator.kind' = {kind!r} is not one of {', '.join(in_files)}"
            + (" (the oracle, the true mass, is for benchmarks)" if kind == ORACLE.kind else "")
        )
    return get_estimator(kind, where).from_dict(data, where)
