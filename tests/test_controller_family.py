"""The controllers real vehicles fly, behind the flight-software interface (issue 20):
``se3`` against RotorPy's ``SE3Control``, ``lqr``'s differentiable ``dlqr`` against
python-control and finite differences, and for each: hover at its seed under ideal and
field (trim thrust = m g), the decay rate of a hand-checkable loop, gradients against
central differences, jit against eager, vmap against a loop, and its gains files."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import agriuav_jax as ag
from agriuav_jax.analysis import linearize as lin
from agriuav_jax.cli import main
from agriuav_jax.flight import (
    CONTROLLERS,
    IndiGains,
    LQRGains,
    Px4Gains,
    SE3Gains,
    controller_of,
)
from agriuav_jax.flight import lqr as lqr_mod
from agriuav_jax.flight import px4 as px4_mod
from agriuav_jax.flight.base import AttitudeInput, PositionInput
from agriuav_jax.flight.laws import ControllerConfig
from agriuav_jax.gains.files import load_gains, save_gains
from agriuav_jax.model import dynamics

P = ag.UAVParams()
SE3_I = dataclasses.replace(SE3Gains(), ki_pos=jnp.array([0.5, 0.5, 2.0]))
FAMILY = {
    "se3": SE3Gains(),
    "se3+ki": SE3_I,
    "lqr": LQRGains(),
    "px4": Px4Gains(),
    "indi": IndiGains(),
}


#: Three parameters of each controller that the gradient and vmap tests scale.
_SCALED = {
    IndiGains: ("k_pos", "k_vel", "k_att"),
    Px4Gains: ("MPC_XY_VEL_P_ACC", "MPC_Z_VEL_P_ACC", "MC_ROLLRATE_P"),
    SE3Gains: ("kp_pos", "kd_pos", "kp_att"),
    LQRGains: ("q_pos", "q_vel", "r"),
}


def _with_scale(gains, s):
    """The three parameters of ``_SCALED`` times ``exp(s)`` (s (3,))."""
    names = _SCALED[type(gains)]
    return dataclasses.replace(
        gains, **{n: getattr(gains, n) * jnp.exp(s[i]) for i, n in enumerate(names)}
    )


# -- se3 against RotorPy ------------------------------------------------------------------------


def _rotorpy_quad(uav):
    """RotorPy's parameter dict for this airframe ('+' layout, our mass and inertia)."""
    arm = uav.arm
    return {
        "mass": uav.m_hat,
        "Ixx": uav.Ixx,
        "Iyy": uav.Iyy,
        "Izz": uav.Izz,
        "Ixy": 0.0,
        "Ixz": 0.0,
        "Iyz": 0.0,
        "c_Dx": 0.0,
        "c_Dy": 0.0,
        "c_Dz": 0.0,
        "num_rotors": 4,
        "rotor_pos": {
            "r1": np.array([arm, 0, 0]),
            "r2": np.array([0, arm, 0]),
            "r3": np.array([-arm, 0, 0]),
            "r4": np.array([0, -arm, 0]),
        },
        "rotor_directions": np.array([1, -1, 1, -1]),
        "rotor_speed_min": 0.0,
        "rotor_speed_max": uav.omega_max,
        "k_eta": uav.b,
        "k_m": uav.d,
        "k_d": 0.0,
        "k_z": 0.0,
        "k_flap": 0.0,
        "tau_m": 0.01,
    }


