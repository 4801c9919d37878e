"""A liquid tank's first lateral slosh mode as an equivalent mechanical model (issue 21 §3).

The liquid of an upright tank filled to ``h`` is split into a part fixed to the tank
(``m0`` at height ``h0`` above the bottom) and a moving part (``m1`` at ``h1``) whose
oscillation is the first antisymmetric mode (potential flow, NASA SP-106 ch. 6 / SP-8009;
the heights as Eurocode 8-4 Annex A's convective mass, base pressure excluded):

- upright cylinder of radius ``R``: ``k = ξ / R`` with ``ξ = 1.8412`` (the first zero of
  J₁'), ``m1 / m = 2 R tanh(k h) / (ξ (ξ² − 1) h)``;
- rectangular tank of length ``a`` (body x) and width ``w`` (body y): ``k = π / a`` along
  x (π / w along y), ``m1 / m = 8 a tanh(k h) / (π³ h)``;
- either: ``ω² = g k tanh(k h)``, ``h1 = h [1 − (cosh(k h) − 1) / (k h sinh(k h))]``,
  ``m0 = m − m1``, ``h0 = (m h / 2 − m1 h1) / m0``: total mass and the static centre of
  gravity (``h / 2``) unchanged.

The moving part is a mass on the surface ``z = z1 + ξx² / (2 Lx) + ξy² / (2 Ly)`` of the
tank's frame with ``L = g / ω²`` (a pendulum of length ``L`` to second order in the
angle): its restoring force is the normal force, so it oscillates at ``ω² = f / L`` under
the specific force ``f`` the vehicle feels (``ω`` at hover, none in free fall). A box's two
axes have their own ``L``; its moving mass is the longer axis's (the mode the position loop
meets first), the shorter axis's differs by ``tanh``'s ratio (docs/vehicles.md).
Damping: ``ζ`` of the mode, bare-walled tanks ≈ 0.002 (Mikishev), baffled ≥ 0.025.

Every function here is pure and differentiable in the fill (the liquid mass) and ``ζ``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from .coupling import paraboloid

__all__ = [
    "Tank",
    "SloshModel",
    "XI_CYLINDER",
    "BAFFLED_DAMPING",
    "BARE_DAMPING",
    "slosh_model",
    "slosh_rest_height",
]

#: Smallest liquid mass the model is evaluated at [kg] (an empty tank: m1 → 0).
_EMPTY = 1e-6

#: First zero of the derivative of the Bessel function J₁ (cylinder's first mode).
XI_CYLINDER = 1.8412
#: Thinnest fill [m] the mode's geometry is evaluated at (an emptying tank's last film).
MIN_FILL = 1e-3
#: Damping ratio of the first mode in a bare-walled tank (Mikishev) and with ring baffles.
BARE_DAMPING = 0.002
BAFFLED_DAMPING = 0.025


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Tank:
    """An upright tank, its liquid's density and the slosh mode's damping (SI units).

    - ``shape`` (static): ``"cylinder"`` (``radius``) or ``"box"`` (``length`` along body
      x, ``width`` along body y) [m].
    - ``height`` (static) [m]: the tank's inner height; :attr:`capacity` is the liquid it
      holds. The dynamics never read it (a fill is the payload the mass profile gives);
      vehicle files check that the vehicle's largest payload fits (issue 31). The default
      ``inf`` is a tank whose height is not known, for the model's own tests.
    - ``density`` [kg/m³]; ``damping_ratio`` ζ [-] of the first mode.
    - ``bottom`` [m]: height of the tank's bottom below the vehicle's centre of gravity
      (``h / 2`` of a half-full tank puts the liquid's centre at the vehicle's: the default
      ``None`` keeps it there at every fill, as a tank centred on the airframe does).
    """

    shape: str = dataclasses.field(default="cylinder", metadata=dict(static=True))
    radius: float = 0.2
    length: float = 0.5
    width: float = 0.4
    density: float = 1000.0
    damping_ratio: float = BARE_DAMPING
    height: float = dataclasses.field(default=math.inf, metadata=dict(static=True))

    @property
    def area(self):
        """Horizontal cross-section [m²]."""
        if self.shape == "cylinder":
            return math.pi * self.radius**2
        return self.length * self.width

    @property
    def capacity(self) -> float:
        """The liquid mass a full tank holds [kg]: ``density · area · height``."""
        return float(self.density * self.area * self.height)

    def fill_height(self, liquid_mass):
        """Liquid height ``h`` [m] of ``liquid_mass`` [kg] (any shape)."""
        return liquid_mass / (self.density * self.area)

    def load(self, params, mass):
        """What it takes of the payload [kg]: all of it (its liquid)."""
        return jnp.maximum(mass - params.m_hat, 0.0)

    def moving(self, params, mass, s):
        """The part interface (:func:`~agriuav_jax.model.payload.coupling.with_moving_mass`) at
        total ``mass`` [kg] and state ``s``: ``(m1, surface, damping_per_mass)``, the slosh
        mass, its paraboloid and ``2 ζ ω``; the liquid is ``mass − params.m_hat`` (at least
        1 µg: an empty tank's moving mass vanishes)."""
        liquid = jnp.maximum(mass - params.m_hat, _EMPTY)
        model = slosh_model(self, liquid, params.g)
        z1 = slosh_rest_height(model, liquid, mass - model.m1)
        damping = 2.0 * model.damping * jnp.sqrt(model.omega2)
        return model.m1, paraboloid(s[0:2], z1, model.length), damping

    def wavenumbers(self):
        """``(k_x, k_y)`` [1/m] of the first mode along body x and y."""
        if self.shape == "cylinder":
            k = XI_CYLINDER / self.radius
            return k, k
        return math.pi / self.length, math.pi / self.width


class SloshModel(NamedTuple):
    """The equivalent model at one fill (:func:`slosh_model`), each (*batch):

    ``m1`` moving mass [kg], ``m0`` fixed mass [kg], ``h1``, ``h0`` their heights above the
    bottom [m], ``h`` the fill [m], ``omega2`` (2, *batch) ``ω²`` along body x, y at the
    reference gravity [1/s²], ``length`` (2, *batch) ``L = g / ω² = 1 / (k tanh(k h))`` [m]
    (geometric), ``damping`` ζ."""

    m1: jax.Array
    m0: jax.Array
    h1: jax.Array
    h0: jax.Array
    h: jax.Array
    omega2: jax.Array
    length: jax.Array
    damping: jax.Array


def _mode(k, h):
    """``(k tanh(k h), h1)``: ``ω² / g`` [1/m] and the moving mass's height [m]."""
    kh = k * h
    # h1 / h = 1 − (cosh kh − 1)/(kh sinh kh) = 1 − tanh(kh/2)/kh, the stable form
    return k * jnp.tanh(kh), h * (1.0 - jnp.tanh(0.5 * kh) / kh)


def slosh_model(tank: Tank, liquid_mass, g: float = 9.81) -> SloshModel:
    """The first-mode equivalent model of ``liquid_mass`` [kg] (> 0, any shape) in ``tank``
    under gravity ``g`` [m/s²] (module docstring: SP-106's formulas; fills below
    ``MIN_FILL`` take its geometry, their moving mass still vanishing with the liquid)."""
    m = jnp.asarray(liquid_mass)
    # below a 1 mm film the mode's geometry is the film's: a nearly empty tank keeps a slow,
    # damped mode (of a vanishing mass) instead of a neutral one that no solver resolves
    h = jnp.maximum(tank.fill_height(m), MIN_FILL)
    kx, ky = tank.wavenumbers()
    cx, h1x = _mode(kx, h)
    cy, _ = _mode(ky, h)
    if tank.shape == "cylinder":
        frac = 2.0 * tank.radius * jnp.tanh(kx * h) / (XI_CYLINDER * (XI_CYLINDER**2 - 1.0) * h)
    else:  # the longer axis's mode (k_x ≤ k_y when length ≥ width); dimensions may be traced
        _, h1y = _mode(ky, h)
        frac_x = 8.0 * tank.length * jnp.tanh(kx * h) / (math.pi**3 * h)
        frac_y = 8.0 * tank.width * jnp.tanh(ky * h) / (math.pi**3 * h)
        along_x = jnp.asarray(tank.length) >= jnp.asarray(tank.width)
        frac = jnp.where(along_x, frac_x, frac_y)
        h1x = jnp.where(along_x, h1x, h1y)
    m1 = m * frac
    m0 = m - m1
    h0 = (m * 0.5 * h - m1 * h1x) / m0
    curvature = jnp.stack([cx, cy])  # 1 / L: geometric, so free fall (g = 0) is regular
    return SloshModel(
        m1=m1,
        m0=m0,
        h1=h1x,
        h0=h0,
        h=h,
        omega2=g * curvature,
        length=1.0 / curvature,
        damping=jnp.asarray(tank.damping_ratio) + 0.0 * m,
    )


def slosh_rest_height(model, liquid_mass, rigid_mass):
    """``z1`` [m]: the moving mass's rest height above the rigid part's centre of gravity
    from the :class:`SloshModel`: the fixed liquid moves the rigid part's centre of gravity
    by ``m0 h0' / M`` (``h0'`` its height above the liquid's centre), and the tank is centred
    on the airframe (the liquid's centre of gravity at the airframe's at every fill), so the
    static centre of gravity of the whole vehicle stays the airframe's."""
    z1 = model.h1 - 0.5 * model.h  # above the liquid's (= the airframe's) centre
    z0 = model.h0 - 0.5 * model.h
    return z1 - model.m0 * z0 / rigid_mass
