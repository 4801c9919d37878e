"""The closed-loop certificate: a case done by hand, the published finding on the tuned
gains, a destabilising gain set, gradients of the decay rate, bad inputs."""

import json
from pathlib import Path

import jax
import numpy as np
import pytest

import agriuav_jax as ag
from agriuav_jax.analysis import linearize as lin
from agriuav_jax.analysis.certificate import certify, certify_work
from agriuav_jax.cli import main
from agriuav_jax.gains.files import load_gains, save_gains

_ROOT = Path(__file__).parents[1]
TUNED = _ROOT / "tuning" / "results" / "paper_robust" / "gains.json"


def test_z_axis_eigenvalues_are_the_hand_computed_ones(lmi_gains):
    """At hover the z loop decouples: (z, v_z, ∫e_z) with the acceleration command held
    over each 1 ms step (RK4 is exact on a constant acceleration), v̇_z = (m̂/m) a and
    a = −k_p z − k_d v_z − k_i ∫e_z; its three eigenvalues are eigenvalues of the full
    linearised closed loop."""
    gains, _ = lmi_gains
    m, dt, m_hat = 1.6, 1e-3, 1.121
    loop = lin.closed_loop()
    z, res = lin.trim(loop, m, gains)
    assert float(res) < 1e-10
    full = np.linalg.eigvals(np.asarray(lin.jacobian(loop, z, m, gains)))
    K = np.asarray(gains.K_pid)
    kp, kd, ki = -K[2, 4], -K[2, 5], -K[2, 8]
    g = m_hat / m
    a = -g * np.array([kp, kd, ki])  # acceleration per unit (z, v_z, ∫e_z)
    A = np.array(
        [
            [1 + 0.5 * dt**2 * a[0], dt + 0.5 * dt**2 * a[1], 0.5 * dt**2 * a[2]],
            [dt * a[0], 1 + dt * a[1], dt * a[2]],
            [dt, 0.0, 1.0],
        ]
    )
    for lam in np.linalg.eigvals(A):
        assert np.min(np.abs(full - lam)) < 1e-9, lam


def test_tuned_gains_lose_stability_below_the_nominal_mass(lmi_gains):
    """The finding that motivated the certificate: the ideal-tuned gains are unstable at
    0.9 kg, the LMI seed is not; decay rates as published in issue 9 (≈ 0.21 and ≈ 0.12 /s
    for the seed at m̂ and 0.8 kg, ≈ 0.07 /s for the tuned gains at m̂)."""
    seed, _ = lmi_gains
    tuned = load_gains(TUNED)
    loop = lin.closed_loop()
    d = {
        (name, m): float(lin.decay_rate(g, m, loop))
        for name, g in (("seed", seed), ("tuned", tuned))
        for m in (1.121, 0.9, 0.8)
    }
    assert abs(d["seed", 1.121] - 0.21) < 0.01 and abs(d["seed", 0.8] - 0.12) < 0.01
    assert abs(d["tuned", 1.121] - 0.07) < 0.01
    assert d["tuned", 0.9] < 0 and d["tuned", 0.8] < 0 and d["seed", 0.9] > 0


def test_decay_rate_gradient_matches_finite_differences(lmi_gains):
    """The decay rate's derivative against central differences that re-trim at every
    point: the implicit trim derivative is exact."""
    seed, _ = lmi_gains
    loop = lin.closed_loop()

    def f(s):
        return lin.decay_rate(ag.Gains(K_pid=seed.K_pid * s, K_ts=seed.K_ts), 1.5, loop)

    grad = float(jax.jacfwd(f)(1.0))  # forward mode: exact, and quicker to compile here
    h = 1e-5
    fd = (float(f(1.0 + h)) - float(f(1.0 - h))) / (2 * h)
    assert abs(grad - fd) < 1e-5 * abs(fd) and abs(fd) > 1e-3, (grad, fd)


def test_one_modes_decay_and_a_payload_slack_have_exact_gradients(lmi_gains):
    """``mode_decay_rate`` (one eigenvalue's decay, what a loop with a payload part tunes
    against): at the slowest eigenvalue it is ``decay_rate``, value and derivative; a
    payload mode's slack (``decay / own − fraction``) through ``slack_value_and_grad``
    against central differences, here on a faster mode of the paper's loop."""
    from agriuav_jax.tuning import GainParametrization
    from agriuav_jax.tuning.constraints import PAYLOAD, Constraints, Slack, slack_value_and_grad

    seed, _ = lmi_gains
    loop = lin.closed_loop()
    z, _ = lin.trim(loop, 1.5, seed)
    lam = np.linalg.eigvals(np.asarray(lin.jacobian(loop, z, 1.5, seed)))
    slow = complex(lam[np.argmax(np.abs(lam))])

    def gains(s):
        return ag.Gains(K_pid=seed.K_pid * s, K_ts=seed.K_ts)

    one = jax.jacfwd(lambda s: lin.mode_decay_rate(gains(s), 1.5, loop, slow))(1.0)
    whole = jax.jacfwd(lambda s: lin.decay_rate(gains(s), 1.5, loop))(1.0)
    np.testing.assert_allclose(float(one), float(whole), rtol=1e-10)
    # a payload slack (own decay 2 /s) on a faster mode, of modulus near 0.9: decay / 2 − 0.5
    fast = complex(lam[np.argmin(np.abs(np.abs(lam) - 0.9))])
    c = Constraints(min_decay_rate=0.1, mass_range=(1.2, 1.5))
    param = GainParametrization("pid9")
    slack = Slack(1.5, PAYLOAD, 0.0, mode=fast, own=2.0)
    theta = np.zeros(param.size)
    value, grad = slack_value_and_grad(c, param, seed, theta, slack)
    assert value == pytest.approx(-np.log(abs(fast)) / loop.period / 2.0 - 0.5, rel=1e-9)
    h = 1e-4
    i = int(np.argmax(np.abs(grad)))
    up = slack_value_and_grad(c, param, seed, theta + h * np.eye(param.size)[i], slack)[0]
    down = slack_value_and_grad(c, param, seed, theta - h * np.eye(param.size)[i], slack)[0]
    assert abs(grad[i]) > 1e-3
    assert grad[i] == pytest.approx((up - down) / (2 * h), rel=1e-5)


