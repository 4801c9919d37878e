"""Payload parts of the vehicle that move (issue 21): a liquid tank's slosh
(:mod:`.tank`: the equivalent mechanical model) and a slung load (:mod:`.slung`), each a
part with ``moving(params, mass, s) -> (m1, surface, damping)`` coupled to the rigid vehicle
by :mod:`.coupling`. ``UAVParams.payload`` holds the vehicle's part (or :class:`Parts`: a
slung load and a sloshing tank together); off by default (the paper's payload is a rigid
mass change, SPEC §3)."""

from .coupling import (
    PART_STATES,
    Parts,
    coupled_accelerations,
    each_moving,
    n_states,
    split_parts,
    with_moving_mass,
)
from .slosh import (
    BAFFLED_DAMPING,
    BARE_DAMPING,
    XI_CYLINDER,
    SloshModel,
    Tank,
    slosh_model,
    slosh_rest_height,
)
from .slung import Slung

__all__ = [
    "Tank",
    "Slung",
    "Parts",
    "split_parts",
    "n_states",
    "each_moving",
    "with_moving_mass",
    "SloshModel",
    "slosh_model",
    "XI_CYLINDER",
    "BARE_DAMPING",
    "BAFFLED_DAMPING",
    "PART_STATES",
    "coupled_accelerations",
    "slosh_rest_height",
]
