"""Reference trajectories (SPEC §5): position, velocity and acceleration in {E}.

Each reference is an immutable pytree (its numbers are leaves, so changing a radius or a
speed does not recompile) and is called as ``ref(t) -> (p, v, a)``, each (3,), in m,
m/s and m/s². The yaw reference is 0 (the paper's choice, SPEC §5).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

__all__ = ["Helix", "Hover", "Lawnmower", "TRAJECTORIES", "make_reference"]


def _check_positive(owner: str, **values: float) -> None:
    for name, v in values.items():
        try:
            v = float(v)
        except TypeError:
            continue
        if not (math.isfinite(v) and v > 0.0):
            raise ValueError(f"{owner}.{name} must be finite and > 0, got {v!r}")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Helix:
    """``p_ref(t) = (R cos wt, R sin wt, z0 + vz t)`` (SPEC §5, the paper-scenario default).

    Fields: ``radius`` R [m], ``omega`` w [rad/s], ``z0`` [m], ``vz`` [m/s].
    """

    radius: float = 2.0
    omega: float = 2.0 * math.pi / 20.0
    z0: float = 1.0
    vz: float = 0.1

    def __call__(self, t: ArrayLike) -> tuple[Array, Array, Array]:
        r, w = self.radius, self.omega
        c, s = jnp.cos(w * t), jnp.sin(w * t)
        zero = jnp.zeros_like(c)
        p = jnp.stack([r * c, r * s, self.z0 + self.vz * t])
        v = jnp.stack([-r * w * s, r * w * c, self.vz + zero])
        a = jnp.stack([-r * w * w * c, -r * w * w * s, zero])
        return p, v, a


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Hover:
    """A fixed point ``(x, y, z)`` [m] (SPEC §5 default (0, 0, 1))."""

    x: float = 0.0
    y: float = 0.0
    z: float = 1.0

    def __call__(self, t: ArrayLike) -> tuple[Array, Array, Array]:
        zero = 0.0 * jnp.asarray(t)
        p = jnp.stack([self.x + zero, self.y + zero, self.z + zero])
        return p, jnp.stack([zero, zero, zero]), jnp.stack([zero, zero, zero])


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Lawnmower:
    """The spraying pattern of a field (SPEC §5): rows along x joined by semicircular turns.

    Rows of ``row_length`` [m] alternate in x, ``spacing`` [m] apart in +y, at ``altitude``
    [m], starting at ``(x0, y0)``; the path is flown at ``speed`` [m/s] after a smooth
    start (constant tangential acceleration over ``ramp_time`` [s]). Position and velocity
    are continuous (the path is tangent-continuous, C¹); the acceleration steps where a
    row meets a turn (curvature changes from 0 to 2/spacing).
    """

    row_length: float = 10.0
    spacing: float = 2.0
    speed: float = 1.0
    altitude: float = 2.0
    x0: float = 0.0
    y0: float = 0.0
    ramp_time: float = 2.0

    def __post_init__(self):
        _check_positive(
            "Lawnmower",
            row_length=self.row_length,
            spacing=self.spacing,
            speed=self.speed,
            ramp_time=self.ramp_time,
        )

    def _arc(self, t):
        v, tr = self.speed, self.ramp_time
        ramping = t < tr
        s = jnp.where(ramping, 0.5 * v * t * t / tr, v * (t - 0.5 * tr))
        sd = jnp.where(ramping, v * t / tr, v)
        sdd = jnp.where(ramping, v / tr, 0.0)
        return s, sd, sdd

    def __call__(self, t: ArrayLike) -> tuple[Array, Array, Array]:
        t = jnp.maximum(jnp.asarray(t), 0.0)
        length, r = self.row_length, 0.5 * self.spacing
        s, sd, sdd = self._arc(t)
        half_turn = math.pi * r
        cycle = 2.0 * length + 2.0 * half_turn
        c = jnp.floor(s / cycle)
        u = s - c * cycle
        yc = self.y0 + c * 2.0 * self.spacing
        one, zero = jnp.ones_like(u), jnp.zeros_like(u)

        # four sections of a cycle: row out, turn, row back, turn
        b1 = jnp.clip((u - length) / r, 0.0, math.pi)
        b2 = jnp.clip((u - 2.0 * length - half_turn) / r, 0.0, math.pi)
        w = u - length - half_turn
        sections = [
            ((self.x0 + u, yc + zero), (one, zero), (zero, zero)),
            (
                (self.x0 + length + r * jnp.sin(b1), yc + r - r * jnp.cos(b1)),
                (jnp.cos(b1), jnp.sin(b1)),
                (-jnp.sin(b1) / r, jnp.cos(b1) / r),
            ),
            ((self.x0 + length - w, yc + 2.0 * r + zero), (-one, zero), (zero, zero)),
            (
                (self.x0 - r * jnp.sin(b2), yc + 3.0 * r - r * jnp.cos(b2)),
                (-jnp.cos(b2), jnp.sin(b2)),
                (jnp.sin(b2) / r, jnp.cos(b2) / r),
            ),
        ]
        idx = (
            (u >= length).astype(jnp.int32)
            + (u >= length + half_turn).astype(jnp.int32)
            + (u >= 2.0 * length + half_turn).astype(jnp.int32)
        )

        def pick(k, comp):
            vals = jnp.stack([sec[k][comp] for sec in sections])
            return vals[idx]

        px, py = pick(0, 0), pick(0, 1)
        tx, ty = pick(1, 0), pick(1, 1)
        kx, ky = pick(2, 0), pick(2, 1)
        alt = self.altitude + zero
        p = jnp.stack([px, py, alt])
        v = jnp.stack([tx * sd, ty * sd, zero])
        a = jnp.stack([kx * sd * sd + tx * sdd, ky * sd * sd + ty * sdd, zero])
        return p, v, a


#: Trajectory names accepted by the CLI and :func:`make_reference`.
TRAJECTORIES = {"helix": Helix, "hover": Hover, "lawnmower": Lawnmower}


def make_reference(name: str, **kwargs):
    """A reference by name (``helix``, ``hover``, ``lawnmower``) with its defaults."""
    if name not in TRAJECTORIES:
        raise ValueError(f"trajectory must be one of {sorted(TRAJECTORIES)}, got {name!r}")
    return TRAJECTORIES[name](**kwargs)