def test_phase1_restore_climbs_from_an_infeasible_seed_into_the_feasible_set(lmi_gains):
    """Over [0.9 m̂, 3 kg] the seed's thrust channel has a disk margin under 6 dB at 3 kg
    (4.97 dB); restore's projected gradient ascent on the smallest slack ends feasible,
    inside the bounds, each accepted iteration raising the smallest slack."""
    from agriuav_jax.tuning import GainParametrization
    from agriuav_jax.tuning.constraints import Constraints, check, restore, slacks

    seed, _ = lmi_gains
    c = Constraints(min_gain_margin_db=6.0, mass_range=(0.9 * 1.121, 3.0), n_masses=2)
    worst = min(slacks(c, seed), key=lambda s: s.value)
    assert not check(c, seed)[0] and worst.channel is not None and worst.omega > 0
    param = GainParametrization("pid9", ts_axis_scales=True)
    theta, rows = restore(c, param, seed, target=0.01)
    assert rows[-1]["feasible"] and rows[-1]["min_slack"] >= 0.01
    assert check(c, param.gains(seed, jax.numpy.asarray(theta)))[0]
    assert np.all(np.abs(theta) <= param.log_bound)
    lows = [r["min_slack"] for r in rows]
    assert all(b > a for a, b in zip(lows, lows[1:], strict=False))


def test_margins_of_an_integrator_loop_are_the_analytic_ones():
    """L(z) = k / (z − 1) at T = 1 s (negative feedback), as the lifted sensitivity
    S = (z − 1) / (z − 1 + k): realisation A = 1 − k, B = 1, C = −k, D = 1. Upper gain
    margin 2 / k; phase margin 90° − θ/2 with 2 sin(θ/2) = k; delay margin the whole
    samples d < (π/2 − θ/2) / θ; disk margin 1 / max |S − 1/2| on the unit circle."""
    from agriuav_jax.analysis import margins as mg

    k = 0.5
    A, B, C, D = (np.array([[v]]) for v in (1 - k, 1.0, -k, 1.0))
    G = mg.broken_loop(A, B, C, D)
    assert np.allclose(G[0], 1.0) and np.allclose(G[3], 0.0)
    assert abs(mg.closed_radius(G) - (1 - k)) < 1e-12
    assert abs(mg.gain_margins(G)[1] - 2 / k) < 1e-6 * (2 / k)
    theta = 2 * np.arcsin(k / 2)
    assert abs(mg.phase_margin(G) - (90 - np.degrees(theta) / 2)) < 1e-4
    assert mg.delay_margin(G, 1.0, max_s=10.0) == np.floor((np.pi / 2 - theta / 2) / theta) == 2
    th = np.linspace(1e-6, np.pi, 200001)
    z = np.exp(1j * th)
    alpha = 1 / np.max(np.abs((z - 1) / (z - 1 + k) - 0.5))
    assert abs(mg.disk_margin(A, B, C, D, 1.0)[0] - alpha) < 1e-6
    # lifted over N = 3 samples (period 3 s): one repeated scalar gives the same margins
    N, a, b, c, d = 3, 1 - k, 1.0, -k, 1.0
    AL = np.array([[a**N]])
    BL = np.array([[a ** (N - 1 - i) * b for i in range(N)]])
    CL = np.array([[c * a**i] for i in range(N)])
    DL = np.array(
        [
            [d if i == j else c * a ** (i - j - 1) * b if i > j else 0.0 for j in range(N)]
            for i in range(N)
        ]
    )
    GL = mg.broken_loop(AL, BL, CL, DL)
    assert abs(mg.disk_margin(AL, BL, CL, DL, 3.0)[0] - alpha) < 1e-6
    assert abs(mg.phase_margin(GL) - mg.phase_margin(G)) < 1e-4
    assert abs(mg.gain_margins(GL)[1] - 2 / k) < 1e-6 * (2 / k)
    assert mg.delay_margin(GL, 1.0, max_s=10.0) == 2


def test_a_lightly_damped_mode_between_two_grid_points_is_not_missed():
    """S(z) = 1 + q/(z − p) + r/(z − λ) + r/(z − λ̄) at T = 1 s: a broad low-frequency
    hump (p = 0.8, q = 0.14: |S − 1/2| = 1.2 at DC) and a lightly damped mode, λ =
    (1 − ε) e^{iθ}, θ ≈ 0.94 rad halfway (geometrically) between two points of the margins'
    grid, whose peak |S − 1/2| ≈ |r|/ε = 2 is ε/θ ≈ 1e-4 wide, far narrower than the
    grid's 3 % (a bare-walled tank's slosh, ζ ≈ 0.002, is such a mode). On the grid the
    hump is the worst point, and refining around it gives 1/1.2; the mode's frequencies
    (:func:`margins.mode_frequencies`) give the true margin, which a dense sweep around θ
    finds: loop-at-a-time (curve or pruned) and multi-loop."""
    from agriuav_jax.analysis import margins as mg

    grid = mg.frequency_grid(1.0)
    theta, eps, r, p, q = float(np.sqrt(grid[260] * grid[261])), 1e-4, 2e-4, 0.8, 0.14
    lam = (1 - eps) * np.exp(1j * theta)
    # a real realisation: the rotation-contraction (its (1, 1) resolvent entry is
    # ½/(z − λ) + ½/(z − λ̄)) and the real pole
    A = np.array([[lam.real, -lam.imag, 0.0], [lam.imag, lam.real, 0.0], [0.0, 0.0, p]])
    B = np.array([[1.0], [0.0], [1.0]])
    C = np.array([[2 * r, 0.0, q]])
    D = np.array([[1.0]])
    z = np.exp(1j * np.concatenate([grid, theta * (1 + np.linspace(-1e-2, 1e-2, 400001))]))
    S = D[0, 0] + (C @ np.linalg.solve(z[:, None, None] * np.eye(3) - A, B))[:, 0, 0]
    exact = 1 / np.max(np.abs(S - 0.5))
    assert exact < 0.7  # |S − 1/2| ≥ |r|/ε − 1/2 − |q|/|z − p| > 1.4 at the peak
    on_grid = 1 / np.max(np.abs(S[: len(grid)] - 0.5))
    assert abs(on_grid - 1 / 1.2) < 1e-3  # the hump at DC: what the grid alone finds
    for curve in (True, False):
        alpha, alpha_w, w = mg.disk_margin(A, B, C, D, 1.0, curve=curve)
        assert abs(alpha - exact) < 1e-6 * exact, curve
        assert abs(w - theta) < 2 * eps * theta
        assert abs(np.nanmin(alpha_w) - on_grid) < 1e-9  # the curve stays on the grid
    # two channels, the second a plain S = 1: the bound is the first channel's margin
    B2, C2, D2 = np.hstack([B, np.zeros((3, 1))]), np.vstack([C, np.zeros((1, 3))]), np.eye(2)
    alpha, _, _ = mg.multi_loop_disk_margin(A, B2, C2, D2, 1.0, 2)
    assert abs(alpha - exact) < 1e-6 * exact


