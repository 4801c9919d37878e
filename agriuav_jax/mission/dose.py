"""Where the liquid lands (issue 30 §4, first part; docs/missions.md): the dose map [L/ha]
on a ground grid, differentiable in the flown path, the flow and the pattern, and the
uniformity metrics of spray applicators.

**The pattern.** Each release of liquid ``V`` [L] at ground position ``c`` and height ``h``
lands as a Gaussian footprint, cross-track standard deviation ``σ_c = spread · h`` (the
spray widens with height as a cone does: a cone of half-angle α covers ``2 h tan α``) and
along-track ``σ_a`` (the rotor wake's spread, constant), shifted downwind by the drift
``w h / v_s``: the horizontal wind ``w`` at spray height for the droplets' fall time, the
height over their settling speed ``v_s``. A Gaussian is the single-peak shape of the
patterns measured under UAV sprayers (Martin et al. 2019, *Drones* 3(4):83) and the most
robust to spacing errors of the shapes SPAT compared (triangles, trapezoids, M- and crown
shapes; "Spread Pattern Analysis Tool (SPAT): I. Development and theoretical examples",
pp. 1341–1350).

**The grid** is laid out in the rows' frame (its x along the rows, :class:`Grid`): on a row
the footprint's axes are the grid's, so each release adds the outer product of two 1-D cell
integrals (differences of ``erf`` at the cell edges) and the liquid is conserved exactly:
what falls on the grid plus what falls beyond it is what was released (tested to 1e-12).
Off the rows' direction the footprint's covariance is taken diagonal in the grid's axes
(its correlation term dropped: ``σ_x² = σ_a² cos² ψ + σ_c² sin² ψ``, ``σ_y²`` alike).

**The metrics** are those of spray pattern tests (ASABE S386.2, as USDA-ARS uses it):
the coefficient of variation (CV) of the dose over the field's interior, its mean against
the target, the shares of the interior under-dosed (< 80 % of target) and over-dosed (> 120
%), the liquid landing outside the field (drift), and the effective swath: the widest pass
spacing whose overlapped single-pass pattern has a CV ≤ 25 %.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.scipy.special import erf

from ..io import as_number

__all__ = ["Pattern", "Grid", "deposit", "dose_metrics", "effective_swath", "single_pass"]

#: Square metres in a hectare.
_HA = 1.0e4


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Pattern:
    """The ground footprint of one release (module docstring): ``spread`` [-] the cross-track
    σ per metre of height, ``along`` [m] the along-track σ, ``settling`` [m/s] the droplets'
    settling speed (a coarse class ≈ 1–2 m/s, a fine one ≈ 0.3 m/s). Leaves: a pytree, so
    that the dose is differentiable in them. The defaults are not a measured pattern: at
    2.5 m their effective swath is 9.3 m, just over the 9 m default row spacing of
    :class:`~agriuav_jax.mission.spraying.FieldMission`; give the pattern of your nozzles."""

    spread: float = 1.1
    along: float = 1.0
    settling: float = 1.5

    def check(self) -> Pattern:
        """Itself, or ``ValueError`` naming the ``spray.pattern`` field that is not > 0."""
        for name in ("spread", "along", "settling"):
            value = getattr(self, name)
            if not as_number(value, f"spray.pattern.{name}") > 0.0:
                raise ValueError(f"spray.pattern.{name} must be > 0, got {value!r}")
        return self


@dataclasses.dataclass(frozen=True)
class Grid:
    """A ground grid in the rows' frame: ``origin`` (2,) [m] its corner in the local frame,
    ``angle`` [rad] its x axis from the local x (north) towards the local y, ``cell`` [m]
    the side of its square cells, ``shape`` ``(ny, nx)``. Static (not a pytree)."""

    origin: tuple[float, float]
    angle: float
    cell: float
    shape: tuple[int, int]

    def to_grid(self, xy: Array) -> Array:
        """Local (…, 2) [m] to grid coordinates (…, 2) [m] (from the corner, along its axes)."""
        c, s = math.cos(self.angle), math.sin(self.angle)
        d = xy - jnp.asarray(self.origin, xy.dtype)
        return jnp.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)

    def centres(self) -> np.ndarray:
        """Cell centres (ny, nx, 2) [m] in the local frame."""
        ny, nx = self.shape
        gx, gy = np.meshgrid((np.arange(nx) + 0.5) * self.cell, (np.arange(ny) + 0.5) * self.cell)
        c, s = math.cos(self.angle), math.sin(self.angle)
        x = self.origin[0] + c * gx - s * gy
        y = self.origin[1] + s * gx + c * gy
        return np.stack([x, y], -1)


def _cell_weights(edges: Array, mean: Array, sigma: Array) -> Array:
    """The share of a normal (mean, σ) in each interval between ``edges`` (n + 1,) (n,)."""
    cdf = 0.5 * (1.0 + erf((edges - mean) / (math.sqrt(2.0) * sigma)))
    return cdf[1:] - cdf[:-1]


def deposit(
    grid: Grid,
    pattern: Pattern,
    pos: Array,
    vel: Array,
    volume: Array,
    wind: Array | None = None,
) -> tuple[Array, Array]:
    """The liquid on the ground of releases at positions ``pos`` (K, 3) [m] (local frame, z
    the height above the ground) moving at ``vel`` (K, 3) [m/s], of ``volume`` (K,) [L]
    each, in the horizontal ``wind`` (K, 3) or (3,) [m/s] (``None``: calm).

    **Returns:** ``(liquid (ny, nx) [L] per cell, beyond [L])``: what each cell holds and
    what fell beyond the grid. The dose [L/ha] is ``liquid / cell² · 10⁴``. Differentiable in
    ``pos``, ``vel``, ``volume``, ``wind`` and ``pattern``. Each release's cell weights
    along the grid's two axes, (K, ny) and (K, nx), then one matrix product: memory
    ``K (nx + ny)``, not a grid per release."""
    dtype = pos.dtype
    ny, nx = grid.shape
    ex = jnp.arange(nx + 1, dtype=dtype) * grid.cell
    ey = jnp.arange(ny + 1, dtype=dtype) * grid.cell
    if wind is None:
        wind = jnp.zeros(3, dtype)
    wind = jnp.broadcast_to(jnp.asarray(wind, dtype), pos.shape)
    c, s = math.cos(grid.angle), math.sin(grid.angle)

    def release(p, v, vol, w):
        h = jnp.maximum(p[2], 0.0)
        centre = grid.to_grid(p[:2] + w[:2] * h / pattern.settling)
        # heading in the grid's axes, and the footprint's σ along them
        vx, vy = c * v[0] + s * v[1], -s * v[0] + c * v[1]
        speed2 = vx * vx + vy * vy
        safe = jnp.where(speed2 > 1e-12, speed2, 1.0)
        cos2 = jnp.where(speed2 > 1e-12, vx * vx / safe, 1.0)
        sa2 = jnp.asarray(pattern.along, dtype) ** 2
        sc2 = (pattern.spread * jnp.maximum(h, 1e-3)) ** 2
        sx = jnp.sqrt(sa2 * cos2 + sc2 * (1.0 - cos2))
        sy = jnp.sqrt(sa2 * (1.0 - cos2) + sc2 * cos2)
        return _cell_weights(ey, centre[1], sy), _cell_weights(ex, centre[0], sx), vol

    wy, wx, vol = jax.vmap(release)(pos, vel, volume, wind)  # (K, ny), (K, nx), (K,)
    cells = wy.T @ (vol[:, None] * wx)  # Σ_k vol_k wy_k ⊗ wx_k
    beyond = jnp.sum(vol * (1.0 - wy.sum(axis=1) * wx.sum(axis=1)))
    return cells, beyond


def dose_metrics(dose: Array, interior: np.ndarray, field: np.ndarray, target: float) -> dict:
    """Uniformity of a ``dose`` map (ny, nx) [L/ha] against ``target`` [L/ha] over the cells
    ``interior`` (ny, nx) bool (the field less its headlands), and the share of the liquid
    on the grid outside the cells ``field`` (ny, nx) bool. **Returns:** a dict of JAX
    scalars: ``cv`` [-], ``mean`` [L/ha], ``mean_vs_target`` [-], ``under``, ``over`` [-]
    (shares of the interior below 80 % and above 120 % of target; step functions: their
    gradient is zero), ``outside_share`` [-]."""
    inside = jnp.asarray(interior, bool)
    n = jnp.sum(inside)
    mean = jnp.sum(jnp.where(inside, dose, 0.0)) / n
    var = jnp.sum(jnp.where(inside, (dose - mean) ** 2, 0.0)) / (n - 1)
    total = jnp.sum(dose)
    outside = jnp.sum(jnp.where(jnp.asarray(field, bool), 0.0, dose))
    return {
        "cv": jnp.sqrt(var) / mean,
        "mean": mean,
        "mean_vs_target": mean / target,
        "under": jnp.sum(inside & (dose < 0.8 * target)) / n,
        "over": jnp.sum(inside & (dose > 1.2 * target)) / n,
        "outside_share": outside / total,
    }


def soft_under(dose: Array, interior: np.ndarray, target: float, softness: float = 0.05):
    """The share of ``interior`` (ny, nx) bool under-dosed (< 80 % of ``target`` [L/ha]) as a
    smooth function of the ``dose`` (ny, nx) [L/ha], for a loss to differentiate: each cell
    counts ``σ((0.8 − dose/target) / softness)`` (a logistic step ``softness`` of the target
    wide) instead of :func:`dose_metrics`'s 0 or 1, whose gradient is zero. Tends to
    ``under`` as ``softness`` → 0 (off the cells exactly at 80 %)."""
    inside = jnp.asarray(interior, bool)
    step = jax.nn.sigmoid((0.8 - dose / target) / softness)
    return jnp.sum(jnp.where(inside, step, 0.0)) / jnp.sum(inside)


def single_pass(pattern: Pattern, height: float, y: np.ndarray) -> np.ndarray:
    """The single pass's cross-track pattern at ``y`` (M,) [m] from the track, per metre of
    track and per litre per metre released (1/m): the cross-track normal at ``height``."""
    sigma = pattern.spread * height
    return np.exp(-0.5 * (np.asarray(y) / sigma) ** 2) / (sigma * math.sqrt(2.0 * math.pi))


def effective_swath(pattern: Pattern, height: float, cv_max: float = 0.25) -> float:
    """The widest pass spacing [m] whose overlapped single-pass pattern (passes at every
    multiple of the spacing, as back-and-forth passes of a symmetric pattern give) has a
    CV ≤ ``cv_max`` over one spacing: the S386.2 effective swath, on a 1 cm search grid."""
    sigma = pattern.spread * height

    def cv(spacing):
        y = (np.arange(400) + 0.5) / 400 * spacing
        k = np.arange(-int(8 * sigma / spacing) - 2, int(8 * sigma / spacing) + 3)
        total = single_pass(pattern, height, y[:, None] - k[None, :] * spacing).sum(1)
        return total.std(ddof=1) / total.mean()

    spacings = np.arange(0.01, 10.0 * sigma, 0.01)
    ok = [s for s in spacings if cv(s) <= cv_max]
    return float(max(ok)) if ok else 0.0
