"""Control allocation (flight/allocation.py): PX4's sequential-desaturation test cases
(``ControlAllocationSequentialDesaturationTest.cpp``, PX4-Autopilot, the quad-X fixture and
its ``PreviousMixingTests`` tables for ``MC_AIRMODE`` 0, 1 and 2 in
``tests/data/px4_sequential_desaturation.csv``, PX4's tolerance 1e-4), and the properties
the flight stacks rely on, on this airframe: the request when it fits, roll and pitch kept
before yaw when it does not, continuity in the request and gradients against central
differences away from the switching points, and ``clip`` bitwise the paper's mixer; ``wls``
(the INDI's weighted least squares, Paparazzi's ``wls_alloc``) against SciPy's bounded
least squares, the optimum of the same problem.

PX4's control axes are NED/FRD (thrust ``z`` negative up; pitch and yaw about FRD's y and
z); ours ``(U1, τx, τy, τz)`` are up/FLU: the same request is ``(−T_z, roll, −pitch,
−yaw)``, and the mix's columns change sign with their axes, so every rotor setpoint is the
same number in both frames.

Not ported: ``AllZeroCase``, ``SetGetActuatorSetpoint`` (the allocator object's getters
and setters: ours is a pure function), and the ``ThrustReductionDisabled`` cases of some
PX4 versions (``set_disable_thrust_reduction``, not in v1.15).
"""

from __future__ import annotations

import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agriuav_jax import UAVParams
from agriuav_jax.flight.allocation import (
    WLS_GAMMA,
    WLS_ITERATIONS,
    WLS_PRIORITIES,
    Allocation,
    make_allocator,
    sequential_desaturation,
    wls_active_set,
    wls_effectiveness,
)
from agriuav_jax.model.dynamics import allocate as paper_allocate
from agriuav_jax.model.dynamics import mixer_inverse, rotor_wrench

P = UAVParams()
_TABLE = pathlib.Path(__file__).parent / "data" / "px4_sequential_desaturation.csv"

#: PX4's axes (roll, pitch, yaw, thrust_z) to ours (thrust, roll, pitch, yaw): index, sign.
_AXES = ((3, -1.0), (0, 1.0), (1, -1.0), (2, -1.0))


def _px4_quad_x_mix():
    """The fixture's mix: PX4's effectiveness of the quad X (rotor i at ``p_i``, thrust
    axis −z, thrust coefficient 1, moment ratio ``k_i``: torque ``p × a − k a``), its
    pseudo-inverse, the thrust columns normalised by the mean thrust per rotor and entries
    below 1e-3 zeroed (``ControlAllocationPseudoInverse``, roll/pitch/yaw unnormalised as in
    the test); columns in our axes and signs."""
    pos = np.array([[1.0, 1.0, 0.0], [-1.0, 1.0, 0.0], [-1.0, -1.0, 0.0], [1.0, -1.0, 0.0]])
    km = np.array([1.0, -1.0, 1.0, -1.0])
    a = np.array([0.0, 0.0, -1.0])
    eff = np.zeros((6, 4))
    for i in range(4):
        eff[:3, i] = np.cross(pos[i], a) - km[i] * a
        eff[3:, i] = a
    mix = np.linalg.pinv(eff)  # (4 rotors, 6 axes: roll, pitch, yaw, thrust x, y, z)
    scale = np.mean(np.linalg.norm(mix[:, 3:], axis=1))
    mix[:, 3:] /= scale
    mix[np.abs(mix) < 1e-3] = 0.0
    mix = mix[:, [0, 1, 2, 5]]  # the axes of a quadrotor: roll, pitch, yaw, thrust z
    return np.stack([s * mix[:, j] for j, s in _AXES], axis=1)


def _ours(roll, pitch, yaw, thrust_z):
    px4 = (roll, pitch, yaw, thrust_z)
    return np.array([s * px4[j] for j, s in _AXES])