def test_lifted_margins_of_a_time_invariant_loop_are_python_controls(lmi_gains):
    """The ideal loop is single-rate (N = 1 update per hyperperiod): the disk margins from
    its lifted realisation equal python-control's ``disk_margins`` per channel, and the
    lifted realisation closes back to the Jacobian."""
    from agriuav_jax.analysis import margins as mg
    from agriuav_jax.analysis.certificate import _python_control_disk
    from agriuav_jax.model.params import UAVParams

    seed, _ = lmi_gains
    m = 3.0
    loop = lin.closed_loop()
    z, _ = lin.trim(loop, m, seed)
    ref, _ = _python_control_disk(loop, z, m, seed, UAVParams(), 1e-3)
    A, B, C, D = lin.lifted_sensitivity(loop, z, m, seed)
    assert np.allclose(A, np.asarray(lin.jacobian(loop, z, m, seed)), atol=1e-12)
    assert B.shape == (A.shape[0], 4)
    for j in range(4):
        sl = slice(j, j + 1)
        alpha = mg.disk_margin(A, B[:, sl], C[sl], D[sl, sl], loop.period)[0]
        # python-control's coarser grid can only miss the peak: never below ours
        assert 0 <= ref[j]["disk_margin"] - alpha < 1e-3 * alpha, j
        G = mg.broken_loop(A, B[:, sl], C[sl], D[sl, sl])
        assert abs(mg.closed_radius(G) - np.max(np.abs(np.linalg.eigvals(A)))) < 1e-9


def test_mu_bound_of_a_rank_one_matrix_is_the_analytic_one():
    """For M = a bᴴ and one scale per block, inf_D σ̄(D M D⁻¹) = Σ_j ‖a_j‖ ‖b_j‖
    (Cauchy–Schwarz), reached from the Perron start; never below μ = Σ_j |b_jᴴ a_j|."""
    from agriuav_jax.analysis import margins as mg

    rng = np.random.default_rng(3)
    for N in (1, 5):
        a = rng.normal(size=4 * N) + 1j * rng.normal(size=4 * N)
        b = rng.normal(size=4 * N) * np.repeat([1.0, 30.0, 0.1, 2.0], N)
        bound, _ = mg.mu_upper_bound(np.outer(a, b.conj()), 4)
        an, bn = a.reshape(4, N), b.reshape(4, N)
        exact = np.sum(np.linalg.norm(an, axis=1) * np.linalg.norm(bn, axis=1))
        assert abs(bound - exact) < 1e-6 * exact, N
        assert bound >= np.sum(np.abs(np.sum(bn.conj() * an, axis=1))) - 1e-9


def test_multi_loop_disk_margin_is_python_controls_on_a_single_rate_loop(lmi_gains):
    """On the ideal loop (N = 1) the D-scaled bound at each of python-control's grid
    frequencies gives its multi-loop disk margin (SLICOT's ``ab13md``, the same bound for
    complex scalars); the refined search can only find a smaller margin, and the
    multi-loop margin is below every loop-at-a-time one."""
    from agriuav_jax.analysis import margins as mg
    from agriuav_jax.analysis.certificate import OMEGA, _python_control_disk
    from agriuav_jax.model.params import UAVParams

    seed, _ = lmi_gains
    m = 1.0
    loop = lin.closed_loop()
    z, _ = lin.trim(loop, m, seed)
    per_loop, multi = _python_control_disk(loop, z, m, seed, UAVParams(), 1e-3)
    A, B, C, D = lin.lifted_sensitivity(loop, z, m, seed)
    alpha, alpha_w, _ = mg.multi_loop_disk_margin(A, B, C, D, loop.period, 4, OMEGA)
    # NaN: frequencies the sweep proved cannot hold the smallest margin
    assert abs(np.nanmin(alpha_w) - multi["disk_margin"]) < 1e-6 * multi["disk_margin"]
    assert alpha <= np.nanmin(alpha_w) + 1e-12
    assert alpha <= min(d["disk_margin"] for d in per_loop) + 1e-9


def test_lifted_gain_margin_of_the_multi_rate_loop_is_where_the_channel_loses_stability(
    lmi_gains,
):
    """Under field (500 Hz attitude updates in a 100 ms hyperperiod): the lifted loop's
    upper gain margin on the pitch torque is where the simulator's own loop, with that
    channel scaled (:func:`linearize.channel_radius`), crosses ρ = 1."""
    from agriuav_jax.analysis import margins as mg

    seed, _ = lmi_gains
    m = 3.0
    loop = lin.closed_loop(conditions=ag.load_conditions("field"))
    z, _ = lin.trim(loop, m, seed)
    A, B, C, D = lin.lifted_sensitivity(loop, z, m, seed)
    N = B.shape[1] // 4
    assert N == 50
    j = 2
    sl = slice(j * N, (j + 1) * N)
    G = mg.broken_loop(A, B[:, sl], C[sl], D[sl, sl])
    hi = mg.gain_margins(G)[1]
    u = lin.trim_wrench(loop, z, m, seed)
    assert lin.channel_radius(loop, z, m, seed, u, j, hi * 0.999) < 1.0
    assert lin.channel_radius(loop, z, m, seed, u, j, hi * 1.001) > 1.0


