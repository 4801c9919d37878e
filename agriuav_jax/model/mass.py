"""Piecewise-linear payload-mass profiles m(t) (SPEC §4, paper §4).

A :class:`MassProfile` holds breakpoints ``(t_k, m_k)`` with non-decreasing ``t_k``; two
equal ``t_k`` make a jump (right-continuous: at the jump time the new mass applies), and
the mass is constant outside ``[t_0, t_{K-1}]``. It is a pytree of two arrays, so a batch
of profiles is one ``MassProfile`` with leading batch axis and the rollout ``vmap``s over it.
"""

from __future__ import annotations

import dataclasses
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from ..io import as_numbers, read_json, user_file

__all__ = [
    "MassProfile",
    "SCENARIOS",
    "DEFAULT_MASS_RANGE",
    "scenario",
    "stack_profiles",
    "load_mass_profile",
]

#: Physically valid total mass [kg] accepted by default: the airframe alone up to what
#: the rotors can still lift with margin (max thrust 58.8 N ≈ 6 kg at the defaults).
DEFAULT_MASS_RANGE = (0.5, 5.0)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class MassProfile:
    """Breakpoints of a piecewise-linear mass profile.

    **Fields:**

    - ``times``: (..., K) breakpoint times [s], non-decreasing along the last axis.
    - ``masses``: (..., K) total mass at each breakpoint [kg].

    Build with :meth:`from_breakpoints` (which validates); the bare constructor does not
    check, so that JAX can rebuild the pytree from traced leaves.
    """

    times: Array
    masses: Array

    @classmethod
    def from_breakpoints(
        cls,
        times: ArrayLike,
        masses: ArrayLike,
        *,
        valid_range: tuple[float, float] = DEFAULT_MASS_RANGE,
    ) -> MassProfile:
        """Validated constructor.

        **Raises:** ``ValueError`` naming the field when the shapes differ or are empty,
        a value is non-finite, ``times`` decrease, or a mass lies outside ``valid_range``.
        """
        t = np.asarray(times, dtype=float)
        m = np.asarray(masses, dtype=float)
        if t.ndim < 1 or t.shape[-1] < 1 or t.shape != m.shape:
            raise ValueError(
                f"mass profile: 'times' and 'masses' must have the same non-empty shape (..., K),"
                f" got {t.shape} and {m.shape}"
            )
        if not np.all(np.isfinite(t)):
            raise ValueError("mass profile: 'times' must be finite [s]")
        if not np.all(np.isfinite(m)) or np.any(m <= 0.0):
            raise ValueError(f"mass profile: 'masses' must be finite and > 0 kg, got {m.tolist()}")
        if np.any(np.diff(t, axis=-1) < 0.0):
            raise ValueError(f"mass profile: 'times' must be non-decreasing, got {t.tolist()}")
        lo, hi = valid_range
        if np.any(m < lo) or np.any(m > hi):
            raise ValueError(
                f"mass profile: 'masses' must lie in [{lo}, {hi}] kg, got min {m.min():.4g},"
                f" max {m.max():.4g}"
            )
        return cls(times=jnp.asarray(t), masses=jnp.asarray(m))

    @classmethod
    def constant(cls, mass: float) -> MassProfile:
        """A constant mass [kg]."""
        return cls.from_breakpoints([0.0], [mass])

    @property
    def num_breakpoints(self) -> int:
        """K, the number of breakpoints."""
        return self.times.shape[-1]

    def __call__(self, t: ArrayLike) -> Array:
        """Mass [kg] at time ``t`` [s] (scalar), for an unbatched profile."""
        return evaluate(self, t)

    def padded(self, k: int) -> MassProfile:
        """The same function with ``k`` breakpoints (repeats the last one), for stacking."""
        extra = k - self.num_breakpoints
        if extra < 0:
            raise ValueError(f"cannot pad a profile of {self.num_breakpoints} breakpoints to {k}")
        pad = [(0, 0)] * (self.times.ndim - 1) + [(0, extra)]
        return MassProfile(
            times=jnp.pad(self.times, pad, mode="edge"),
            masses=jnp.pad(self.masses, pad, mode="edge"),
        )


def evaluate(profile: MassProfile, t: ArrayLike) -> Array:
    """Mass [kg] of ``profile`` (batch axes leading, K last) at time ``t`` [s], shape (*batch).

    Piecewise linear, right-continuous at jumps, constant outside the breakpoints.
    """
    return evaluate_kfirst(
        jnp.moveaxis(profile.times, -1, 0), jnp.moveaxis(profile.masses, -1, 0), t
    )


#: The most breakpoints a profile is evaluated at by the dense sum of
#: :func:`evaluate_kfirst`; above, by a binary search. A paper scenario has 2 to 6; a
#: draining tank's sortie one every 0.25 s (67 000 for a 55 ha job), where the dense sum's
#: O(K) per step made the rollout 3.5 times slower.
DENSE_MAX = 64


def evaluate_kfirst(times: Array, masses: Array, t: ArrayLike) -> Array:
    """As :func:`evaluate` for breakpoints laid out (K, *batch), the rollout's layout.

    Up to :data:`DENSE_MAX` breakpoints, ``m(t) = m_0 + sum_k (m_{k+1} - m_k) * ramp_k(t)``
    with ``ramp_k`` rising from 0 to 1 over ``[t_k, t_{k+1}]`` (a unit step at ``t_k`` when
    the two are equal): no search and no gather, so it vectorises across a batch. Above, the
    segment of ``t`` by a binary search (O(log K)) and the same interpolation on it. Both
    are differentiable in the masses and agree to rounding (``tests/test_mass_reference.py``).
    """
    if times.shape[0] > DENSE_MAX:
        return _searched(times, masses, t)
    t0, t1 = times[:-1], times[1:]
    span = t1 - t0
    has_span = span > 0.0
    ramp = jnp.clip((t - t0) / jnp.where(has_span, span, 1.0), 0.0, 1.0)
    ramp = jnp.where(has_span, ramp, (t >= t0).astype(ramp.dtype))
    return masses[0] + jnp.sum((masses[1:] - masses[:-1]) * ramp, axis=0)