def _table():
    data = np.loadtxt(_TABLE, delimiter=",", skiprows=3)
    return data[:, 0].astype(int), data[:, 1:5], data[:, 5:]


@pytest.mark.parametrize("airmode", [0, 1, 2])
def test_px4s_mixing_tables(airmode):
    """PX4's 65 requests per airmode, each rotor within PX4's 1e-4 (``EXPECT_EQ`` of
    matrix vectors)."""
    mode, requests, want = _table()
    mix = jnp.asarray(_px4_quad_x_mix())
    control = jnp.asarray(np.stack([_ours(*r) for r in requests[mode == airmode]], axis=1))
    got = np.asarray(sequential_desaturation(mix, control, airmode)).T
    np.testing.assert_allclose(got, want[mode == airmode], atol=1e-4)


def _alloc(airmode, roll, pitch, yaw, thrust_z):
    mix = jnp.asarray(_px4_quad_x_mix())
    return np.asarray(
        sequential_desaturation(mix, jnp.asarray(_ours(roll, pitch, yaw, thrust_z)), airmode)
    )


def test_px4s_quad_x_cases():
    """PX4's named cases of the quad-X fixture."""
    close = np.testing.assert_allclose
    close(_alloc(0, 0, 0, 0, 0), 0.0, atol=1e-7)  # Zero
    for t in np.arange(0.0, 1.0 + 1e-7, 0.1):  # CollectiveThrust
        close(_alloc(0, 0, 0, 0, -t), [t] * 4, atol=1e-7)
    # RollPitchYaw at half thrust, and at full thrust (yaw kept to 30 %)
    close(_alloc(0, 1, 0, 0, -0.5), [0.25, 0.25, 0.75, 0.75], atol=1e-7)
    close(_alloc(0, -1, 0, 0, -0.5), [0.75, 0.75, 0.25, 0.25], atol=1e-7)
    close(_alloc(0, 0, 1, 0, -0.5), [0.75, 0.25, 0.25, 0.75], atol=1e-7)
    close(_alloc(0, 0, -1, 0, -0.5), [0.25, 0.75, 0.75, 0.25], atol=1e-7)
    close(_alloc(0, 0, 0, 1, -0.5), [0.75, 0.25, 0.75, 0.25], atol=1e-7)
    close(_alloc(0, 0, 0, -1, -0.5), [0.25, 0.75, 0.25, 0.75], atol=1e-7)
    close(_alloc(0, 1, 0, 0, -1), [0.5, 0.5, 1.0, 1.0], atol=1e-7)
    close(_alloc(0, 0, -1, 0, -1), [0.5, 1.0, 1.0, 0.5], atol=1e-7)
    close(_alloc(0, 0, 0, 1, -1), [1.0, 0.7, 1.0, 0.7], atol=1e-7)
    close(_alloc(0, 0, 0, -1, -1), [0.7, 1.0, 0.7, 1.0], atol=1e-7)
    # zero thrust: nothing without airmode; roll and pitch with airmode 1; all with 2
    for r, p, y in ((1, 0, 0), (0, -1, 0), (0, 0, 1)):
        close(_alloc(0, r, p, y, 0.0), 0.0, atol=1e-7)
    close(_alloc(1, 1, 0, 0, 0.0), [0, 0, 0.5, 0.5], atol=1e-7)
    close(_alloc(1, 0, 1, 0, 0.0), [0.5, 0, 0, 0.5], atol=1e-7)
    close(_alloc(1, 0, 0, 1, 0.0), 0.0, atol=1e-7)
    close(_alloc(2, 0, 0, 1, 0.0), [0.5, 0, 0.5, 0], atol=1e-7)
    close(_alloc(2, 0, 0, -1, 0.0), [0, 0.5, 0, 0.5], atol=1e-7)
    # airmode disabled: yaw alone at zero thrust gives nothing; thrust and yaw
    close(_alloc(0, 0, 0, 1, 0.0), 0.0, atol=1e-7)
    close(_alloc(0, 0, 0, 0.02, -0.75), [0.755, 0.745, 0.755, 0.745], atol=1e-7)
    close(_alloc(0, 0, 0, 1.0, -0.75), [1.0, 0.5, 1.0, 0.5], atol=1e-7)
    close(_alloc(0, 0, 0.1, 0, -0.75), [0.775, 0.725, 0.725, 0.775], atol=1e-7)
    close(_alloc(0, 0, 0, 1.0, -3.2), [1.0, 0.7, 1.0, 0.7], atol=1e-7)  # reduced thrust, yaw
    close(_alloc(0, 0, 2.0, 0, -3.0), [1.0, 0.0, 0.0, 1.0], atol=1e-7)  # reduced thrust, pitch


