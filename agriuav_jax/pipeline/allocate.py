"""Stage ``allocate``: the controller's wanted wrench ``(U1, τx, τy, τz)`` to rotor-speed
commands (SPEC §2: the inverse of the '+' mixer, each ω² clipped to ``[0, ω_max²]``,
:func:`agriuav_jax.dynamics.allocate`), with the saturation flag the metrics count.
"""

from __future__ import annotations

from collections.abc import Callable

from ..dynamics import allocate, mixer_inverse
from ..params import UAVParams

__all__ = ["make_allocation"]


def make_allocation(params: UAVParams, wrench_map: Callable | None = None) -> Callable:
    """``allocate(wrench (4, *batch), k) -> (speeds (4, *batch) [rad/s], saturated
    (*batch) bool)`` for the airframe ``params``. ``wrench_map(u, k)`` (default none) maps
    the wanted wrench at step ``k`` to the one the mixer receives: the point where
    :mod:`agriuav_jax.analysis.linearize` breaks the loop (and injects a wrench)."""
    mix_inv = mixer_inverse(params)
    to_mixer = (lambda u, k: u) if wrench_map is None else wrench_map

    def allocate_wrench(wrench, k):
        return allocate(params, to_mixer(wrench, k), mix_inv)

    return allocate_wrench