def test_disk_margin_gradient_matches_finite_differences(lmi_gains):
    """d α / d(pitch T-S gain scale) at the worst frequency, against central differences
    of the whole disk margin (re-trimmed, re-searched over frequency)."""
    import jax.numpy as jnp

    from agriuav_jax.analysis import margins as mg

    seed, _ = lmi_gains
    loop, m, j = lin.closed_loop(), 3.0, 2

    def gains(s):
        return ag.Gains(seed.K_pid, jnp.asarray(seed.K_ts).at[:, 1, :].multiply(s))

    def alpha(s):
        g = gains(s)
        z, _ = lin.trim(loop, m, g)
        A, B, C, D = lin.lifted_sensitivity(loop, z, m, g)
        return mg.disk_margin(A, B[:, j : j + 1], C[j : j + 1], D[j : j + 1, j : j + 1], 1e-3)

    a0, _, w = alpha(1.0)
    grad = float(jax.jacfwd(lambda s: lin.disk_margin_at(gains(s), m, loop, j, w))(1.0))
    h = 1e-4
    fd = (alpha(1 + h)[0] - alpha(1 - h)[0]) / (2 * h)
    assert abs(grad - fd) < 1e-5 * abs(fd) and abs(fd) > 1e-2, (grad, fd)


def test_a_mass_the_loop_cannot_hover_fails_the_trim_requirement(lmi_gains):
    """7 kg on the paper's airframe, whose rotors carry 5.99 kg at most: Newton's method
    finds no fixed point there (its residual stays 1e-3), so the certificate's ``trim``
    requirement fails naming 7 kg; at 3 kg the trim is a fixed point to rounding."""
    from agriuav_jax.analysis.certificate import TRIM_TOLERANCE, Requirements, certify

    seed, _ = lmi_gains
    r = certify(seed, mass_range=(3.0, 7.0), n_masses=2, requirements=Requirements(lyapunov=False))
    trim = r["requirements"]["trim"]
    assert trim["masses_without"] == [7.0] and trim["pass"] is False and not r["certified"]
    low, high = r["per_mass"]
    assert low["trim_found"] and low["trim_residual"] < 1e-12
    assert not high["trim_found"] and high["trim_residual"] > 1e3 * TRIM_TOLERANCE


def test_a_state_the_simulator_would_freeze_is_no_fixed_point_of_the_analysis_map(lmi_gains):
    """A rollout 50 m off its reference is judged diverged and frozen by the simulator
    (SPEC §7); the analysis map does not freeze it, or every such state would be a "trim"
    with Φ' = I: the hover lifted 100 m moves (it starts down) and its Jacobian is not I."""
    seed, _ = lmi_gains
    loop, m = lin.closed_loop(), 1.5
    z, _ = lin.trim(loop, m, seed)
    iz, ivz = loop.names.index("state.z"), loop.names.index("state.vz")
    far = z.at[iz].add(100.0)
    out = np.asarray(loop.phi(far, m, seed, jax.numpy.ones(4)))
    assert out[ivz] < 0.0 and out[iz] < float(far[iz])
    J = np.asarray(lin.jacobian(loop, far, m, seed))
    assert np.max(np.abs(J - np.eye(J.shape[0]))) > 1e-6


def test_lyapunov_on_the_kept_block_proves_a_loop_with_held_values():
    """State 3 is a held value (written from states 1 and 2, read by nothing): the kept
    block diag(0.5, 0.6) has P = I with γ = 0.7, and its P must prove the full matrix; a
    state that is read (column nonzero) cannot be dropped."""
    from agriuav_jax.analysis.lyapunov import _holds, _lyapunov

    A = np.array([[0.5, 0.0, 0.0], [0.0, 0.6, 0.0], [3.0, 5.0, 0.0]])
    status, P, keep = _lyapunov([A, A], 0.7)
    assert P is not None and list(keep) == [0, 1] and _holds(A, P, keep, 0.7)
    assert not _holds(A, P, keep, 0.55)  # 0.6 > 0.55: the P cannot prove it
    read = A.copy()
    read[0, 2] = 0.1  # the held value now feeds state 1: not a held value any more
    assert not _holds(read, P, keep, 0.7)


def test_certify_report_and_a_destabilising_gain_set_exits_3(tmp_path, capsys, lmi_gains):
    seed, certs = lmi_gains
    done = []
    r = certify(seed, mass_range=(1.121, 3.0), n_masses=2, progress=done.append)
    assert r["masses"] == [1.121, 3.0] and len(r["decay_rate"]) == 2
    # the progress hook: each mass's trim, then its margins, then the windows tried
    assert done[:4] == ["trim 1.121 kg", "trim 3 kg", "margins 1.121 kg", "margins 3 kg"]
    assert r["lyapunov"]["window_s"] is not None and r["requirements"]["lyapunov"]["pass"]
    tried = [w for w in done[4:] if w.startswith("Lyapunov")]
    assert tried == done[4:] and 1 <= len(tried) and len(done) <= certify_work(2)
    assert all(0.1 < d < 0.3 for d in r["decay_rate"])
    assert r["per_mass"][0]["slowest_mode_hz"] > 0.3
    loops = r["per_mass"][0]["disk_margins"]["loops"]
    assert set(loops) == set(lin.CHANNELS)
    # the disk gain margin is a lower bound of the classical upper gain margin
    for ch, d in loops.items():
        upper = r["per_mass"][0]["gain_margins_db"][ch][1]
        assert d["disk_gain_margin_db"] <= upper + 0.2, ch
    # flip the sign of k_p on z: unstable, analysed, exit 3
    bad = np.asarray(seed.K_pid).copy()
    bad[2, 4] = -bad[2, 4]
    path = tmp_path / "flipped.json"
    save_gains(path, ag.Gains(K_pid=bad, K_ts=seed.K_ts))
    out = tmp_path / "cert"
    argv = ["certify", "--gains", str(path), "--masses", "2", "--no-lyapunov", "--out", str(out)]
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 3, err
    assert "certify" in err and "4/4" in err, err  # its progress bar, finished
    report = json.loads((out / "report.json").read_text())
    assert report["lyapunov"]["status"] == "not asked" and "lyapunov" not in report["requirements"]
    assert report["certified"] is False and max(report["spectral_radius"]) > 1.0
    assert report["requirements"]["decay_rate"]["pass"] is False
    assert (out / "decay_vs_mass.png").stat().st_size > 1000