def _searched(times: Array, masses: Array, t: ArrayLike) -> Array:
    """:func:`evaluate_kfirst` by a binary search for the segment of ``t`` in each profile
    (K ≥ 2 breakpoints, (K, *batch); right-continuous at a jump, as the dense sum)."""
    k, batch = times.shape[0], times.shape[1:]
    tt = jnp.moveaxis(times.reshape(k, -1), 0, -1)  # (B, K)
    mm = jnp.moveaxis(masses.reshape(k, -1), 0, -1)
    tb = jnp.broadcast_to(jnp.asarray(t, times.dtype), batch).reshape(-1)
    i = jax.vmap(lambda row, x: jnp.searchsorted(row, x, side="right"))(tt, tb) - 1
    i = jnp.clip(i, 0, k - 2)[:, None]
    t0, t1 = jnp.take_along_axis(tt, i, 1)[:, 0], jnp.take_along_axis(tt, i + 1, 1)[:, 0]
    m0, m1 = jnp.take_along_axis(mm, i, 1)[:, 0], jnp.take_along_axis(mm, i + 1, 1)[:, 0]
    span = t1 - t0
    ramp = jnp.clip((tb - t0) / jnp.where(span > 0.0, span, 1.0), 0.0, 1.0)
    ramp = jnp.where(span > 0.0, ramp, (tb >= t1).astype(ramp.dtype))
    return (m0 + (m1 - m0) * ramp).reshape(batch)


def stack_profiles(profiles: list[MassProfile]) -> MassProfile:
    """Stack unbatched profiles into one batched profile (pads to the largest K)."""
    if not profiles:
        raise ValueError("stack_profiles needs at least one profile")
    k = max(p.num_breakpoints for p in profiles)
    padded = [p.padded(k) for p in profiles]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *padded)


def _scenario_breakpoints(name: str, m_hat: float, step_time: float, large_mass: float):
    if name == "constant":
        return [0.0], [m_hat]
    if name == "small-step":
        return [0.0, step_time, step_time], [m_hat, m_hat, 1.5]
    if name == "large-step":
        return [0.0, step_time, step_time], [m_hat, m_hat, large_mass]
    if name == "ramp":
        return [0.0, 10.0, 20.0, 30.0, 40.0], [m_hat, m_hat, 3.0, 3.0, m_hat]
    raise ValueError(f"scenario must be one of {sorted(SCENARIOS)}, got {name!r}")


#: The paper's four scenarios (SPEC §4) and the section each reproduces.
SCENARIOS = {
    "constant": "§4.1: 1.121 kg throughout",
    "small-step": "§4.2: jumps to 1.5 kg at t = 10 s",
    "large-step": "§4.3: jumps to 2.5 kg at t = 10 s (paper prints 1.5 kg, SPEC §9.9)",
    "ramp": "§4.4: 1.121 kg to 10 s, ramp to 3.0 kg at 20 s, hold to 30 s, back at 40 s",
}


def scenario(
    name: str, *, m_hat: float = 1.121, step_time: float = 10.0, large_mass: float = 2.5
) -> MassProfile:
    """One of the paper's four mass scenarios (SPEC §4) as a :class:`MassProfile`.

    **Arguments:** ``name`` in :data:`SCENARIOS`; ``m_hat`` starting mass [kg];
    ``step_time`` [s] of the steps; ``large_mass`` [kg] after the large step (SPEC §9.9).
    """
    if name not in SCENARIOS:
        raise ValueError(f"scenario must be one of {sorted(SCENARIOS)}, got {name!r}")
    if not (math.isfinite(step_time) and step_time >= 0.0):
        raise ValueError(f"step_time must be finite and >= 0 s, got {step_time!r}")
    t, m = _scenario_breakpoints(name, m_hat, step_time, large_mass)
    return MassProfile.from_breakpoints(t, m)


@user_file("mass file")
def load_mass_profile(path: str | os.PathLike, valid_range: tuple[float, float] | None = None):
    """Read ``{"times": [s], "masses": [kg]}`` into a validated :class:`MassProfile`, its
    masses within ``valid_range`` [kg] (default the paper airframe's
    :data:`~agriuav_jax.model.mass.DEFAULT_MASS_RANGE`; a vehicle's
    :attr:`~agriuav_jax.model.vehicle.Vehicle.profile_range`).

    **Raises:** ``ValueError`` naming the field (see :meth:`MassProfile.from_breakpoints`).
    """
    data = read_json(path, "mass file")
    if not isinstance(data, dict) or set(data) - {"times", "masses"} or len(data) != 2:
        raise ValueError(f'mass file {path}: expected exactly {{"times": [...], "masses": [...]}}')
    times = np.asarray(as_numbers(data["times"], f"mass file {path}: 'times'"), dtype=float)
    masses = np.asarray(as_numbers(data["masses"], f"mass file {path}: 'masses'"), dtype=float)
    if valid_range is None:
        return MassProfile.from_breakpoints(times, masses)
    return MassProfile.from_breakpoints(times, masses, valid_range=valid_range)