# -- on this airframe ----------------------------------------------------------------------------

_T_R = P.b * P.omega_max**2  # one rotor's full thrust [N]


def _px4(airmode=0):
    return make_allocator(Allocation("px4", airmode), P)


def test_a_request_that_fits_is_delivered_exactly():
    rng = np.random.default_rng(0)
    mix_inv = mixer_inverse(P)
    # thrust 30-70 % of full, torques small enough for every rotor to stay in range
    w = np.stack(
        [
            rng.uniform(0.3, 0.7, 64) * 4 * _T_R,
            rng.uniform(-0.2, 0.2, 64),
            rng.uniform(-0.2, 0.2, 64),
            rng.uniform(-0.02, 0.02, 64),
        ]
    )
    for airmode in (0, 1, 2):
        speeds, saturated = _px4(airmode)(jnp.asarray(w), mix_inv)
        assert not np.any(np.asarray(saturated))
        np.testing.assert_allclose(np.asarray(rotor_wrench(P, speeds)), w, rtol=1e-10, atol=1e-10)


def test_roll_and_pitch_are_kept_before_yaw():
    """A yaw request beyond what the rotors have left, with a roll and pitch that fit, at
    40 % thrust (where the rotors' floor limits the yaw, not PX4's 15 % headroom above full
    thrust, whose thrust reduction afterwards can clip a rotor): ``px4`` delivers the
    thrust, roll and pitch and as much yaw as is left; ``clip`` loses roll and pitch too."""
    mix_inv = mixer_inverse(P)
    w = jnp.array([0.4 * 4 * _T_R, 0.8, -0.6, 1.0])  # yaw 1 N m: 0.68 of each rotor's range
    speeds, saturated = _px4(0)(w, mix_inv)
    got = np.asarray(rotor_wrench(P, speeds))
    assert bool(saturated)
    np.testing.assert_allclose(got[:3], np.asarray(w[:3]), rtol=1e-9)
    assert 0.0 < got[3] < float(w[3])
    clipped = np.asarray(rotor_wrench(P, paper_allocate(P, w, mix_inv)[0]))
    assert np.max(np.abs(clipped[:3] - np.asarray(w[:3]))) > 1e-3


@pytest.mark.parametrize("kind", ["px4", "wls"])
def test_the_allocation_is_continuous_and_its_gradient_matches_central_differences(kind):
    mix_inv = mixer_inverse(P)
    alloc = make_allocator(Allocation(kind), P)

    def thrusts(w):
        return alloc(w, mix_inv)[0] ** 2

    # continuity across the saturation boundary: a fine sweep of yaw has no jump
    base = jnp.array([0.8 * 4 * _T_R, 0.3, 0.0, 0.0])
    yaws = jnp.linspace(0.0, 1.5, 101)
    u = np.asarray(jax.vmap(lambda y: thrusts(base.at[3].set(y)))(yaws))
    assert np.max(np.abs(np.diff(u, axis=0))) < 0.05 * P.omega_max**2
    # the gradient in the request, saturated (yaw given up) and not
    for w in (
        jnp.array([0.8 * 4 * _T_R, 0.3, -0.2, 0.9]),
        jnp.array([0.5 * 4 * _T_R, 0.1, 0.1, 0.01]),
    ):
        jac = np.asarray(jax.jacobian(thrusts)(w))
        h = 1e-6 * np.maximum(np.abs(np.asarray(w)), 1.0)
        fd = np.stack(
            [
                (np.asarray(thrusts(w.at[j].add(h[j]))) - np.asarray(thrusts(w.at[j].add(-h[j]))))
                / (2 * h[j])
                for j in range(4)
            ],
            axis=1,
        )
        assert np.all(np.isfinite(jac))
        np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-6 * np.max(np.abs(fd)))