@pytest.mark.parametrize(
    "args, message",
    [
        (["--masses", "1"], "--masses must be >= 2"),
        (["--mass-range", "2", "1"], "LO < HI"),
        (["--mass-range", "-1", "2"], "--mass-range must be finite and > 0"),
        (["--trajectory", "helix"], "invalid choice"),
        (["--conditions", "windy"], "does not exist"),
        (["--min-payload-damping", "-0.5"], "--min-payload-damping must be finite and >= 0"),
    ],
)
def test_certify_bad_input_exits_2(tmp_path, capsys, args, message):
    out = tmp_path / "cert"
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(["certify", *args, "--out", str(out)]))
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


@pytest.fixture(scope="module")
def field_lifted(lmi_gains):
    """The lifted field loop of the LMI seed at 3 kg: (A, B, C, D) and the hyperperiod."""
    seed, _ = lmi_gains
    loop = lin.closed_loop(conditions=ag.load_conditions("field"))
    z, _ = lin.trim(loop, 3.0, seed)
    return lin.lifted_sensitivity(loop, z, 3.0, seed), loop.period


def test_pruned_margins_are_the_ones_of_every_frequency(field_lifted):
    """The frequencies the modal bounds skip cannot hold the worst margin: the pruned
    loop-at-a-time margin equals the one from the whole grid (same α, same worst
    frequency) on every channel, and the pruned multi-loop bound equals the D-scaled bound
    optimised at every frequency of a 40-point grid."""
    from agriuav_jax.analysis import margins as mg

    (A, B, C, D), period = field_lifted
    N = B.shape[1] // 4
    for j in range(4):
        sl = slice(j * N, (j + 1) * N)
        full = mg.disk_margin(A, B[:, sl], C[sl], D[sl, sl], period)
        pruned = mg.disk_margin(A, B[:, sl], C[sl], D[sl, sl], period, curve=False)
        assert abs(pruned[0] - full[0]) < 1e-12 * full[0] and pruned[2] == full[2], j
        assert np.isnan(pruned[1]).sum() > len(full[1]) // 2  # most were skipped
        assert np.nanmin(pruned[1]) == full[1].min()
    omega = mg.frequency_grid(period, 40)
    S = mg.sensitivity_response(A, B, C, D, omega, period) - 0.5 * np.eye(4 * N)
    every = [mg.mu_upper_bound(S[k], 4)[0] for k in range(len(omega))]
    _, alpha_w, _ = mg.multi_loop_disk_margin(A, B, C, D, period, 4, omega)
    assert abs(np.nanmin(alpha_w) - 1.0 / max(every)) < 1e-6 / max(every)


def test_mu_bound_at_the_worst_frequency_is_an_independent_optimisers(field_lifted):
    """The multi-loop bound at its worst frequency (L-BFGS-B from the warm start the sweep
    gives it) equals a derivative-free minimisation of σ̄(D M D⁻¹) over log d from the
    unscaled start (Nelder–Mead, full SVDs), to 1e-5."""
    from scipy.optimize import minimize

    from agriuav_jax.analysis import margins as mg

    (A, B, C, D), period = field_lifted
    N = B.shape[1] // 4
    alpha, _, w = mg.multi_loop_disk_margin(A, B, C, D, period, 4)
    M = mg.sensitivity_response(A, B, C, D, [w], period)[0] - 0.5 * np.eye(4 * N)

    def sigma(t):
        d = np.repeat(np.exp(np.concatenate([[0.0], t])), N)
        return np.linalg.svd(d[:, None] * M / d[None, :], compute_uv=False)[0]

    res = minimize(
        sigma,
        np.zeros(3),
        method="Nelder-Mead",
        options={"xatol": 1e-9, "fatol": 1e-12, "maxiter": 4000},
    )
    # L-BFGS-B stops within a few 1e-6 of the minimum of this non-smooth (coalescing σ̄) function
    assert abs(1.0 / alpha - res.fun) < 1e-5 * res.fun, (1.0 / alpha, res.fun)


def test_a_growing_product_proves_the_lyapunov_lmi_infeasible():
    """Each of A and Aᵀ contracts (ρ = 0.5) but their product grows faster than γ² = 0.64:
    no common P exists for γ = 0.8, which the product test says without an LMI and the
    LMI solver confirms; for the same pair at γ = 2 neither objects."""
    from agriuav_jax.analysis.lyapunov import _lyapunov, _no_common_p

    A = np.array([[0.5, 1.5], [0.0, 0.5]])
    assert np.max(np.abs(np.linalg.eigvals(A @ A.T))) > 0.8**2
    assert _no_common_p([A, A.T], 0.8)
    assert _lyapunov([A, A.T], 0.8)[1] is None
    assert not _no_common_p([A, A.T], 2.0)
    assert _lyapunov([A, A.T], 2.0)[1] is not None


def test_a_block_triangular_pair_is_proven_by_its_components():
    """State 3 feeds states 1–2 and nothing feeds it (as the estimator's covariance feeds the
    vehicle's loop under field): the LMI splits into its two components, the composed P
    (the feeding component weighted up) proves both matrices, as the LMI of the whole does;
    a component that cannot contract makes the whole infeasible."""
    from agriuav_jax.analysis.lyapunov import _components, _holds, _lyapunov, _solve_lmi

    A1 = np.array([[0.5, 0.3, 2.0], [-0.2, 0.6, 1.0], [0.0, 0.0, 0.7]])
    A2 = np.array([[0.6, -0.1, -3.0], [0.3, 0.4, 0.5], [0.0, 0.0, 0.5]])
    parts = _components([A1, A2])
    assert sorted((list(idx), lvl) for idx, lvl in parts) == [([0, 1], 0), ([2], 1)]
    status, P, keep = _lyapunov([A1, A2], 0.8)
    assert P is not None and all(_holds(A, P, keep, 0.8) for A in (A1, A2))
    _, P_whole = _solve_lmi([A1, A2], 0.8)
    assert P_whole is not None and all(_holds(A, P_whole, keep, 0.8) for A in (A1, A2))
    slow = A1.copy()
    slow[2, 2] = 0.9  # the feeding state alone decays slower than γ
    assert _lyapunov([slow, A2], 0.8)[1] is None


def _proves(P, A, gamma):
    """The independent check: P ≻ 0 and ``Aᵀ P A − γ² P ≺ 0``, by plain eigenvalues."""
    M = A.T @ P @ A - gamma**2 * P
    return np.linalg.eigvalsh(P).min() > 0 and np.linalg.eigvalsh(M + M.T).max() < 0