def test_se3_equals_rotorpy_se3control_on_random_states():
    """Thrust and moment of ``se3`` (position then attitude update on the true state) against
    ``rotorpy.controllers.quadrotor_control.SE3Control.update``, random states, references
    and per-axis gains, this vehicle's mass and inertia: equal to 1e-9."""
    pytest.importorskip("rotorpy")
    from rotorpy.controllers.quadrotor_control import SE3Control
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    ref_ctrl = SE3Control(_rotorpy_quad(P))
    se3 = CONTROLLERS["se3"]
    cfg = ControllerConfig()
    worst = 0.0
    for _ in range(20):
        g = SE3Gains(
            *(jnp.asarray(rng.uniform(0.5, 2.0, 3) * s) for s in (6.5, 4.0)),
            None,
            *(jnp.asarray(rng.uniform(0.5, 2.0, 3) * s) for s in (310.0, 57.0)),
        )
        ref_ctrl.kp_pos, ref_ctrl.kd_pos = np.asarray(g.kp_pos), np.asarray(g.kd_pos)
        ref_ctrl.kp_att, ref_ctrl.kd_att = np.asarray(g.kp_att), np.asarray(g.kd_att)
        x, v, w = rng.normal(0, 1, 3), rng.normal(0, 1, 3), rng.normal(0, 2, 3)
        ang = rng.uniform(-0.6, 0.6, 3) * np.array([1.0, 1.0, 3.0])
        R = np.asarray(dynamics.rotation_matrix(jnp.asarray(ang)))
        flat = {
            "x": rng.normal(0, 1, 3),
            "x_dot": rng.normal(0, 1, 3),
            "x_ddot": rng.normal(0, 2, 3),
            "yaw": 0.0,
            "yaw_dot": 0.0,
        }
        state = {"x": x, "v": v, "q": Rotation.from_matrix(R).as_quat(), "w": w}
        out = ref_ctrl.update(0.0, state, flat)

        ref = tuple(jnp.asarray(flat[k]) for k in ("x", "x_dot", "x_ddot"))
        c = se3.init(g, P, (), jnp.float64)
        c, sp = se3.position(g, P, cfg, c, PositionInput(jnp.asarray(x), jnp.asarray(v)), ref, 1e-3)
        ang_rate = dynamics.euler_rates(jnp.asarray(ang), jnp.asarray(w))
        _, wrench = se3.attitude(
            g, P, cfg, c, sp, AttitudeInput(jnp.asarray(ang), jnp.asarray(w), ang_rate), 1e-3
        )
        want = np.concatenate([[out["cmd_thrust"]], out["cmd_moment"]])
        np.testing.assert_allclose(np.asarray(wrench), want, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(
            np.asarray(se3.attitude_reference(sp)),
            Rotation.from_quat(out["cmd_q"]).as_euler("ZYX")[::-1],
            atol=1e-9,
        )
        worst = max(worst, float(np.max(np.abs(np.asarray(wrench) - want))))
    assert worst < 1e-9


# -- lqr's dlqr ---------------------------------------------------------------------------------


def _random_system(rng, n=5, m=2):
    A = rng.normal(0, 1, (n, n))
    A = 1.2 * A / np.max(np.abs(np.linalg.eigvals(A)))  # unstable, stabilisable
    B = rng.normal(0, 1, (n, m))
    Q = np.diag(rng.uniform(0.5, 2, n))
    R = np.diag(rng.uniform(0.5, 2, m))
    return A, B, Q, R


def test_dlqr_equals_python_control_and_its_derivative_central_differences():
    import control

    rng = np.random.default_rng(1)
    A, B, Q, R = _random_system(rng)
    K = np.asarray(lqr_mod.dlqr(*map(jnp.asarray, (A, B, Q, R))))
    np.testing.assert_allclose(K, control.dlqr(A, B, Q, R, method="scipy")[0], rtol=1e-12)
    # a scalar function of K along a random direction of every argument, both modes
    dirs = [rng.normal(0, 1, x.shape) for x in (A, B, Q, R)]
    dirs[2], dirs[3] = dirs[2] @ dirs[2].T, dirs[3] @ dirs[3].T  # symmetric
    W = rng.normal(0, 1, K.shape)

    def f(t):
        args = [jnp.asarray(x) + t * d for x, d in zip((A, B, Q, R), dirs, strict=True)]
        return jnp.sum(W * lqr_mod.dlqr(*args))

    h = 1e-6
    fd = (f(h) - f(-h)) / (2 * h)
    np.testing.assert_allclose(float(jax.jvp(f, (0.0,), (1.0,))[1]), float(fd), rtol=1e-6)
    np.testing.assert_allclose(float(jax.grad(f)(0.0)), float(fd), rtol=1e-6)
    # vmap over a batch of weights equals a loop
    Qs = jnp.stack([jnp.asarray(Q) * s for s in (0.5, 1.0, 2.0)])
    batch = jax.vmap(lambda q: lqr_mod.dlqr(jnp.asarray(A), jnp.asarray(B), q, jnp.asarray(R)))(Qs)
    for i, q in enumerate(Qs):
        np.testing.assert_allclose(
            batch[i], control.dlqr(A, B, np.asarray(q), R, method="scipy")[0], rtol=1e-10
        )


def test_lqr_closed_loop_eigenvalues_are_the_designs():
    """Ideal, hover at m̂, dt = 1 ms: the simulator's linearised loop (RK4, held rotor speeds)
    has the eigenvalues of the design model's ``A_d − B_d K`` (exact ZOH), and its decay rate
    is ``−ln ρ(A_d − B_d K) / dt``."""
    g = LQRGains()
    A, B = lqr_mod.design_model(P, 1e-3)
    K = lqr_mod.lqr_gain(g, P, 1e-3)
    design = np.sort_complex(np.linalg.eigvals(np.asarray(A - B @ K)))
    loop = lin.closed_loop(gains=g)
    z, res = lin.trim(loop, P.m_hat, g)
    assert float(res) < 1e-12
    ev = np.linalg.eigvals(np.asarray(lin.jacobian(loop, z, P.m_hat, g)))
    ev = np.sort_complex(ev[np.abs(ev) > 1e-6])  # the held speeds' zero modes dropped
    assert ev.shape == design.shape
    np.testing.assert_allclose(ev, design, atol=1e-8)
    rate = -np.log(np.max(np.abs(design))) / 1e-3
    np.testing.assert_allclose(float(lin.decay_rate(g, P.m_hat, loop)), rate, rtol=1e-6)


def test_se3_vertical_loop_eigenvalues_are_the_sampled_double_integrators():
    """Ideal, hover with mass m: the z loop is decoupled and linear, ``z̈ = (m̂/m)(−k_p e −
    k_d ė)`` sampled at dt with the thrust held; the two eigenvalues of its sampled
    system are eigenvalues of the simulator's linearised loop (1e-9)."""
    g, dt = SE3Gains(), 1e-3
    loop = lin.closed_loop(gains=g)
    for m in (P.m_hat, 2.0):
        z, res = lin.trim(loop, m, g)
        assert float(res) < 1e-10
        ev = np.linalg.eigvals(np.asarray(lin.jacobian(loop, z, m, g)))
        c = P.m_hat / m
        F = np.array([[1.0, dt], [0.0, 1.0]]) - np.outer(
            [dt**2 / 2, dt], c * np.array([float(g.kp_pos[2]), float(g.kd_pos[2])])
        )
        for lam in np.linalg.eigvals(F):
            assert np.min(np.abs(ev - lam)) < 1e-9, (m, lam)
        # the trim's position: the sag of a loop without integral, e_z = −g (m/m̂ − 1) / k_p
        ez = float(z[loop.names.index("state.z")]) - float(ag.Hover()(0.0)[0][2])
        np.testing.assert_allclose(ez, -P.g * (m / P.m_hat - 1) / float(g.kp_pos[2]), atol=1e-9)


# -- every controller of the family ------------------------------------------------------------


@pytest.mark.parametrize("name", ["se3+ki", "lqr", "px4", "indi"])  # se3 without ki: below
def test_hover_at_the_seed_and_the_trim_thrust_carries_weight_and_drag(name):
    g = FAMILY[name]
    prof = ag.MassProfile(np.array([0.0, 1.5]), np.array([P.m_hat, P.m_hat]))
    cfg = ag.SimConfig(T=1.5, save_every=50)
    ideal = ag.simulate(P, g, prof, ag.Hover(), config=cfg)
    assert float(np.max(np.abs(ideal.state[:, :3] - ideal.ref))) < 1e-12
    field = ag.simulate(P, g, prof, ag.Hover(), config=cfg, conditions=ag.load_conditions("field"))
    assert not bool(field.metrics.diverged)
    assert float(np.max(np.abs(field.state[:, :3] - field.ref))) < 0.2
    for cond in (ag.IDEAL, ag.load_conditions("field")):
        loop = lin.closed_loop(gains=g, conditions=cond)
        # 2.2 kg: within PX4's hover-thrust estimate's range (m̂ g / T_max + 0.2: 2.32 kg);
        # px4 also at 2.8 kg, beyond it: the estimate at its bound, the integral the rest
        for m in (P.m_hat, 2.2) + ((2.8,) if name == "px4" else ()):
            z, res = lin.trim(loop, m, g)
            assert float(res) < 1e-9
            # the weight and the drag of the mean wind on the vehicle at rest
            drag = np.asarray(dynamics.drag_force(P, -jnp.asarray(cond.wind.mean)))
            thrust = np.hypot(m * P.g, np.hypot(drag[0], drag[1]))
            u = np.asarray(lin.trim_wrench(loop, z, m, g, P))
            np.testing.assert_allclose(u, [thrust, 0, 0, 0], atol=1e-8 * m * P.g)
            J = np.asarray(lin.jacobian(loop, z, m, g))
            assert np.max(np.abs(np.linalg.eigvals(J))) < 1.0  # the hover is stable


@pytest.mark.parametrize("name", ["se3+ki", "lqr", "px4", "indi"])
def test_gradient_of_a_rollout_against_central_differences(name):
    cfg = ag.SimConfig(T=0.2, save_every=20)
    prof = ag.MassProfile(np.array([0.0, 0.05, 0.2]), np.array([P.m_hat, P.m_hat, 1.3]))

    def loss(s):
        sol = ag.simulate(P, _with_scale(FAMILY[name], s), prof, ag.Helix(), config=cfg)
        return sol.metrics.mean_squared_error * 1e6

    s = jnp.zeros(3)
    grad = jax.grad(loss)(s)
    h = 1e-5
    fd = jnp.array([(loss(s + h * e) - loss(s - h * e)) / (2 * h) for e in jnp.eye(3)])
    assert float(jnp.min(jnp.abs(grad))) > 0.0
    np.testing.assert_allclose(grad, fd, rtol=1e-5)


@pytest.mark.parametrize("name", ["se3+ki", "lqr", "px4", "indi"])
def test_jit_equals_eager_and_vmap_equals_a_loop(name):
    from agriuav_jax.sim.rollout import _rollout, initial_state

    g = FAMILY[name]
    cfg = ag.SimConfig(T=0.1, save_every=10)
    profs = [
        ag.MassProfile(np.array([0.0, 0.05, 0.05, 0.1]), np.array([P.m_hat, P.m_hat, m, m]))
        for m in (1.5, 2.8)
    ]
    gs = [_with_scale(g, jnp.full(3, s)) for s in (-0.2, 0.3)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *gs)
    batch = ag.simulate_batch(P, stacked, ag.stack_profiles(profs), ag.Helix(), config=cfg)
    ones = [ag.simulate(P, gs[i], prof, ag.Helix(), config=cfg) for i, prof in enumerate(profs)]
    for i, one in enumerate(ones):
        np.testing.assert_allclose(batch.state[i], one.state, rtol=0, atol=1e-12)
    # eager over the first 10 steps: the jitted rollout's first two samples (t = 0, 0.01 s)
    x0 = initial_state(ag.Helix(), jnp.float64)
    short = dataclasses.replace(cfg, T=0.01)
    with jax.disable_jit():
        eager = _rollout(P, gs[0], profs[0].times, profs[0].masses, ag.Helix(), x0, short)
    # lqr's gain: expm and dlqr, compiled or not, agree to rounding (1e-15), which the
    # steps carry to ~1e-12 relative in the body rates
    np.testing.assert_allclose(eager.state, ones[0].state[:2], rtol=1e-10, atol=1e-12)


# -- gains files ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", FAMILY)
def test_gains_file_round_trip(tmp_path, name):
    g = FAMILY[name]
    path = tmp_path / "g.json"
    save_gains(path, g)
    back = load_gains(path)
    assert controller_of(back) is controller_of(g)
    assert jax.tree.structure(back) == jax.tree.structure(g)
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(g), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.parametrize(
    "name, edit, message",
    [
        ("se3", lambda d: d.update(kp_pos=[1.0, 2.0]), "field 'kp_pos' must have shape"),
        ("se3", lambda d: d.update(kd_att=[1.0, -2.0, 3.0]), "field 'kd_att' must be >= 0"),
        ("se3", lambda d: d.pop("kp_att"), "missing field 'kp_att'"),
        ("se3", lambda d: d.update(k_R=1), "field 'k_R' is not a parameter"),
        ("lqr", lambda d: d.update(r=[1.0, 1.0, 0.0, 1.0]), "field 'r' must be > 0"),
        ("lqr", lambda d: d.update(q_int=[1.0, 1.0]), "field 'q_int' must have shape"),
        ("lqr", lambda d: d.update(K=[[0.0]]), "field 'K' is not a parameter"),
        ("px4", lambda d: d.update(MPC_XY_P=2.5), "MPC_XY_P = 2.5 is outside PX4's range"),
        ("indi", lambda d: d.update(effectiveness=[1.0, 0.0, 1.0]), "'effectiveness' must be > 0"),
        ("indi", lambda d: d.update(cutoff=-5.0), "field 'cutoff' must be in"),
        ("indi", lambda d: d.update(notch_outer=-1.0), "field 'notch_outer' must be in"),
        ("indi", lambda d: d.update(notch_bandwidth=0.0), "field 'notch_bandwidth' must be in"),
        ("px4", lambda d: d.update(MC_ROLL_P="x"), "MC_ROLL_P must be a number"),
        ("px4", lambda d: d.update(MPC_XY_KP=1.0), "field 'MPC_XY_KP' is not a parameter"),
    ],
)
def test_bad_gains_files_exit_2_naming_the_field(tmp_path, capsys, name, edit, message):
    d = {"controller": name, **CONTROLLERS[name].to_dict(FAMILY[name])}
    edit(d)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match=message):
        load_gains(path)
    out = tmp_path / "out"
    args = ["simulate", "--scenario", "constant", "--T", "0.01", "--gains", str(path)]
    assert main(args + ["--out", str(out)]) == 2
    assert message.split("'")[0] in capsys.readouterr().err
    assert not out.exists()