def test_clip_is_the_papers_mixer_bit_for_bit():
    mix_inv = mixer_inverse(P)
    rng = np.random.default_rng(1)
    w = jnp.asarray(rng.normal(size=(4, 32)) * np.array([[30.0], [2.0], [2.0], [1.0]]))
    a = make_allocator(Allocation(), P)(w, mix_inv)
    b = paper_allocate(P, w, mix_inv)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_a_bad_allocation_is_refused_naming_the_field():
    with pytest.raises(ValueError, match="allocation.kind"):
        Allocation("ganged")
    with pytest.raises(ValueError, match="MC_AIRMODE"):
        Allocation("px4", 3)


def test_the_metrics_count_how_often_and_how_long_the_allocation_saturated(lmi_gains):
    """A hand-made pattern of saturated steps: fraction, longest stretch [s] and the number
    of stretches; and in a rollout, the stretches add up to at most the saturated time."""
    from agriuav_jax.sim.metrics import MetricsConfig, accumulate, finalize, init_accumulator

    pattern = [False, True, True, False, True, True, True, False, False, True]
    dt = 0.01
    acc = init_accumulator(jnp.float64, len(pattern) * dt)
    z3 = jnp.zeros(3)
    for k, sat in enumerate(pattern):
        t = jnp.asarray(k * dt)
        acc = accumulate(acc, MetricsConfig(), t, z3, z3, z3, jnp.asarray(sat), jnp.asarray(False))
    m = finalize(acc, len(pattern), z3, dt)
    assert float(m.saturation_fraction) == pytest.approx(6 / 10)
    assert float(m.saturation_longest) == pytest.approx(3 * dt)
    assert float(m.saturation_episodes) == 3
    # the paper's loop lifting 5.5 kg (its rotors' limit is 6 kg): saturated stretches whose
    # longest is at least their mean and at most the saturated time
    import agriuav_jax as ag

    T = 2.0
    heavy = ag.MassProfile(np.array([0.0, T]), np.array([5.5, 5.5]))
    sol = ag.simulate(P, lmi_gains[0], heavy, ag.Helix(), config=ag.SimConfig(T=T))
    m = sol.metrics
    saturated_time = float(m.saturation_fraction) * T
    # the per-sample series (trajectory.npz's saturation): shares in [0, 1], none at t = 0,
    # whose mean over the intervals is the metrics' fraction
    series = np.asarray(sol.saturation)
    assert series.shape == sol.t.shape and series[0] == 0.0
    assert np.all((series >= 0.0) & (series <= 1.0)) and 0.0 < series.max()
    assert series[1:].mean() == pytest.approx(float(m.saturation_fraction), abs=1e-12)
    # a sample saturated throughout is 10 saturated steps in a row: within the longest stretch
    assert (series == 1.0).any() <= (float(m.saturation_longest) >= 10 * 1e-3 - 1e-12)
    n = float(m.saturation_episodes)
    assert saturated_time > 0.1 and n >= 1
    assert saturated_time / n - 1e-9 <= float(m.saturation_longest) <= saturated_time + 1e-9


