"""The deposit (issue 30 §4): analytic passes, mass balance, drift, the CV's gradient and
the S386.2 effective swath of a Gaussian pattern."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.special import erf

from agriuav_jax.mission.dose import (
    Grid,
    Pattern,
    deposit,
    dose_metrics,
    effective_swath,
    single_pass,
)

#: 1 m cells from (-20, -30) m, 140 m along the rows (x), 60 m across (y).
GRID = Grid(origin=(-20.0, -30.0), angle=0.0, cell=1.0, shape=(60, 140))
PATTERN = Pattern(spread=0.8, along=1.0, settling=1.5)
DT, SPEED, H, FLOW = 0.1, 5.0, 2.5, 0.2  # s, m/s, m, L/s


def _passes(ys, h=H, speed=SPEED, length=100.0):
    """Releases every DT along x from 0 to ``length`` at each y of ``ys``, back and forth."""
    n = int(round(length / (speed * DT)))
    pos, vel = [], []
    for j, y in enumerate(ys):
        x = (np.arange(n) + 0.5) * speed * DT
        sign = 1.0 if j % 2 == 0 else -1.0
        x = x if sign > 0 else length - x
        pos.append(np.stack([x, np.full(n, y), np.full(n, h)], 1))
        vel.append(np.tile([sign * speed, 0.0, 0.0], (n, 1)))
    pos, vel = np.concatenate(pos), np.concatenate(vel)
    return jnp.asarray(pos), jnp.asarray(vel), jnp.full(len(pos), FLOW * DT)


def _column(cells):
    """The dose [L/ha] across the rows (ny,) at mid-row (the mean over x in 30–70 m)."""
    dose = np.asarray(cells) / GRID.cell**2 * 1e4
    return dose[:, 50:90].mean(axis=1), dose[:, 50:90]


def _expected(ys, h=H):
    """The dose [L/ha] across the rows of passes at ``ys``: liquid per metre of track
    FLOW / SPEED [L/m] times each cell's share of the cross-track normal."""
    edges = GRID.origin[1] + np.arange(GRID.shape[0] + 1) * GRID.cell
    sigma = PATTERN.spread * h
    total = np.zeros(GRID.shape[0])
    for y in ys:
        cdf = 0.5 * (1 + erf((edges - y) / (math.sqrt(2) * sigma)))
        total += np.diff(cdf)
    return FLOW / SPEED * total * 1e4  # per 1 m of track on a 1 m² cell


def test_one_straight_pass_lays_the_patterns_integral():
    cells, _ = deposit(GRID, PATTERN, *_passes([0.0]))
    mean, block = _column(cells)
    np.testing.assert_allclose(block, np.broadcast_to(mean[:, None], block.shape), rtol=1e-9)
    np.testing.assert_allclose(mean, _expected([0.0]), rtol=1e-9, atol=1e-9)
    # the pattern's peak: FLOW/SPEED · 10⁴ / (σ √2π) per hectare, near the track
    assert mean.max() == pytest.approx(_expected([0.0]).max(), rel=1e-9)


def test_passes_at_a_spacing_are_the_overlap_sum_and_their_cv_the_1d_one():
    ys = [-9.0, -4.5, 0.0, 4.5, 9.0]
    cells, _ = deposit(GRID, PATTERN, *_passes(ys))
    mean, _ = _column(cells)
    expected = _expected(ys)
    np.testing.assert_allclose(mean, expected, rtol=1e-9, atol=1e-9)
    band = slice(30 - 4, 30 + 5)  # y in [-4, 5): between the second and fourth passes
    cells_1d = np.repeat(expected[band], 40)  # the band's cells: 9 across, 40 along
    cv_1d = cells_1d.std(ddof=1) / cells_1d.mean()
    interior = np.zeros(GRID.shape, bool)
    interior[band, 50:90] = True
    m = dose_metrics(cells / GRID.cell**2 * 1e4, interior, interior, target=expected[band].mean())
    assert float(m["cv"]) == pytest.approx(cv_1d, rel=1e-7)
    assert float(m["mean_vs_target"]) == pytest.approx(1.0, rel=1e-7)