def test_cli_runs_each_controller_from_its_seed(tmp_path):
    for name in ("se3", "lqr", "px4", "indi"):
        out = tmp_path / name
        args = ["simulate", "--scenario", "large-step", "--T", "0.2", "--controller", name]
        assert main(args + ["--out", str(out)]) == 0
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["diverged"] is False


def test_log_parametrization_scales_every_parameter_of_any_controller(lmi_gains):
    from agriuav_jax.tuning import GainParametrization

    p = GainParametrization.for_seed(SE3_I, "log", log_bound=1.0)
    assert p.size == 15 and p.names()[:3] == ["log_kp_pos_x", "log_kp_pos_y", "log_kp_pos_z"]
    assert GainParametrization.for_seed(SE3Gains(), "log").size == 12  # no ki_pos: no θ
    theta = jnp.arange(15.0) / 20.0
    g = p.gains(SE3_I, theta)
    np.testing.assert_allclose(g.ki_pos, SE3_I.ki_pos * np.exp(theta[6:9]), rtol=1e-15)
    np.testing.assert_allclose(g.kd_att, SE3_I.kd_att * np.exp(np.minimum(theta[12:], 1.0)))
    q = GainParametrization.for_seed(LQRGains(), "log")
    assert q.size == 19 and q.names()[-1] == "log_r_3"
    with pytest.raises(ValueError, match="use params.mode = 'log'"):
        GainParametrization.for_seed(LQRGains(), "pid9")
    with pytest.raises(ValueError, match="tune_ts_scale"):
        GainParametrization.for_seed(LQRGains(), "log", True)
    # the paper's gains under "log": K_pid's zeros stay zero
    k = GainParametrization.for_seed(lmi_gains[0], "log").gains(lmi_gains[0], jnp.full(243, 0.1))
    np.testing.assert_array_equal(np.asarray(k.K_pid) == 0, np.asarray(lmi_gains[0].K_pid) == 0)
    # px4 with tune_estimator: its estimator's declared field (HTE_HT_NOISE) last, the
    # estimator's other fields and the gains' untouched by its θ
    h = GainParametrization.for_seed(Px4Gains(), "log", log_bound=1.0, tune_estimator=True)
    n = GainParametrization.for_seed(Px4Gains(), "log", log_bound=1.0).size
    assert h.size == n + 1 and h.names()[-1] == "log_estimator_ht_noise_0"
    g = h.gains(Px4Gains(), jnp.zeros(h.size).at[-1].set(0.4))
    assert float(g.estimator.ht_noise) == pytest.approx(0.0036 * np.exp(0.4), rel=1e-15)
    assert float(g.estimator.thr_range) == 0.2 and g.MPC_XY_VEL_P_ACC == Px4Gains().MPC_XY_VEL_P_ACC
    with pytest.raises(ValueError, match="declares no tunable parameters"):
        GainParametrization.for_seed(SE3Gains(), "log", tune_estimator=True)