def test_the_lyapunov_equations_p_spares_the_sdp_and_the_sdp_remains_the_fallback(monkeypatch):
    """Issue 32 §1: on a grid of nearby matrices a Lyapunov equation (here an end's) gives a
    P that proves every one, and no SDP is solved; on a pair whose Lyapunov equations'
    candidates all fail although a common P exists, the SDP finds it. Either P passes the
    independent eigenvalue check."""
    from agriuav_jax.analysis import lyapunov as c

    A1 = np.array([[0.5, 0.3, 2.0], [-0.2, 0.6, 1.0], [0.0, 0.0, 0.7]])
    A2 = np.array([[0.6, -0.1, -3.0], [0.3, 0.4, 0.5], [0.0, 0.0, 0.5]])
    grid = [A1, 0.5 * (A1 + A2), A2]
    with monkeypatch.context() as m:
        m.setattr(c, "_solve_lmi", lambda *a: pytest.fail("an SDP was solved"))
        status, P, keep, holds = c.common_p(grid, 0.8)
    assert status.startswith("lyapunov equation (") and holds and list(keep) == [0, 1, 2]
    assert all(_proves(P, A, 0.8) for A in grid)
    X = np.array([[0.459, -0.674], [-0.375, 0.327]])
    Y = np.array([[-0.942, 0.162], [-0.243, 0.046]])
    assert c._lyapunov_equation_p([X, Y], 0.95) is None
    status, P, keep, holds = c.common_p([X, Y], 0.95)
    assert status == "optimal" and holds and _proves(P, X, 0.95) and _proves(P, Y, 0.95)
    # a growing product: proven impossible before either is tried
    A = np.array([[0.5, 1.5], [0.0, 0.5]])
    assert c.common_p([A, A.T], 0.8)[0] == "infeasible"
    # the windows (period 1 s: 1, 2, 5, 10 steps), γ = 0.95 a step: a Lyapunov equation
    # proves the pair over 2 s with no SDP; asked for the shortest window, the SDP finds
    # one over 1 s, where every equation fails
    rate = -np.log(0.95)
    with monkeypatch.context() as m:
        m.setattr(c, "_solve_lmi", lambda *a: pytest.fail("an SDP was solved"))
        quick = c.common_lyapunov([X, Y], 1.0, rate)
    assert quick["window_s"] == 2.0 and quick["holds_on_grid"], quick
    assert quick["status"].startswith("lyapunov equation (")
    shortest = c.common_lyapunov([X, Y], 1.0, rate, shortest=True)
    assert shortest["window_s"] == 1.0 and shortest["status"] == "optimal", shortest
    # a grid mass that decays slower than the rate: no window is tried
    with monkeypatch.context() as m:
        m.setattr(c, "_lyapunov_equation_p", lambda *a: pytest.fail("a window was tried"))
        slow = c.common_lyapunov([0.5 * np.eye(2), 0.99 * np.eye(2), 0.5 * np.eye(2)], 1.0, 0.1)
    assert slow["window_s"] is None and slow["status"].startswith("infeasible: grid mass 1")


def test_the_composed_lyapunov_matrix_holds_on_the_grid_by_an_independent_check():
    """field_robust under ideal: the window the certificate reports is proven by its P —
    recomputed here, then checked with plain eigenvalues at every grid mass: P ≻ 0 and
    ``(A^N)ᵀ P A^N − γ² P ≺ 0`` on the kept states, the other columns zero."""
    from agriuav_jax.analysis.lyapunov import common_lyapunov, common_p

    gains = load_gains(Path(__file__).parents[1] / "tuning/results/field_robust/gains.json")
    loop = lin.closed_loop()
    As = []
    for m in np.linspace(1.0089, 3.0, 3):
        z, _ = lin.trim(loop, float(m), gains)
        As.append(np.asarray(lin.jacobian(loop, z, float(m), gains)))
    lyap = common_lyapunov(As, loop.period, 0.1)
    assert lyap["holds_on_grid"] and lyap["window_s"] is not None
    n_win = round(lyap["window_s"] / loop.period)
    gamma = np.exp(-0.1 * n_win * loop.period)
    Aw = [np.linalg.matrix_power(A, n_win) for A in As]
    status, P, keep, _ = common_p(Aw, gamma)
    assert status == lyap["status"] and np.linalg.eigvalsh(P).min() > 0
    rest = np.setdiff1d(np.arange(As[0].shape[0]), keep)
    for A in Aw:
        assert not rest.size or np.abs(A[:, rest]).max() <= 1e-12
        K = A[np.ix_(keep, keep)]
        M = K.T @ P @ K - gamma**2 * P
        assert np.linalg.eigvalsh(0.5 * (M + M.T)).max() < 0


def _small_recipe(tmp_path, min_gain_margin_db=6.0):
    """tuning/controllers_field.toml on the ideal plant with a 2-mass grid: a cheap check."""
    text = (_ROOT / "tuning" / "controllers_field.toml").read_text()
    text = text.replace('conditions = "field"', 'conditions = "ideal"')
    text = text.replace("n_masses = 5", "n_masses = 2")
    text = text.replace("min_gain_margin_db = 6.0", f"min_gain_margin_db = {min_gain_margin_db}")
    path = tmp_path / f"recipe_{min_gain_margin_db:g}.toml"
    path.write_text(text)
    return path


