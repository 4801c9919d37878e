"""The true mass as an "estimator", for benchmarks only: the bound no estimator beats.

It reads the mass history it is handed in its parameters (``times`` (K,) [s], ``masses``
(K,) [kg], SPEC §4) at each position update, so the flight software knows the payload
exactly and at once. No vehicle has this; it is never a default and no gains file of a
tool names it (``docs/controllers.md``, "Against the flight stacks").
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ..model.mass import evaluate_kfirst
from ..model.params import UAVParams
from ._fields import check_shape
from .base import MassEstimator, MassMeasurement

__all__ = ["OracleParams", "OracleState", "ORACLE"]


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class OracleParams:
    """The mass history the oracle reads: ``times`` (K,) [s], ``masses`` (K,) [kg]."""

    times: Array
    masses: Array


class OracleState(NamedTuple):
    mass: Array  # shape=(*batch), the true mass at the last position update [kg]
    clock: Array  # shape=(*batch), time of the next update [s]


def _init(p: OracleParams, uav: UAVParams, batch_shape, dtype) -> OracleState:
    zero = jnp.zeros(batch_shape, dtype)
    return OracleState(evaluate_kfirst(p.times, p.masses, zero).astype(dtype), zero)


def _update(p: OracleParams, uav, s: OracleState, m: MassMeasurement, dt) -> OracleState:
    return OracleState(evaluate_kfirst(p.times, p.masses, s.clock), s.clock + dt)


def _check(p: OracleParams, lead, prefix="estimator"):
    k = jnp.shape(p.times)[len(lead) :]
    check_shape(f"{prefix}.times", p.times, lead + tuple(k))
    check_shape(f"{prefix}.masses", p.masses, lead + tuple(k))


def _from_dict(data, where):
    raise ValueError(f"{where}: estimator kind 'oracle' is for benchmarks, not gains files")


ORACLE = MassEstimator(
    kind="oracle",
    params_type=OracleParams,
    init=_init,
    update=_update,
    mass=lambda p, uav, s: s.mass,
    check=_check,
    to_dict=lambda p: {
        "kind": "oracle",
        "times": list(map(float, p.times)),
        "masses": list(map(float, p.masses)),
    },
    from_dict=_from_dict,
)