def test_a_gains_file_may_name_the_allocation_its_controller_runs(tmp_path, lmi_gains):
    """``"allocation"`` in a gains file replaces the stack's own (and is written back only
    when set): paper's loop with PX4's desaturation flies a hover that saturates nothing as
    with its clip (to rounding) and a heavy lift that saturates otherwise; px4's parameters
    may take the clip; an unknown name is refused, naming the field."""
    import dataclasses
    import json

    import agriuav_jax as ag
    from agriuav_jax.flight import controller_of
    from agriuav_jax.flight.px4 import Px4Gains
    from agriuav_jax.gains.files import load_gains, save_gains

    paper = lmi_gains[0]
    path = tmp_path / "g.json"
    save_gains(path, paper)
    assert "allocation" not in json.loads(path.read_text())
    data = json.loads(path.read_text())
    data["allocation"] = "px4"
    path.write_text(json.dumps(data))
    desat = load_gains(path)
    assert desat.allocation == "px4"
    assert controller_of(desat).allocation_of(desat) == Allocation("px4", 0)
    assert controller_of(paper).allocation_of(paper) == Allocation()
    save_gains(tmp_path / "back.json", desat)
    assert json.loads((tmp_path / "back.json").read_text())["allocation"] == "px4"
    px4 = dataclasses.replace(Px4Gains(MC_AIRMODE=1), allocation="clip")
    assert controller_of(px4).allocation_of(px4) == Allocation()
    assert controller_of(Px4Gains(MC_AIRMODE=1)).allocation_of(Px4Gains(MC_AIRMODE=1)) == (
        Allocation("px4", 1)
    )

    cfg = ag.SimConfig(T=2.0, save_every=50)  # one program per allocation for both masses
    light = ag.MassProfile(np.array([0.0, 2.0]), np.array([P.m_hat, P.m_hat]))
    heavy = ag.MassProfile(np.array([0.0, 2.0]), np.array([5.5, 5.5]))  # saturates (above)
    a, b = (ag.simulate(P, g, light, ag.Helix(), config=cfg) for g in (paper, desat))
    assert float(a.metrics.saturation_fraction) == 0.0
    np.testing.assert_allclose(np.asarray(b.state), np.asarray(a.state), rtol=1e-9, atol=1e-12)
    a, b = (ag.simulate(P, g, heavy, ag.Helix(), config=cfg) for g in (paper, desat))
    assert float(a.metrics.saturation_fraction) > 0.0
    assert np.max(np.abs(np.asarray(b.state) - np.asarray(a.state))) > 1e-6

    data["allocation"] = "ganged"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="field 'allocation' = 'ganged' is not an allocation"):
        load_gains(path)


# -- wls: the INDI's weighted least squares -------------------------------------------------


def _requests(n: int, seed: int = 0) -> np.ndarray:
    """``n`` wrenches (4, n) around hover, many beyond the rotors (189 of the first 300)."""
    rng = np.random.default_rng(seed)
    spread = np.array([[15.0], [1.5], [1.5], [0.3]])
    return rng.normal(size=(4, n)) * spread + np.array([[25.0], [0.0], [0.0], [0.0]])


@pytest.mark.parametrize("dtype, tol", [(np.float64, 1e-10), (np.float32, 1e-5)])
def test_wls_is_the_optimum_of_its_bounded_least_squares(dtype, tol):
    """Paparazzi's problem ``min ‖u‖² + γ² ‖W_v (B u − v)‖²`` over ``0 ≤ u ≤ 1``: the
    active-set result is SciPy's bounded-variable least squares (an independent solver of
    the same strictly convex problem), in at most 10 iterations, float64 and float32."""
    from scipy.optimize import lsq_linear

    B, scale = wls_effectiveness(P)
    w_v = np.asarray(WLS_PRIORITIES)
    wrench = _requests(300)
    v = np.asarray(scale)[:, None] * wrench
    ones = jnp.ones(4, dtype)
    u, used = wls_active_set(
        jnp.asarray(B, dtype),
        jnp.asarray(v, dtype),
        0 * ones,
        ones,
        jnp.asarray(w_v, dtype),
        ones,
        0 * ones,
    )
    assert u.dtype == dtype and np.all(np.asarray(used) <= WLS_ITERATIONS)
    stacked = np.vstack([WLS_GAMMA * w_v[:, None] * np.asarray(B), np.eye(4)])
    saturated = 0
    for i in range(v.shape[1]):
        rhs = np.concatenate([WLS_GAMMA * w_v * v[:, i], np.zeros(4)])
        ref = lsq_linear(stacked, rhs, bounds=(0.0, 1.0), method="bvls", tol=1e-14).x
        np.testing.assert_allclose(np.asarray(u[:, i], float), ref, atol=tol)
        saturated += bool(np.any(ref <= 0.0) or np.any(ref >= 1.0))
    assert 50 < saturated < 250  # both kinds of request were tried