def test_recertify_remakes_the_files_certificate_and_keeps_the_gains(tmp_path, capsys):
    """``agriuav recertify`` replaces a tuned file's closed-loop certificate with the one its
    recipe's constraints give now, summarises the old one under ``previous`` (a grid-only
    one as such), leaves every other field as it was, does the same to the tuner's
    report.json beside it, and says not certified with exit 3
    when the requirements are not met; ``--dry-run`` writes nothing."""
    from agriuav_jax.analysis import margins

    src = _ROOT / "tuning" / "results" / "paper_field" / "gains.json"
    path = tmp_path / "gains.json"
    before = json.loads(src.read_text())
    old = before["closed_loop_certificate"]  # as a certificate made on the grid alone reads
    old.pop("previous", None)
    old["requirements"]["gain_margin_db"].pop("frequencies", None)
    path.write_text(json.dumps(before))
    report = json.loads((src.parent / "report.json").read_text())
    report["closed_loop_certificate"] = old  # the tuner's report said the same
    (tmp_path / "report.json").write_text(json.dumps(report))

    assert main(["recertify", str(path), "--recipe", str(_small_recipe(tmp_path))]) == 0
    after = json.loads(path.read_text())
    cert = after.pop("closed_loop_certificate")
    before.pop("closed_loop_certificate")
    assert after == before  # the gains and the rest untouched
    assert cert["masses"] == [1.0089, 3.0] and cert["certified"]
    reqs = cert["requirements"]
    assert reqs["gain_margin_db"]["frequencies"] == margins.FREQUENCIES
    assert reqs["decay_rate"]["value"] == pytest.approx(min(cert["decay_rate"]))
    assert all(r["pass"] for r in reqs.values())
    prev = cert["previous"]
    assert prev["certified"] and prev["frequencies"] == "grid"
    assert prev["gain_margin_db"] == pytest.approx(6.038, abs=1e-3)
    assert "now: certified True" in capsys.readouterr().out
    new_report = json.loads((tmp_path / "report.json").read_text())  # the tuner's, kept as one
    assert new_report.pop("closed_loop_certificate") == cert
    report.pop("closed_loop_certificate")
    assert new_report == report

    # 40 dB: not certified, exit 3 (a dry run: the file is left as it was)
    strict = str(_small_recipe(tmp_path, 40.0))
    text = path.read_text()
    assert main(["recertify", str(path), "--recipe", strict, "--dry-run"]) == 3
    assert path.read_text() == text
    out = capsys.readouterr().out
    assert "now: certified False" in out and "wrote" not in out


def test_recertify_bad_input_exits_2(tmp_path, capsys):
    """A file without a recipe, a file of another vehicle: exit 2 naming what, file untouched."""
    data = json.loads((_ROOT / "tuning" / "results" / "paper_field" / "gains.json").read_text())
    data.pop("tuning")
    path = tmp_path / "gains.json"
    path.write_text(json.dumps(data))
    text = path.read_text()
    for args, message in [
        ([], "no tuning.recipe; give --recipe"),
        (["--recipe", "tuning/controllers_field.toml", "--vehicle", "heavy-sprayer"], "made for"),
    ]:
        with pytest.raises(SystemExit) as exc:
            raise SystemExit(main(["recertify", str(path), *args]))
        assert exc.value.code == 2
        assert message in capsys.readouterr().err
        assert path.read_text() == text


def test_the_lyapunov_rate_is_the_slosh_requirements_where_the_slosh_is_slower():
    """Issue 52 §1: the common Lyapunov matrix is asked the rate the decay requirements ask
    of the modes: ``min_decay_rate`` without payload modes (the paper's airframe, exactly
    as before), ``min_payload_damping`` × the slowest own decay of a payload mode where
    that is slower, 0 (stable) for a mode with no damping of its own."""
    from agriuav_jax.analysis.certificate import Requirements, lyapunov_rate

    req = Requirements()
    paper = [{"decay_rate": 0.3}, {"decay_rate": 0.2}]
    assert lyapunov_rate(paper, req) == (0.1, "min_decay_rate")

    def rows(*owns):
        return [{"payload_modes": [{"own_decay_rate": o, "decay_rate": 2 * o} for o in owns]}]

    rate, basis = lyapunov_rate(rows(0.016, 0.032), req)
    assert rate == pytest.approx(0.5 * 0.016) and "min_payload_damping 0.5" in basis
    assert lyapunov_rate(rows(0.4, 0.6), req) == (0.1, "min_decay_rate")  # a fast slosh
    assert lyapunov_rate(rows(0.0, 0.02), req)[0] == 0.0  # a pendulum: stable is all


def test_the_lyapunov_matrix_of_a_sloshing_tank_holds_at_its_rate_and_not_above_its_decay(
    lmi_gains,
):
    """On the paper airframe with a bare tank, the slosh decays at about its own ζω (0.016
    /s at 1.2 kg): no common matrix exists at 0.1 /s, one does at half the slosh's own
    decay (what the requirement asks), and none above the slosh's actual decay, however
    slight the excess: the matrix proves what the modes' requirements say, no more."""
    from agriuav_jax.analysis.certificate import Requirements, lyapunov_rate, payload_modes
    from agriuav_jax.analysis.linearize import closed_loop, jacobian, trim
    from agriuav_jax.analysis.lyapunov import common_lyapunov
    from agriuav_jax.model.vehicle import vehicle_from_dict

    v = vehicle_from_dict({"tank": {"radius": 0.06, "height": 0.3}})
    loop = closed_loop(params=v.params)
    As, rows = [], []
    for mass in (1.2, 1.6):
        z, _ = trim(loop, mass, lmi_gains[0])
        A = np.asarray(jacobian(loop, z, mass, lmi_gains[0]))
        As.append(A)
        rows.append(payload_modes(A, loop.names, loop.period, v.params, mass))
    rate, _ = lyapunov_rate(rows, Requirements())
    slowest = min(m["decay_rate"] for r in rows for m in r["payload_modes"])
    assert 0.0 < rate < slowest < 0.1
    assert common_lyapunov(As, loop.period, 0.1)["holds_on_grid"] is not True
    assert common_lyapunov(As, loop.period, rate)["holds_on_grid"] is True
    assert common_lyapunov(As, loop.period, 1.05 * slowest)["holds_on_grid"] is not True


