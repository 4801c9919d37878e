"""Tank slosh (issue 21 §3, §6): the equivalent model's frequency, mass split and centre of
gravity against SP-106's formulas; the coupled vehicle's momentum and energy; the damping's
log decrement; gradients in the fill and the damping against central differences."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agriuav_jax.model import dynamics as dyn
from agriuav_jax.model.params import UAVParams
from agriuav_jax.model.payload import (
    XI_CYLINDER,
    Tank,
    slosh_model,
    slosh_rest_height,
    with_moving_mass,
)

jax.config.update("jax_enable_x64", True)

#: A carrier 10⁹ times heavier than its liquid: held fixed by its own inertia, in hover.
HELD = UAVParams(m_hat=1e9, Ixx=1e12, Iyy=1e12, Izz=1e12)


def _frame(x):
    return dyn.rotation_matrix_quat(x[6:10]), x[10:13]


@functools.partial(jax.jit, static_argnames=("n", "dt"))
def _scan(params, part, mass, z0, speeds, n, dt):
    plant = with_moving_mass(params, part, dyn.state_derivative_quat, _frame, 13, slice(10, 13))
    step = dyn.rk4(lambda z: plant(z, speeds, mass, None), dt)
    return jax.lax.scan(lambda z, _: (step(z),) * 2, z0, None, length=n)[1]


def _rollout(params, part, mass, s0, T, x0=None, speeds=None, dt=1e-3):
    """RK4 of the quaternion rigid state and the part's (13 + 4) at constant rotor speeds
    (jitted once per horizon and step: the tests of one kind share a compilation)."""
    x0 = jnp.zeros(13).at[6].set(1.0) if x0 is None else x0
    if speeds is None:  # hover
        speeds = jnp.full(4, jnp.sqrt(mass * params.g / (4 * params.b)))
    mass = jnp.asarray(mass, float)
    return _scan(params, part, mass, jnp.concatenate([x0, s0]), speeds, round(T / dt), dt)


def _period(xi, dt=1e-3):
    """Mean period [s] between upward zero crossings (linear interpolation)."""
    t = np.arange(1, len(xi) + 1) * dt
    i = np.where((xi[:-1] < 0) & (xi[1:] >= 0))[0]
    tc = t[i] - xi[i] * dt / (xi[i + 1] - xi[i])
    return np.mean(np.diff(tc))


def _liquid(tank, h):
    return h * tank.density * tank.area


@pytest.mark.parametrize("h_over_r", [0.25, 0.5, 1.0, 2.0])
def test_cylinder_slosh_frequency_is_sp106s_on_a_held_vehicle(h_over_r):
    tank = Tank(radius=0.2, damping_ratio=0.0)
    ml = _liquid(tank, h_over_r * 0.2)
    xi = XI_CYLINDER
    w2 = 9.81 * xi / 0.2 * np.tanh(xi * h_over_r)  # SP-106, first antisymmetric mode
    T = 2 * np.pi / np.sqrt(w2)  # 0.66-1.0 s: 12 s hold 12 periods or more
    zs = _rollout(HELD, tank, HELD.m_hat + ml, jnp.array([0.002, 0.0, 0.0, 0.0]), 12.0, dt=2e-3)
    assert _period(np.asarray(zs[:, 13]), 2e-3) == pytest.approx(T, rel=0.01)
    assert np.abs(np.asarray(zs[:, 14])).max() < 1e-12  # a mode along x stays along x


def test_box_slosh_frequency_along_each_axis():
    tank = Tank(shape="box", length=0.5, width=0.3, damping_ratio=0.0)
    h = 0.2
    ml = _liquid(tank, h)
    s0 = jnp.array([0.002, 0.002, 0.0, 0.0])
    zs = np.asarray(_rollout(HELD, tank, HELD.m_hat + ml, s0, 12.0, dt=2e-3))
    for axis, span in ((0, 0.5), (1, 0.3)):
        k = np.pi / span
        T = 2 * np.pi / np.sqrt(9.81 * k * np.tanh(k * h))
        assert _period(zs[:, 13 + axis], 2e-3) == pytest.approx(T, rel=0.01)


@pytest.mark.parametrize("shape", ["cylinder", "box"])
def test_masses_add_up_and_the_static_centre_of_gravity_is_kept_at_every_fill(shape):
    tank = Tank(shape=shape, radius=0.25, length=0.6, width=0.4)
    for h in np.linspace(0.02, 0.8, 9):
        ml = _liquid(tank, h)
        m = slosh_model(tank, ml)
        assert float(m.h) == pytest.approx(h)
        assert float(m.m0 + m.m1) == pytest.approx(ml, rel=1e-12)
        assert 0 < float(m.m1) < ml and 0 < float(m.h1) < h
        assert float(m.m0 * m.h0 + m.m1 * m.h1) == pytest.approx(ml * h / 2, rel=1e-12)
    # deep tanks: the moving share falls, shallow: it tends to 2/(ξ²−1) (cylinder)
    deep = slosh_model(Tank(radius=0.2), _liquid(Tank(radius=0.2), 1.0))
    assert float(deep.m1) / _liquid(Tank(radius=0.2), 1.0) < 0.1


def test_free_vehicle_conserves_momentum_and_energy_without_damping():
    P = UAVParams(g=0.0, drag_coeff=0.0)  # no external force
    tank = Tank(radius=0.1, damping_ratio=0.0)
    ml = 1.0
    mass = P.m_hat + ml
    model = slosh_model(tank, ml, 9.81)
    periods = 100 * 2 * np.pi / float(jnp.sqrt(model.omega2[0]))  # at 1 g, 64 s
    q0 = dyn.quat_from_euler(jnp.array([0.1, -0.2, 0.3]))
    x0 = jnp.concatenate(
        [jnp.zeros(3), jnp.array([0.3, -0.2, 0.1]), q0, jnp.array([0.5, -0.3, 0.8])]
    )
    s0 = jnp.array([0.02, -0.01, 0.05, 0.03])
    zs = _rollout(P, tank, mass, s0, round(periods, 1), x0=x0, speeds=jnp.zeros(4))
    M = mass - model.m1
    z1 = slosh_rest_height(model, ml, M)
    L = model.length

    def momentum_energy(z):
        v, R, w, xi, xd = z[3:6], dyn.rotation_matrix_quat(z[6:10]), z[10:13], z[13:15], z[15:17]
        r1 = jnp.array([xi[0], xi[1], z1 + 0.5 * (xi[0] ** 2 / L[0] + xi[1] ** 2 / L[1])])
        rd = jnp.array([xd[0], xd[1], xi[0] * xd[0] / L[0] + xi[1] * xd[1] / L[1]])
        v1 = v + R @ (jnp.cross(w, r1) + rd)
        J = jnp.array([P.Ixx, P.Iyy, P.Izz])
        return M * v + model.m1 * v1, 0.5 * (M * v @ v + jnp.sum(J * w * w) + model.m1 * v1 @ v1)

    p0, e0 = momentum_energy(jnp.concatenate([x0, s0]))
    p, e = jax.vmap(momentum_energy)(zs)
    assert np.abs(np.asarray(p) - np.asarray(p0)[None]).max() < 1e-9
    assert np.abs(np.asarray(e) / float(e0) - 1).max() < 1e-6
    assert np.abs(np.asarray(zs[:, 13:15])).max() > 0.1  # the liquid did move


def test_log_decrement_is_the_damping_ratios():
    zeta = 0.02
    tank = Tank(radius=0.2, damping_ratio=zeta)
    s0 = jnp.array([0.002, 0, 0, 0.0])
    zs = _rollout(HELD, tank, HELD.m_hat + _liquid(tank, 0.2), s0, 12.0, dt=2e-3)
    xi = np.asarray(zs[:, 13])
    peaks = [xi[i] for i in range(1, len(xi) - 1) if xi[i - 1] < xi[i] >= xi[i + 1] and xi[i] > 0]
    delta = np.mean(np.diff(np.log(peaks)))
    assert -delta == pytest.approx(2 * np.pi * zeta / np.sqrt(1 - zeta**2), rel=0.01)


def test_gradients_in_fill_and_damping_match_central_differences():
    P = UAVParams()  # the paper's airframe, hovering, 0.1-1 kg of liquid on board

    def final_state(liquid, zeta):
        tank = Tank(radius=0.08, damping_ratio=zeta)
        x0 = jnp.zeros(13).at[6].set(1.0).at[10].set(0.2)  # a roll rate excites the slosh
        s0 = jnp.array([0.002, 0, 0, 0.0])
        zs = _rollout(P, tank, P.m_hat + liquid, s0, 0.5, x0=x0, dt=2e-3)
        return zs[-1, 13] + zs[-1, 1] + zs[-1, 10]  # slosh, position y, roll rate

    args = (jnp.asarray(0.6), jnp.asarray(0.03))
    grad = jax.grad(final_state, argnums=(0, 1))(*args)
    for i, h in ((0, 1e-4), (1, 1e-5)):
        up = list(args)
        dn = list(args)
        up[i] = up[i] + h
        dn[i] = dn[i] - h
        fd = (final_state(*up) - final_state(*dn)) / (2 * h)
        assert float(grad[i]) == pytest.approx(float(fd), rel=1e-5, abs=1e-10)


def _tank_vehicle(**tank):
    from agriuav_jax.model.vehicle import vehicle_from_dict

    return vehicle_from_dict(
        {"tank": {"radius": 0.06, "height": 0.3, **tank}}
    )  # the paper's airframe


def test_slosh_off_is_todays_rollout_and_on_records_the_slosh():
    import agriuav_jax as ag
    from agriuav_jax.gains.synthesis import synthesize

    off = _tank_vehicle(slosh=False)
    assert off.params == UAVParams() and off.tank is not None
    gains, _ = synthesize()
    prof = ag.MassProfile(np.array([0.0, 1.0, 1.0, 3.0]), np.array([1.621, 1.621, 1.121, 1.121]))
    cfg = ag.SimConfig(T=3.0)
    rigid = ag.simulate(UAVParams(), gains, prof, ag.Helix(), config=cfg)
    assert rigid.payload is None
    on = _tank_vehicle(damping_ratio=0.01)
    wet = ag.simulate(on.params, gains, prof, ag.Helix(), config=cfg)
    assert wet.payload.shape == (cfg.n_saved, 4)
    assert not bool(wet.metrics.diverged)
    xi = np.asarray(wet.payload[:, :2])
    assert 1e-5 < np.abs(xi).max() < 0.05  # the helix's start and the drop move the liquid
    assert np.abs(np.asarray(wet.state) - np.asarray(rigid.state)).max() > 1e-6


def test_the_linearised_loop_has_the_coupled_slosh_mode():
    from agriuav_jax.analysis.linearize import closed_loop, jacobian, trim
    from agriuav_jax.gains.synthesis import synthesize

    v = _tank_vehicle(damping_ratio=0.01)
    gains, _ = synthesize()
    loop = closed_loop(params=v.params)
    assert loop.names[-4:] == [
        "payload.xi_x",
        "payload.xi_y",
        "payload.xi_dot_x",
        "payload.xi_dot_y",
    ]
    mass, liquid = 1.621, 0.5
    z, res = trim(loop, mass, gains)
    assert float(res) < 1e-10 and np.abs(np.asarray(z[-4:])).max() < 1e-10  # level: at rest
    ev = np.linalg.eigvals(np.asarray(jacobian(loop, z, mass, gains)))
    s = np.log(ev[np.abs(ev) > 0].astype(complex)) / loop.period
    model = slosh_model(v.tank, liquid)
    # the liquid against a free vehicle of mass M: ω √(1 + m1 / M) (two bodies, one spring)
    w = float(np.sqrt(model.omega2[0])) * np.sqrt(1 + float(model.m1) / (mass - float(model.m1)))
    near = s[np.argmin(np.abs(np.abs(s.imag) - w))]
    assert abs(near.imag) == pytest.approx(w, rel=0.01)
    assert -near.real > 0  # damped
    # the certificate's payload modes (issue 29 §4): one along x and one along y, at the
    # coupled frequency, each with the liquid's own damping on a held vehicle, ζω (SP-106)
    from agriuav_jax.analysis.certificate import payload_modes

    found = payload_modes(np.asarray(jacobian(loop, z, mass, gains)), loop.names,
                          loop.period, v.params, mass)  # fmt: skip
    modes = sorted(found["payload_modes"], key=lambda m: m["axis"])
    assert [m["axis"] for m in modes] == ["x", "y"]
    for m, w2 in zip(modes, np.asarray(model.omega2), strict=True):
        assert 2 * np.pi * m["frequency_hz"] == pytest.approx(w, rel=0.01)
        assert m["own_decay_rate"] == pytest.approx(0.01 * np.sqrt(w2), rel=1e-12)
        assert 0.0 < m["decay_rate"] < found["decay_rate_rigid"]


def test_the_tuners_constraints_follow_the_payload_modes():
    """Constraints on a loop with a tank (issue 29 §4): per mass one decay slack of the
    modes but the slosh's and one slack per slosh mode, ``decay / own − 0.5``, as the
    certificate finds them (their gradients: ``tests/test_certify.py``)."""
    from agriuav_jax.analysis.certificate import payload_modes
    from agriuav_jax.analysis.linearize import closed_loop, jacobian, trim
    from agriuav_jax.gains.synthesis import synthesize
    from agriuav_jax.tuning.constraints import PAYLOAD, Constraints, check, slacks

    v = _tank_vehicle(damping_ratio=0.01)
    gains, _ = synthesize()
    c = Constraints(min_decay_rate=0.1, mass_range=(1.221, 1.621), n_masses=2, params=v.params)
    s = slacks(c, gains)
    loop = closed_loop(params=v.params)
    ratios = []
    for m in (1.221, 1.621):
        mine = [x for x in s if x.mass == m]
        assert [x.channel for x in mine] == [None, PAYLOAD, PAYLOAD]
        z, _ = trim(loop, m, gains)
        want = payload_modes(np.asarray(jacobian(loop, z, m, gains)), loop.names, loop.period,
                             v.params, m)  # fmt: skip
        assert mine[0].value == pytest.approx(want["decay_rate_rigid"] - 0.1, rel=1e-9)
        mode = sorted(p["decay_rate"] / p["own_decay_rate"] for p in want["payload_modes"])
        np.testing.assert_allclose(sorted(x.value + 0.5 for x in mine[1:]), mode, rtol=1e-9)
        ratios += mode
    feasible, info = check(c, gains)
    assert feasible == all(x.value >= 0 for x in s)
    assert info["payload_damping_min"] == pytest.approx(min(ratios), rel=1e-9)
    with pytest.raises(ValueError, match="constraints.min_payload_damping must be >= 0"):
        Constraints(min_payload_damping=-1.0)


def _oscillators(tank, liquid, k_in_phase):
    """A hand-checkable loop over one hyperperiod T = 0.02 s: a rigid mode pair (−1 and
    −3 /s) and the liquid's two SP-106 oscillators, ``ξ̈ = −ω² ξ − 2ζω ξ̇ + k ξ̇`` along x (a
    loop pushing the slosh in phase with its velocity: decay ζω − k/2) and ``k = 0`` along
    y. **Returns:** ``(A, names, T)``."""
    import scipy.linalg

    model = slosh_model(tank, liquid)
    wx, wy = np.sqrt(np.asarray(model.omega2))
    zeta = tank.damping_ratio
    Ac = np.zeros((6, 6))
    Ac[0:2, 0:2] = [[0.0, 1.0], [-3.0, -4.0]]
    Ac[2, 4] = Ac[3, 5] = 1.0
    Ac[4, 2], Ac[4, 4] = -(wx**2), -2 * zeta * wx + k_in_phase
    Ac[5, 3], Ac[5, 5] = -(wy**2), -2 * zeta * wy
    names = ["state.z", "state.vz", "payload.xi_x", "payload.xi_y", "payload.xi_dot_x",
             "payload.xi_dot_y"]  # fmt: skip
    return scipy.linalg.expm(0.02 * Ac), names, 0.02


def test_the_payload_requirement_on_hand_checkable_oscillators():
    """The certificate's payload modes on a loop known by hand: the liquid alone decays at
    its own ζω along each axis (ratio 1, certified at half); a loop feeding the slosh back
    in phase with its velocity by k lowers the decay to ζω − k/2 (ratio 1 − k/(2ζω)), which
    fails below half and, past 2ζω, is unstable; the rigid modes keep their −1 /s."""
    from agriuav_jax.analysis.certificate import _payload_requirement, payload_modes

    tank = Tank(shape="box", length=0.45, width=0.35, damping_ratio=0.025)
    params = dataclasses.replace(UAVParams(), payload=tank)
    mass, liquid = 3.121, 2.0
    model = slosh_model(tank, liquid)
    own = 0.025 * np.sqrt(np.asarray(model.omega2))
    for k_over, ratio, passes in ((0.0, 1.0, True), (1.2, 0.4, False), (2.2, -0.1, False)):
        A, names, T = _oscillators(tank, liquid, k_over * own[0])
        found = payload_modes(A, names, T, params, mass)
        assert found["decay_rate_rigid"] == pytest.approx(1.0, rel=1e-9)
        by_axis = {m["axis"]: m for m in found["payload_modes"]}
        assert sorted(by_axis) == ["x", "y"]
        np.testing.assert_allclose([by_axis[a]["own_decay_rate"] for a in "xy"], own, rtol=1e-12)
        assert by_axis["x"]["decay_rate"] == pytest.approx(own[0] * ratio, rel=1e-9, abs=1e-12)
        assert by_axis["y"]["decay_rate"] == pytest.approx(own[1], rel=1e-9)
        req = _payload_requirement([found], 0.5)
        assert req["value"] == pytest.approx(min(ratio, 1.0), abs=1e-9)
        assert req["pass"] is passes and req["stable"] is (ratio > 0)


def test_slung_load_swings_at_the_coupled_pendulums_frequency_under_constant_thrust():
    from agriuav_jax.model.payload import Slung

    P = UAVParams()
    load, length = 0.8, 1.5
    part = Slung(length=length)
    mass = P.m_hat + load  # hover speeds: thrust = the weight of both
    s0 = jnp.array([0.02, 0.0, 0.0, 0.0])
    w = np.sqrt(P.g * (1 + load / P.m_hat) / length)  # Sreenath, Lee and Kumar 2013
    T = 2 * np.pi / w
    zs = np.asarray(_rollout(P, part, mass, s0, 12.0, dt=2e-3))
    assert _period(zs[:, 13], 2e-3) == pytest.approx(T, rel=0.01)
    assert np.abs(zs[:, 10:13]).max() < 1e-9  # the cable pulls through the CG: no torque


def test_the_heavy_sprayers_box_tank_sloshes_in_a_jitted_rollout():
    import agriuav_jax as ag
    from agriuav_jax.gains.synthesis import synthesize
    from agriuav_jax.model.vehicle import vehicle_from_dict

    v = vehicle_from_dict({"preset": "heavy-sprayer", "tank": {"slosh": True}})
    gains, _ = synthesize(v.params)
    prof = ag.MassProfile(np.array([0.0, 100.0]), np.array([90.0, 50.0]))  # draining
    ref = ag.Lawnmower(row_length=20.0, spacing=18.0, speed=7.0, altitude=2.5, ramp_time=1.0)
    sol = ag.simulate(v.params, gains, prof, ref, config=ag.SimConfig(T=2.0))
    assert not bool(sol.metrics.diverged)
    assert 1e-6 < np.abs(np.asarray(sol.payload[:, 0])).max() < 0.05  # the start moves it


def _both(fraction=0.4, length=1.2, hinge=0.1, radius=0.1, damping=0.0):
    from agriuav_jax.model.payload import Parts, Slung

    slung = Slung(length=length, fraction=fraction, hinge=hinge)
    return Parts((slung, Tank(radius=radius, damping_ratio=damping)))


def test_a_slung_load_and_a_tank_together_conserve_momentum_and_energy():
    """Two moving parts (a 12×12 Newton–Euler solve): no external force, no damping, a
    tumbling vehicle; the load takes its fraction of the payload, the liquid the rest."""
    P = UAVParams(g=0.0, drag_coeff=0.0)
    parts = _both()
    slung, tank = parts.parts
    payload = 1.0
    mass = P.m_hat + payload
    m_load = slung.fraction * payload
    liquid = payload - m_load
    model = slosh_model(tank, liquid, 9.81)
    M = mass - m_load - model.m1
    z1 = slosh_rest_height(model, liquid, mass - m_load - model.m1)
    L = model.length
    q0 = dyn.quat_from_euler(jnp.array([0.1, -0.2, 0.3]))
    # a slow tumble: with nothing pulling the load down it drifts out along its sphere (10 s:
    # to 0.82 of the cable's length; the chart ξ ends where the cable is horizontal)
    x0 = jnp.concatenate(
        [jnp.zeros(3), jnp.array([0.3, -0.2, 0.1]), q0, jnp.array([0.025, -0.015, 0.04])]
    )
    s0 = jnp.array([0.2, -0.1, 0.02, -0.02, 0.02, -0.01, 0.05, 0.03])
    zs = _rollout(P, parts, mass, s0, 10.0, x0=x0, speeds=jnp.zeros(4))

    def momentum_energy(z):
        v, R, w = z[3:6], dyn.rotation_matrix_quat(z[6:10]), z[10:13]
        xl, xld, xi, xd = z[13:15], z[15:17], z[17:19], z[19:21]
        rho = jnp.sqrt(slung.length**2 - xl @ xl)
        rl = jnp.array([xl[0], xl[1], -slung.hinge - rho])
        rld = jnp.array([xld[0], xld[1], (xl @ xld) / rho])
        r1 = jnp.array([xi[0], xi[1], z1 + 0.5 * (xi[0] ** 2 / L[0] + xi[1] ** 2 / L[1])])
        rd = jnp.array([xd[0], xd[1], xi[0] * xd[0] / L[0] + xi[1] * xd[1] / L[1]])
        vl = v + R @ (jnp.cross(w, rl) + rld)
        v1 = v + R @ (jnp.cross(w, r1) + rd)
        J = jnp.array([P.Ixx, P.Iyy, P.Izz])
        p = M * v + m_load * vl + model.m1 * v1
        e = 0.5 * (M * v @ v + jnp.sum(J * w * w) + m_load * vl @ vl + model.m1 * v1 @ v1)
        return p, e

    p0, e0 = momentum_energy(jnp.concatenate([x0, s0]))
    p, e = jax.vmap(momentum_energy)(zs)
    assert np.abs(np.asarray(p) - np.asarray(p0)[None]).max() < 1e-9
    assert np.abs(np.asarray(e) / float(e0) - 1).max() < 1e-6
    assert np.abs(np.asarray(zs[:, 13:15])).max() > 0.5  # the load swung
    assert np.abs(np.asarray(zs[:, 17:19])).max() > 0.01  # the liquid moved


def test_on_a_held_vehicle_each_part_keeps_its_own_frequency():
    parts = _both(fraction=0.5, length=1.5, hinge=0.0, radius=0.2, damping=0.0)
    slung, tank = parts.parts
    payload = 2.0 * _liquid(tank, 0.2)  # the tank holds half: h/R = 1
    mass = HELD.m_hat + payload
    s0 = jnp.array([0.02, 0.0, 0.0, 0.0, 1e-3, 0.0, 0.0, 0.0])
    zs = np.asarray(_rollout(HELD, parts, mass, s0, 12.0, dt=2e-3))
    w_load = np.sqrt(HELD.g / slung.length)
    k = XI_CYLINDER / tank.radius
    w_tank = np.sqrt(HELD.g * k * np.tanh(k * 0.2))
    assert _period(zs[:, 13], 2e-3) == pytest.approx(2 * np.pi / w_load, rel=0.01)
    assert _period(zs[:, 17], 2e-3) == pytest.approx(2 * np.pi / w_tank, rel=0.01)


def test_parts_of_one_are_that_part():
    from agriuav_jax.model.payload import Parts

    tank = Tank(radius=0.1, damping_ratio=0.01)
    mass = UAVParams().m_hat + 0.5
    s0 = jnp.array([0.01, -0.02, 0.0, 0.1])
    a = _rollout(UAVParams(), tank, mass, s0, 0.5)
    b = _rollout(UAVParams(), Parts((tank,)), mass, s0, 0.5)
    assert np.array_equal(np.asarray(a), np.asarray(b))
