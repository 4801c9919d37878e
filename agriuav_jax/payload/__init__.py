"""Payload parts of the vehicle that move (issue 21): a liquid tank's slosh
(:mod:`.tank`: the equivalent mechanical model; :mod:`.slosh`: its coupling to the rigid
vehicle). Off by default: the paper's payload is a rigid mass change (SPEC §3)."""

from .slosh import SLOSH_STATES, coupled_accelerations, slosh_rest_height, with_slosh
from .tank import BAFFLED_DAMPING, BARE_DAMPING, XI_CYLINDER, SloshModel, Tank, slosh_model

__all__ = [
    "Tank",
    "SloshModel",
    "slosh_model",
    "XI_CYLINDER",
    "BARE_DAMPING",
    "BAFFLED_DAMPING",
    "SLOSH_STATES",
    "coupled_accelerations",
    "slosh_rest_height",
    "with_slosh",
]