# -- px4: PX4's laws where we wrote them smoothly, and the parameter file -----------------------


def _px4_attitude_reference(q, qd, p_gain, yaw_w):
    """PX4's AttitudeControl::update (v1.15) in NumPy, as written there (acos/asin of the
    yaw quaternion), without the rate limit: the reference for our atan2 form."""

    def mul(a, b):
        return np.asarray(px4_mod._qmul(jnp.asarray(a), jnp.asarray(b)))

    def conj(a):
        return a * np.array([1, -1, -1, -1])

    def zaxis(a):
        return np.asarray(px4_mod._qz(jnp.asarray(a)))

    def canon(a):
        return -a if a[0] < 0 else a

    ez, ezd = zaxis(q), zaxis(qd)
    cr, dot = np.cross(ez, ezd), ez @ ezd
    red = np.concatenate([[dot], cr])
    red[0] += np.linalg.norm(red)
    red = mul(red / np.linalg.norm(red), q)
    mix = canon(mul(conj(red), qd))
    w, z = np.clip(mix[0], -1, 1), np.clip(mix[3], -1, 1)
    qd2 = mul(red, np.array([np.cos(yaw_w * np.arccos(w)), 0, 0, np.sin(yaw_w * np.arcsin(z))]))
    eq = 2 * canon(mul(conj(q), qd2))[1:]
    return eq * np.array([p_gain[0], p_gain[1], p_gain[2] / yaw_w])


