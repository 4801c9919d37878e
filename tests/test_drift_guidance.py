"""Drift compensation in flight (issue 50 §3): the flight software's wind estimate from the
drag it holds against, and the guidance that moves the route upwind by its drift."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agriuav_jax.flight import drift_guidance as dg
from agriuav_jax.model.vehicle import load_vehicle

G = dg.DriftGuidance(settling=1.5)


def _held(params, wind, vel, thrust_axis_tilt=0.0):
    """The signals the flight software sees holding still against ``wind`` (2,) [m/s] at
    velocity ``vel`` (2,): the drag of SPEC §2 on the air-relative velocity, the thrust
    along an axis tilted to carry it and the weight, the specific force the
    accelerometer reads (no acceleration)."""
    k = 0.5 * params.rho * params.drag_coeff * np.array([params.Sx, params.Sy])
    air = np.asarray(vel) - np.asarray(wind)
    drag = k * air * np.abs(air)
    m = 70.0
    force = np.array([drag[0], drag[1], m * params.g])  # T n = m g e3 + D: no acceleration
    thrust = np.linalg.norm(force)
    return thrust, force / thrust, m


def _run(params, wind, vel, v_ref, n, noise=0.0, g=G, seed=0):
    """``n`` position updates (50 Hz) of the filter and the guidance at rest in ``wind``
    (the accelerometer's noise ``noise`` [m/s²] per update), the reference at 2.5 m moving
    at ``v_ref`` (3,) [m/s] without accelerating."""
    thrust, axis, m = _held(params, wind, vel)
    rng = np.random.default_rng(seed)
    accel = noise * rng.standard_normal((n, 3))
    ref = (jnp.array([0.0, 0.0, 2.5]), jnp.asarray(v_ref, float), jnp.zeros(3))
    vel3 = jnp.array([vel[0], vel[1], 0.0])

    def step(s, a):
        s = s._replace(axis=jnp.asarray(axis), thrust=jnp.asarray(thrust))
        return dg.update(g, params, s, vel3, a, ref, 0.02), None

    s, _ = jax.lax.scan(step, dg.init((), jnp.float64), jnp.asarray(accel))
    return s


def test_the_wind_estimate_from_the_drag_converges_and_the_route_moves_upwind():
    """At rest in a known wind, the filter finds it from the drag alone (within 0.05 m/s
    after 60 s of updates), and the shift of the route goes to −ŵ h / v_s, upwind by the
    drift the pattern would have, shrunk where the estimate is not yet sure of it."""
    params = load_vehicle("heavy-sprayer").params
    wind = np.array([1.5, -4.0])
    s = _run(params, wind, [0.0, 0.0], [0.0, 0.0, 0.0], 3000)
    w, var = np.asarray(dg.estimate(G, s)), np.asarray(s.var)
    np.testing.assert_allclose(w, wind, atol=0.05)
    # the shift: the drift of the estimate shrunk by ŵ² / (ŵ² + var), the estimate's own
    # confidence (0.995 across this wind, 0.84 along its weak 1.5 m/s, after 60 s)
    shrunk = -w * w**2 / (w**2 + var) * 2.5 / 1.5
    np.testing.assert_allclose(np.asarray(s.shift), shrunk, rtol=0.01)
    assert s.shift[1] == pytest.approx(-wind[1] * 2.5 / 1.5, rel=0.01)
    assert 0.75 < s.shift[0] / (-wind[0] * 2.5 / 1.5) < 0.95
    # flying along the row at 7 m/s (the air speed large along x: the estimate still holds)
    s = _run(params, wind, [7.0, 0.0], [7.0, 0.0, 0.0], 3000)
    np.testing.assert_allclose(np.asarray(dg.estimate(G, s)), wind, atol=0.05)


def test_on_a_row_the_line_is_held_and_in_calm_air_no_wind_is_invented():
    """On a row at cruise the shift does not move (each line flown straight), whatever the
    estimate does. In calm air, at rest, the accelerometer's noise (0.05 m/s², 3.5 N of
    drag each update) leaves the estimate within 0.75 m/s after 60 s (measured 0.53): the
    drag is quadratic, so a light wind says little (0.06 N of averaged noise is 0.75 m/s
    at zero air speed), and the Kalman gain, small there, keeps the estimate from chasing
    the noise (a filter of the drag's square root would have it at sqrt(3.5 N / k) = 5.5
    m/s per update)."""
    params = load_vehicle("heavy-sprayer").params
    s = _run(params, [0.0, -4.0], [7.0, 0.0], [7.0, 0.0, 0.0], 500)
    np.testing.assert_array_equal(np.asarray(s.shift), 0.0)
    assert abs(float(dg.estimate(G, s)[1]) + 4.0) < 1.0  # the estimate moved meanwhile
    calm = _run(params, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0, 0.0], 3000, noise=0.05)
    assert np.max(np.abs(np.asarray(dg.estimate(G, calm)))) < 0.75


def test_the_shift_is_differentiable_in_the_settling_speed():
    """The guidance is a JAX function: its shift's derivative in the settling speed it
    assumes matches central differences (the shift ∝ 1 / v_s once converged)."""
    params = load_vehicle("heavy-sprayer").params
    thrust, axis, _ = _held(params, [0.0, -3.0], [0.0, 0.0])
    ref = (jnp.array([0.0, 0.0, 2.5]), jnp.zeros(3), jnp.zeros(3))

    def shift_y(settling):
        g = dg.DriftGuidance(settling=1.5)

        def step(s, _):
            s = s._replace(axis=jnp.asarray(axis), thrust=jnp.asarray(thrust))
            s = dg.update(g, params, s, jnp.zeros(3), jnp.zeros(3), ref, 0.02)
            target = -dg.estimate(g, s) * (2.5 / settling)  # the guidance's own target
            return s, target[1]

        _, targets = jax.lax.scan(step, dg.init((), jnp.float64), None, length=2000)
        return targets[-1]

    grad = float(jax.grad(shift_y)(1.5))
    h = 1e-4
    fd = (float(shift_y(1.5 + h)) - float(shift_y(1.5 - h))) / (2 * h)
    assert grad == pytest.approx(fd, rel=1e-5)
    assert grad == pytest.approx(-float(shift_y(1.5)) / 1.5, rel=1e-6)


def test_bad_guidance_settings_name_the_field():
    with pytest.raises(ValueError, match=r"DriftGuidance.settling must be in \(0, 100\]"):
        dg.DriftGuidance(settling=0.0).check()
    with pytest.raises(ValueError, match=r"DriftGuidance.rate must be in"):
        dg.DriftGuidance(settling=1.5, rate=-1.0).check()


def test_a_hover_in_a_crosswind_moves_upwind_by_the_drift_and_off_it_stays_put():
    """The whole loop under `field` (noise, delays, rates; no turbulence): hovering at
    2.5 m in a 4 m/s wind towards the east, the drift compensation moves the vehicle
    upwind to within 15 % of the 6.7 m the droplets would drift; without it (the default,
    ``SimConfig.guidance = None``) it holds its point."""
    from agriuav_jax.field.conditions import conditions_from_dict
    from agriuav_jax.flight import get_controller
    from agriuav_jax.gains.synthesis import synthesize
    from agriuav_jax.model.mass import MassProfile
    from agriuav_jax.model.reference import Hover
    from agriuav_jax.sim.rollout import SimConfig, simulate

    v = load_vehicle("heavy-sprayer")
    gains = get_controller("paper-adaptive").seed(synthesize(v.params)[0], v.params)
    cond = conditions_from_dict(
        {"preset": "field", "wind": {"mean": [0.0, -4.0, 0.0], "turbulence": "none"}}
    )
    prof = MassProfile.from_breakpoints([0.0], [70.0], valid_range=v.mass_range)
    end = {}
    for name, g in (("off", None), ("on", G)):
        cfg = SimConfig(T=40.0, dt=2e-3, save_every=500, guidance=g)
        sol = simulate(v.params, gains, prof, Hover(z=2.5), config=cfg, conditions=cond)
        end[name] = np.asarray(sol.state)[-1, :3]
    assert np.linalg.norm(end["off"][:2]) < 0.1
    assert end["on"][1] == pytest.approx(4.0 * 2.5 / 1.5, rel=0.15)  # +y: west, upwind
    assert abs(end["on"][0]) < 1.0