def test_the_liquid_on_and_beyond_the_grid_is_what_was_released():
    """Mass balance to 1e-12 with a diagonal leg, a wind and a pass near the edge."""
    pos, vel, vol = _passes([0.0, 27.0])
    diag = jnp.stack([jnp.linspace(0, 60, 50), jnp.linspace(-25, 25, 50), jnp.full(50, 3.0)], 1)
    pos = jnp.concatenate([pos, diag])
    vel = jnp.concatenate([vel, jnp.tile(jnp.array([3.0, 2.5, 0.0]), (50, 1))])
    vol = jnp.concatenate([vol, jnp.full(50, 0.05)])
    cells, beyond = deposit(GRID, PATTERN, pos, vel, vol, wind=jnp.array([1.0, 2.0, 0.0]))
    assert float(beyond) > 1e-3  # some of it did fall beyond the grid
    np.testing.assert_allclose(float(cells.sum() + beyond), float(vol.sum()), rtol=1e-12)


def test_no_wind_no_drift_and_a_crosswind_shifts_the_deposit_by_its_prediction():
    y = GRID.origin[1] + (np.arange(GRID.shape[0]) + 0.5) * GRID.cell
    shifts = []
    for wind in ([0.0, 0.0, 0.0], [0.0, 2.0, 0.0]):
        cells, _ = deposit(GRID, PATTERN, *_passes([0.0]), wind=jnp.asarray(wind))
        mean, _ = _column(cells)
        shifts.append(float((mean * y).sum() / mean.sum()))
    assert abs(shifts[0]) < 1e-9
    assert shifts[1] == pytest.approx(2.0 * H / PATTERN.settling, rel=1e-6)  # 3.33 m


def test_the_cvs_gradient_in_height_and_spacing_matches_central_differences():
    interior = np.zeros(GRID.shape, bool)
    interior[26:35, 50:90] = True

    def cv(theta):
        dh, ds = theta[0], theta[1]
        ys = jnp.array([-2.0, -1.0, 0.0, 1.0, 2.0]) * (4.5 + ds)
        pos, vel, vol = _passes([0.0] * 5, h=H)
        n = len(pos) // 5
        pos = pos.at[:, 1].set(jnp.repeat(ys, n)).at[:, 2].add(dh)
        cells, _ = deposit(GRID, PATTERN, pos, vel, vol)
        return dose_metrics(cells * 1e4, interior, interior, 1.0)["cv"]

    theta = jnp.array([0.1, 0.6])
    g = jax.grad(cv)(theta)
    h = 1e-5
    fd = jnp.array([(cv(theta + h * e) - cv(theta - h * e)) / (2 * h) for e in jnp.eye(2)])
    assert float(jnp.min(jnp.abs(g))) > 1e-4
    np.testing.assert_allclose(g, fd, rtol=1e-5)


def test_the_effective_swath_of_a_gaussian_is_the_poisson_sum_prediction():
    """Passes at spacing s of a normal of σ: CV ≈ √2 exp(−2π² σ²/s²) (the first harmonic of
    the Poisson sum), = 25 % at s = σ √(2π² / ln(√2 / 0.25)) = 3.375 σ."""
    sigma = PATTERN.spread * H
    predicted = sigma * math.sqrt(2 * math.pi**2 / math.log(math.sqrt(2) / 0.25))
    swath = effective_swath(PATTERN, H)
    assert swath == pytest.approx(predicted, abs=0.03)
    y = np.linspace(-30, 30, 6001)
    assert np.trapezoid(single_pass(PATTERN, H, y), y) == pytest.approx(1.0, rel=1e-9)


def test_a_bad_pattern_is_refused_naming_the_field():
    with pytest.raises(ValueError, match=r"spray\.pattern\.settling must be > 0"):
        Pattern(settling=0.0).check()
    with pytest.raises(ValueError, match=r"spray\.pattern\.spread"):
        Pattern(spread="wide").check()


def test_the_comparison_figure_shows_each_map_and_the_cv_against_the_wind(tmp_path):
    """``plots.dose_comparison_figure``: one panel per dose map on one colour scale (0 to
    twice the target) and a last panel of CV [%] against the wind, written as a PNG."""
    from agriuav_jax.plots import dose_comparison_figure, save_figure

    centres = np.stack(np.meshgrid(np.arange(4.0), np.arange(5.0), indexing="ij"), axis=-1)
    maps = {"a": (np.full((4, 5), 20.0), centres), "b": (np.full((4, 5), 10.0), centres)}
    square = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0], [0.0, 4.0]])
    fig = dose_comparison_figure(maps, square, 20.0, {"a": ([0, 3], [0.2, 0.3])})
    axes = fig.axes
    assert [ax.get_title() for ax in axes[:2]] == ["a", "b"]
    assert axes[0].collections[0].get_clim() == (0.0, 40.0)
    np.testing.assert_allclose(axes[2].lines[0].get_ydata(), [20.0, 30.0])
    save_figure(fig, tmp_path / "cmp.png")
    assert (tmp_path / "cmp.png").stat().st_size > 1000