def test_px4_attitude_law_equals_px4s_own_form_on_random_attitudes():
    """Our yaw-weighted quaternion P law (the yaw angle by atan2, smooth at zero yaw error)
    against PX4's acos/asin form on random attitudes and setpoints: equal to 1e-12."""
    from agriuav_jax.flight.base import AttitudeInput

    rng = np.random.default_rng(3)
    g = dataclasses.replace(
        Px4Gains(), MC_ROLLRATE_MAX=1800.0, MC_PITCHRATE_MAX=1800.0, MC_YAWRATE_MAX=1800.0
    )
    fsw = CONTROLLERS["px4"]
    for _ in range(20):
        ang = rng.uniform(-0.5, 0.5, 3) * np.array([1, 1, 4])
        ang_d = rng.uniform(-0.5, 0.5, 3) * np.array([1, 1, 4])
        q, qd = (np.asarray(dynamics.quat_from_euler(jnp.asarray(a))) for a in (ang, ang_d))
        want = _px4_attitude_reference(q, qd, (6.5, 6.5, 2.8), 0.4)
        # the rate loop's P alone: the torque is P (rate_sp − 0) at zero rates, unscaled
        sp = px4_mod.Px4Setpoint(jnp.asarray(0.5), jnp.asarray(qd), jnp.asarray(ang_d))
        st = fsw.init(g, P, (), jnp.float64)
        inp = AttitudeInput(jnp.asarray(ang), jnp.zeros(3), jnp.zeros(3))
        _, wrench = fsw.attitude(g, P, ControllerConfig(), st, sp, inp, 1e-3)
        t_r = P.b * P.omega_max**2
        scale = np.array([np.sqrt(2) * P.arm * t_r] * 2 + [4 * P.d / P.b * t_r])
        kp = np.array([g.MC_ROLLRATE_P, g.MC_PITCHRATE_P, g.MC_YAWRATE_P])
        np.testing.assert_allclose(
            np.asarray(wrench[1:]) / scale / kp, want, rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(float(wrench[0]), 0.5 * 4 * t_r, rtol=1e-15)


def test_px4_params_file_round_trip_and_bad_files(tmp_path, capsys):
    from agriuav_jax.gains.autopilot import read_px4_params, write_px4_params

    g = dataclasses.replace(
        Px4Gains(),
        MPC_XY_P=jnp.asarray(0.7123456789012345),
        MC_ROLL_P=jnp.asarray(7.25),
        MPC_TILTMAX_AIR=35.0,
    )
    path = tmp_path / "a.params"
    write_px4_params(path, g)
    back = read_px4_params(path)
    assert px4_mod.resolved(back, P) == px4_mod.resolved(g, P)  # every number, exactly
    assert back.estimator.acc_gate == g.estimator.acc_gate and back.MPC_USE_HTE == 1
    write_px4_params(tmp_path / "b.params", back)
    assert (tmp_path / "b.params").read_text() == path.read_text()
    # the CLI: export from JSON, read back through --gains, refuse what PX4 would not load
    js = tmp_path / "g.json"
    save_gains(js, g)
    out = tmp_path / "c.params"
    assert main(["export-params", "--gains", str(js), "--out", str(out)]) == 0
    assert out.read_text() == path.read_text()
    assert controller_of(load_gains(out)).name == "px4"
    text = path.read_text()
    bad = {
        "MPC_XY_P\t0.7123456789012345": ("MPC_XY_P\t7.0", "MPC_XY_P = 7.0 is outside"),
        "MC_ROLL_P\t7.25\t9": ("MC_ROLL_P\t7.25\t6", "MC_ROLL_P has type 6"),
        "1\t1\tMPC_Z_P": ("1\t1\tMPC_Z_KP", "MPC_Z_KP is not a parameter"),
        "MPC_Z_P\t1.0\t9": ("MPC_Z_P\tabc\t9", "MPC_Z_P = 'abc' is not a number"),
        "MPC_USE_HTE\t1\t6": ("MPC_USE_HTE\t1\t9", "MPC_USE_HTE has type 9"),
        "HTE_THR_RANGE\t0.2\t9": ("HTE_THR_RANGE\t0.5\t9", "HTE_THR_RANGE = 0.5 is outside"),
    }
    for old, (new, message) in bad.items():
        assert old in text, old
        f = tmp_path / "bad.params"
        f.write_text(text.replace(old, new))
        with pytest.raises(ValueError, match=message):
            read_px4_params(f)
        dest = tmp_path / "bad_out.params"
        assert main(["export-params", "--gains", str(f), "--out", str(dest)]) == 2
        assert message.split(" ")[0] in capsys.readouterr().err
        assert not dest.exists()
    assert main(["export-params", "--gains", str(js), "--out", str(tmp_path / "x.txt")]) == 2
    se3 = tmp_path / "se3.json"
    save_gains(se3, SE3Gains())
    assert main(["export-params", "--gains", str(se3), "--out", str(tmp_path / "y.params")]) == 2
    assert "holds controller 'se3'" in capsys.readouterr().err


def test_every_controller_takes_a_mass_estimator_and_px4_its_hover_thrust_estimate():
    """se3 and lqr with our estimator, px4 with PX4's hover-thrust estimator (its default,
    MPC_USE_HTE = 1) against the same without: the paper's large step (1.121 -> 2.5 kg,
    ideal, hover) sinks each less with the estimate (se3 and lqr by half or more, px4, whose
    update is bumpless, by a fifth or more), which ends at the true mass; the gains files
    keep the estimator."""
    from agriuav_jax.flight import MassEstimatorParams

    cfg = ag.SimConfig(T=9.0, save_every=50)
    prof = ag.MassProfile(np.array([0.0, 3.0, 3.0, 9.0]), np.array([P.m_hat, P.m_hat, 2.5, 2.5]))
    pairs = {
        "se3": (SE3_I, dataclasses.replace(SE3_I, estimator=MassEstimatorParams())),
        "lqr": (LQRGains(), LQRGains(estimator=MassEstimatorParams())),
        "px4": (dataclasses.replace(Px4Gains(), MPC_USE_HTE=0), Px4Gains()),
    }
    for name, (fixed, adaptive) in pairs.items():
        sink = {}
        for label, g in (("fixed", fixed), ("adaptive", adaptive)):
            sol = ag.simulate(P, g, prof, ag.Hover(), config=cfg)
            sink[label] = float(np.max(np.abs(sol.state[:, 2] - sol.ref[:, 2])))
        # PX4's hover-thrust update is bumpless (the vertical integral absorbs each change of
        # the estimate, PositionControl::updateHoverThrust), so its estimate feeds no weight
        # forward: it only raises the thrust each m/s² of acceleration setpoint asks for
        # (1.29 m against 1.95 m); our estimator feeds the weight forward (half or less)
        gain = 0.5 if name != "px4" else 0.8
        assert sink["adaptive"] < gain * sink["fixed"], (name, sink)
        bound = 0.05 if name != "px4" else 0.01  # PX4's estimate: within HTE_THR_RANGE
        m_end = float(sol.mass_estimate[-1])
        assert abs(m_end / 2.5 - 1) < bound or name == "px4", (name, m_end)
        assert controller_of(load_gains(_saved(adaptive))).name == controller_of(adaptive).name
    # PX4's estimate is bounded to MPC_THR_HOVER ± HTE_THR_RANGE: 2.5 kg is beyond it here
    cap = (px4_mod.hover_thrust(Px4Gains(), P) + 0.2) * 4 * P.b * P.omega_max**2 / P.g
    np.testing.assert_allclose(m_end, min(2.5, cap), rtol=0.02)


def _saved(g):
    import tempfile
    from pathlib import Path

    path = Path(tempfile.mkdtemp()) / "g.json"
    save_gains(path, g)
    back = load_gains(path)
    assert jax.tree.structure(back) == jax.tree.structure(g)
    return path


def test_butterworth_is_unit_at_dc_and_half_power_at_its_cutoff():
    """The flight filters' second-order Butterworth (PX4's LowPassFilter2p): the frequency
    response of the coefficients is 1 at DC and 1/√2 at the cut-off (pre-warped bilinear
    transform), and a settled state passes a constant through unchanged."""
    from agriuav_jax.flight import filters

    for fc, dt in ((30.0, 1e-3), (5.0, 0.02), (20.0, 2e-3)):
        b0, b1, b2, a1, a2 = filters.butterworth2(fc, dt)
        for f, want in ((0.0, 1.0), (fc, 1 / np.sqrt(2))):
            z = np.exp(-1j * 2 * np.pi * f * dt)
            h = (b0 + b1 * z + b2 * z**2) / (1 + a1 * z + a2 * z**2)
            np.testing.assert_allclose(abs(h), want, rtol=1e-12)
        st = filters.biquad_init(jnp.asarray(2.5))
        y, st2 = filters.biquad((b0, b1, b2, a1, a2), st, jnp.asarray(2.5))
        np.testing.assert_allclose(float(y), 2.5, rtol=1e-14)
    assert filters.butterworth2(600.0, 1e-3) is None  # above Nyquist: no filter


def test_the_notch_is_scipys_iirnotch_and_removes_its_frequency():
    """The flight filters' notch (the form of PX4's NotchFilter) has scipy's ``iirnotch``
    coefficients for Q = f₀ / B: zero gain at f₀, unity at DC and Nyquist; a sine at f₀
    through it dies out while a constant passes."""
    from scipy import signal

    from agriuav_jax.flight import filters

    for f0, bw, dt in ((1.55, 0.8, 0.02), (40.0, 10.0, 1e-3)):
        b0, b1, b2, a1, a2 = filters.notch2(f0, bw, dt)
        b, a = signal.iirnotch(f0, f0 / bw, fs=1.0 / dt)
        np.testing.assert_allclose([b0, b1, b2], b, rtol=1e-12)
        np.testing.assert_allclose([1.0, a1, a2], a, rtol=1e-12)
        for f, want in ((0.0, 1.0), (0.5 / dt, 1.0), (f0, 0.0)):
            z = np.exp(-1j * 2 * np.pi * f * dt)
            h = (b0 + b1 * z + b2 * z**2) / (1 + a1 * z + a2 * z**2)
            np.testing.assert_allclose(abs(h), want, atol=1e-12)
        n = int(round(40.0 / (bw * dt)))  # 40 time constants of the notch's poles
        t = np.arange(n) * dt
        xs = jnp.asarray(np.stack([np.sin(2 * np.pi * f0 * t), np.full(n, 3.0)], axis=1))

        def step(st, x, coef=(b0, b1, b2, a1, a2)):
            y, st = filters.biquad(coef, st, x)
            return st, y

        ys = jax.lax.scan(step, filters.biquad_init(jnp.zeros(2)), xs)[1]
        tail = np.asarray(ys)[-n // 10 :]
        assert np.max(np.abs(tail[:, 0])) < 1e-3 and np.allclose(tail[:, 1], 3.0, rtol=1e-9)
    assert filters.notch2(0.0, 1.0, 0.02) is None  # no notch
    with pytest.raises(ValueError, match="Nyquist"):
        filters.notch2(30.0, 1.0, 0.02)


def test_an_indi_notch_is_off_by_default_and_round_trips_when_on(tmp_path):
    """indi's notches default to none (its files and rollouts as before: no state, no key);
    one set is written and read back, and the rollout with it is another."""
    g = IndiGains()
    assert "notch_outer" not in CONTROLLERS["indi"].to_dict(g)
    assert CONTROLLERS["indi"].init(g, P, (), jnp.float64).outer_notch is None
    notched = dataclasses.replace(g, notch_outer=1.5, notch_inner=2.0, notch_bandwidth=0.7)
    path = tmp_path / "g.json"
    save_gains(path, notched)
    back = load_gains(path)
    assert jax.tree.structure(back) == jax.tree.structure(notched)  # the statics included
    for x, y in zip(jax.tree.leaves(back), jax.tree.leaves(notched), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    cfg = ag.SimConfig(T=2.0, save_every=100)
    prof = ag.MassProfile(np.array([0.0, 1.0, 1.0, 2.0]), np.array([P.m_hat, P.m_hat, 2.0, 2.0]))
    z = [
        np.asarray(ag.simulate(P, x, prof, ag.Hover(), config=cfg).state[:, 2])
        for x in (g, notched)
    ]
    assert np.all(np.isfinite(z[1])) and not np.array_equal(z[0], z[1])


def test_indi_rejects_the_large_step_without_a_mass_estimate_or_integrator():
    """Ideal, hover: the paper's large step (1.121 -> 2.5 kg) with INDI at its seed sinks
    a fraction of what the paper's loop sinks, and returns to the reference (the measured
    acceleration's increment carries the new weight)."""
    cfg = ag.SimConfig(T=14.0, save_every=50)
    prof = ag.MassProfile(np.array([0.0, 4.0, 4.0, 14.0]), np.array([P.m_hat, P.m_hat, 2.5, 2.5]))
    sol = ag.simulate(P, IndiGains(), prof, ag.Hover(), config=cfg)
    ez = np.asarray(sol.state[:, 2] - sol.ref[:, 2])
    assert np.max(np.abs(ez)) < 0.3 and abs(ez[-1]) < 1e-3, (np.max(np.abs(ez)), ez[-1])
    # the thrust the vehicle ends with is the new weight
    u = dynamics.rotor_wrench(P, jnp.asarray(sol.rotor_speeds[-1]))[0]
    np.testing.assert_allclose(float(u), 2.5 * P.g, rtol=1e-4)


def test_campaign_digest_tells_apart_gains_that_differ_only_in_a_static_setting():
    from agriuav_jax.ensemble.campaign import gains_digest

    a, b = Px4Gains(), dataclasses.replace(Px4Gains(), MPC_TILTMAX_AIR=30.0)
    assert gains_digest(a) != gains_digest(b)
    assert gains_digest(a) == gains_digest(Px4Gains())
    assert gains_digest(SE3Gains()) != gains_digest(SE3_I)
    paper = ag.Gains(jnp.ones((3, 9)), jnp.ones((8, 3, 9)))  # a named allocation is flown too
    assert gains_digest(paper) != gains_digest(dataclasses.replace(paper, allocation="px4"))