def test_wls_delivers_a_request_that_fits_and_gives_up_yaw_first():
    """A request within the rotors' range is delivered (the inverse mix, to 1e-9); a yaw
    request beyond it costs yaw, while thrust, roll and pitch (weighted 100, 1000, 1000
    against yaw's 1) stay within 1e-3 of theirs, where ``clip`` loses them by tenths."""
    mix_inv = mixer_inverse(P)
    wls = make_allocator(Allocation("wls"), P)
    fits = jnp.array([0.5 * 4 * _T_R, 0.3, -0.2, 0.05])
    speeds, saturated = wls(fits, mix_inv)
    assert not bool(saturated)
    np.testing.assert_allclose(np.asarray(rotor_wrench(P, speeds)), np.asarray(fits), rtol=1e-9)
    w = jnp.array([0.4 * 4 * _T_R, 0.8, -0.6, 1.0])  # yaw 1 N m: beyond the rotors' reach
    speeds, saturated = wls(w, mix_inv)
    got = np.asarray(rotor_wrench(P, speeds))
    assert bool(saturated)
    np.testing.assert_allclose(got[:3], np.asarray(w[:3]), rtol=1e-3)
    assert 0.0 < got[3] < 0.9 * float(w[3])
    clipped = np.asarray(rotor_wrench(P, paper_allocate(P, w, mix_inv)[0]))
    assert np.max(np.abs(clipped[:3] - np.asarray(w[:3]))) > 0.1


def test_indi_runs_its_authors_wls_and_its_actuator_model_follows_the_allocation():
    """``indi`` declares ``wls``; a gains file's ``"allocation"`` replaces it, in the
    allocate stage and in the controller's actuator model alike: after one attitude update
    on a request that saturates, the model's torque is the lagged wrench of that
    allocation's rotor speeds."""
    import dataclasses

    from agriuav_jax.flight import CONTROLLERS, AttitudeInput
    from agriuav_jax.flight.indi import IndiSetpoint

    indi = CONTROLLERS["indi"]
    seed = indi.seed(None, P)
    assert indi.allocation_of(seed) == Allocation("wls")
    dt, torques = 1e-3, {}
    for kind in ("clip", "wls"):
        g = dataclasses.replace(seed, allocation=kind)
        assert indi.allocation_of(g) == Allocation(kind)
        state = indi.init(g, P, (), jnp.float64)
        sp = IndiSetpoint(jnp.asarray(0.9 * 4 * _T_R), jnp.array([0.3, -0.2, 1.0]))
        zero = jnp.zeros(3)
        state, wrench = indi.attitude(g, P, None, state, sp, AttitudeInput(zero, zero, zero), dt)
        speeds, saturated = make_allocator(Allocation(kind), P)(wrench, mixer_inverse(P))
        assert bool(saturated)
        lag = dt / (g.act_tau + dt)  # the model starts from zero torque
        expected = lag * np.asarray(rotor_wrench(P, speeds))[1:]
        np.testing.assert_allclose(np.asarray(state.torque_act), expected, rtol=1e-12)
        torques[kind] = expected
    assert np.max(np.abs(torques["clip"] - torques["wls"])) > 1e-3 * np.max(np.abs(torques["wls"]))