def test_a_mass_that_only_falls_has_a_parameter_dependent_lyapunov_matrix_where_no_common_one():
    """Issue 52 §2 on an analytic loop: a lightly damped oscillator whose stiffness falls
    with the mass, ω²(m) = 1 + 15m, ζ = 0.01, sampled every 0.1 s at m = 0, 0.5, 1. Its
    energy diag(ω²(m), 1) is affine in m and only shrinks as m falls, so P(m) = P₀ + m P₁
    exists for a falling mass at any rate; a common P for ω = 1 and 4 does not (the fast
    oscillator turns the slow one's ellipse), nor a P(m) for the mass rising. Each found
    or not by the certificate's own search, and checked by its eigenvalue test."""
    import scipy.linalg

    from agriuav_jax.analysis.lyapunov import common_lyapunov, parameter_dependent_p

    period, zeta, masses = 0.1, 0.01, np.array([0.0, 0.5, 1.0])

    def A(m):
        w = np.sqrt(1.0 + 15.0 * m)
        return scipy.linalg.expm(period * np.array([[0.0, 1.0], [-(w**2), -2 * zeta * w]]))

    As = [A(m) for m in masses]
    rate = 0.005  # under ζω at the slowest (0.01 /s)
    common = common_lyapunov(As, period, rate)
    assert common["holds_on_grid"] is not True and "kind" not in common
    found = common_lyapunov(As, period, rate, masses=masses, drain=0.05)
    assert found["holds_on_grid"] is True and found["kind"] == "parameter-dependent"
    assert found["drain_kg_s"] == 0.05
    # the energy metric itself passes the same check: what the SDP found is no accident
    n = round(found["window_s"] / period)
    gamma = np.exp(-rate * n * period)
    Aw = [np.linalg.matrix_power(a, n) for a in As]
    assert parameter_dependent_p(Aw, masses, gamma, 0.05 * found["window_s"])["holds_on_grid"]
    # a mass that may rise again (the same loop read backwards) has no such matrix
    rising = common_lyapunov(As[::-1], period, rate, masses=masses, drain=0.05)
    assert rising["holds_on_grid"] is not True


def _rigid_and_oscillator(m, kappa=0.0, period=0.1, zeta=0.02):
    """A hyperperiod matrix (3, 3): a rigid state decaying at 1 /s, coupled both ways to an
    oscillator (the payload: states 1, 2) with ω²(m) = 1 + 3m and damping ζ, of which a
    controller feeds back ``kappa`` ζω in phase with the velocity (its decay is then
    (1 − κ/2) ζω)."""
    import scipy.linalg

    w = np.sqrt(1.0 + 3.0 * m)
    Ac = np.array([[-1.0, 0.05, 0.0], [0.0, 0.0, 1.0], [0.3, -(w**2), (kappa - 2.0) * zeta * w]])
    return scipy.linalg.expm(period * Ac)


def test_the_modal_split_decouples_the_payload_in_its_own_coordinates():
    """``modal_split``: Ti A T is block-diagonal, the payload's columns of T are the identity
    on the payload's states (so its block is the oscillator's motion in ξ, ξ̇) and the
    payload block has the oscillator's eigenvalues."""
    from agriuav_jax.analysis.block_lyapunov import modal_split

    A = _rigid_and_oscillator(0.5)
    T, Ti = modal_split(A, np.array([1, 2]))
    D = Ti @ A @ T
    assert np.max(np.abs(D[0, 1:])) < 1e-12 and np.max(np.abs(D[1:, 0])) < 1e-12
    np.testing.assert_allclose(T[1:, 1:], np.eye(2), atol=1e-12)
    lam = np.linalg.eigvals(A)
    payload = lam[np.abs(lam.imag) > 0]
    block = np.linalg.eigvals(D[1:, 1:])
    np.testing.assert_allclose(np.sort_complex(block), np.sort_complex(payload))


@pytest.mark.parametrize(
    ("kappa", "holds"), [(0.0, True), (0.8, True), (1.2, False)], ids=["own", "0.6", "0.4"]
)
def test_rates_per_block_hold_while_the_payload_keeps_half_its_damping(kappa, holds):
    """Issue 52 §1-§2 on an analytic loop with a mass that falls at 0.05 /s: the rigid state
    asked 0.1 /s, the oscillator half its own ζω(m), P following the mass. A controller
    that leaves the payload its own damping, or 0.6 of it, has the matrix, on the grid and
    at the midpoints (checked there, not asked); one that leaves 0.4 of it has none."""
    from agriuav_jax.analysis.block_lyapunov import BlockRates, block_rate_lyapunov

    masses = np.array([0.0, 0.5, 1.0])
    own = tuple(0.02 * np.sqrt(1.0 + 3.0 * m) for m in masses)
    rates = BlockRates(rigid=0.1, payload=tuple(0.5 * o for o in own), drain=0.05)
    found = block_rate_lyapunov(
        [_rigid_and_oscillator(m, kappa) for m in masses],
        masses,
        0.1,
        np.array([1, 2]),
        rates,
        between=lambda mids: [_rigid_and_oscillator(m, kappa) for m in mids],
    )
    assert found["kind"] == "rates per block" and found["drain_kg_s"] == 0.05
    if holds:
        assert found["holds_on_grid"] is True and found["holds_between"] is True
        assert [b["mass"] for b in found["between"]] == [0.25, 0.75]
        assert all(b["value"] < 0.0 for b in found["between"])
    else:
        assert found["holds_on_grid"] is None and found["window_s"] is None
        assert found["tries"][0]["status"] == "infeasible"


def test_the_retry_with_p_above_the_identity_finds_a_matrix_too(monkeypatch):
    """Where Clarabel fails on the blocks' floors (c ≥ 1, Y ⪰ I) the SDP is solved again with
    P ⪰ I in the loop's own coordinates: on the analytic loop that floor alone finds a
    matrix that holds on the grid, and the midpoints are still checked (there it misses the
    one at 0.25, which the blocks' floors' matrix holds: the retry is a second chance on the
    grid, not a better matrix)."""
    from agriuav_jax.analysis import block_lyapunov as bl

    solve = bl._solve
    monkeypatch.setattr(bl, "_solve", lambda c, f, d, floor="blocks": solve(c, f, d, "states"))
    masses = np.array([0.0, 0.5, 1.0])
    own = tuple(0.02 * np.sqrt(1.0 + 3.0 * m) for m in masses)
    found = bl.block_rate_lyapunov(
        [_rigid_and_oscillator(m) for m in masses],
        masses,
        0.1,
        np.array([1, 2]),
        bl.BlockRates(rigid=0.1, payload=tuple(0.5 * o for o in own), drain=0.05),
        between=lambda mids: [_rigid_and_oscillator(m) for m in mids],
    )
    assert found["holds_on_grid"] is True and found["status"] == "optimal"
    assert [b["mass"] for b in found["between"]] == [0.25, 0.75]
    assert found["holds_between"] is (max(b["value"] for b in found["between"]) < 0.0)
