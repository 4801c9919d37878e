"""Stage ``allocate``: the controller's wanted wrench ``(U1, τx, τy, τz)`` to rotor-speed
commands through the allocation its flight stack uses
(:class:`agriuav_jax.flight.allocation.Allocation`: ``clip``, SPEC §2's inverse mixer with
each ω² clipped to ``[0, ω_max²]``, every controller's default and the paper's; ``px4``,
PX4's sequential desaturation; or ``wls``, the INDI's weighted least squares), with the
saturation flag the metrics count.
"""

from __future__ import annotations

from collections.abc import Callable

from ...flight.allocation import CLIP, Allocation, make_allocator
from ...model.dynamics import mixer_inverse
from ...model.params import UAVParams

__all__ = ["make_allocation"]


def make_allocation(
    params: UAVParams, wrench_map: Callable | None = None, allocation: Allocation = CLIP
) -> Callable:
    """``allocate(wrench (4, *batch), k) -> (speeds (4, *batch) [rad/s], saturated
    (*batch) bool)`` for the airframe ``params`` with ``allocation`` (``saturated``: the
    wrench asked for does not fit the rotors' range, so the allocation gave something up).
    ``wrench_map(u, k)`` (default none) maps the wanted wrench at step ``k`` to the one the
    allocation receives: the point where :mod:`agriuav_jax.analysis.linearize` breaks the
    loop (and injects a wrench)."""
    mix_inv = mixer_inverse(params)
    to_mixer = (lambda u, k: u) if wrench_map is None else wrench_map
    allocator = make_allocator(allocation, params)

    def allocate_wrench(wrench, k):
        return allocator(to_mixer(wrench, k), mix_inv)

    return allocate_wrench
