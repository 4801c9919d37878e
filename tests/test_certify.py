"""The closed-loop certificate: a case done by hand, the published finding on the tuned
gains, a destabilising gain set, gradients of the decay rate, bad inputs."""

import json
from pathlib import Path

import jax
import numpy as np
import pytest

import agriuav_jax as ag
from agriuav_jax import linearize as lin
from agriuav_jax.certify import certify
from agriuav_jax.cli import main
from agriuav_jax.io import load_gains, save_gains

TUNED = Path(__file__).parents[1] / "tuning" / "results" / "paper_robust" / "gains.json"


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


def test_decay_rate_and_margin_gradients_match_finite_differences(lmi_gains):
    """The decay rate, nominal and with the roll-torque channel's gain halved (a 6 dB gain
    margin as a smooth constraint), against central differences that re-trim at every
    point: the implicit trim derivative is exact."""
    seed, _ = lmi_gains
    loop = lin.closed_loop()
    for channel, factor in ((None, 1.0), (1, 0.5)):

        def f(s, channel=channel, factor=factor):
            g = ag.Gains(K_pid=seed.K_pid * s, K_ts=seed.K_ts)
            return lin.decay_rate(g, 1.5, loop, channel=channel, factor=factor)

        grad = float(jax.jacfwd(f)(1.0))  # forward mode: exact, and quicker to compile here
        h = 1e-5
        fd = (float(f(1.0 + h)) - float(f(1.0 - h))) / (2 * h)
        assert abs(grad - fd) < 1e-5 * abs(fd) and abs(fd) > 1e-3, (channel, grad, fd)


def test_phase1_restore_climbs_from_an_infeasible_seed_into_the_feasible_set(lmi_gains):
    """Over [0.9 m̂, 3 kg] the seed loses stability when its roll torque is halved (a 6 dB
    gain margin fails at 1.01 kg); restore's projected gradient ascent on the smallest slack
    ends feasible, inside the bounds, each accepted iteration raising the smallest slack."""
    from agriuav_jax.tuning import GainParametrization
    from agriuav_jax.tuning.constraints import Constraints, check, restore, slacks

    seed, _ = lmi_gains
    c = Constraints(min_gain_margin_db=6.0, mass_range=(0.9 * 1.121, 3.0), n_masses=2)
    worst = min(slacks(c, seed), key=lambda s: s.value)
    assert not check(c, seed)[0] and worst.channel == 1 and worst.factor < 1.0
    param = GainParametrization("pid9", ts_axis_scales=True)
    theta, rows = restore(c, param, seed, target=0.01)
    assert rows[-1]["feasible"] and rows[-1]["min_slack"] >= 0.01
    assert check(c, param.gains(seed, jax.numpy.asarray(theta)))[0]
    assert np.all(np.abs(theta) <= param.log_bound)
    lows = [r["min_slack"] for r in rows]
    assert all(b > a for a, b in zip(lows, lows[1:], strict=False))


def test_lyapunov_on_the_kept_block_proves_a_loop_with_held_values():
    """State 3 is a held value (written from states 1 and 2, read by nothing): the kept
    block diag(0.5, 0.6) has P = I with γ = 0.7, and its P must prove the full matrix; a
    state that is read (column nonzero) cannot be dropped."""
    from agriuav_jax.certify import _holds, _lyapunov

    A = np.array([[0.5, 0.0, 0.0], [0.0, 0.6, 0.0], [3.0, 5.0, 0.0]])
    status, P, keep = _lyapunov([A, A], 0.7)
    assert P is not None and list(keep) == [0, 1] and _holds(A, P, keep, 0.7)
    assert not _holds(A, P, keep, 0.55)  # 0.6 > 0.55: the P cannot prove it
    read = A.copy()
    read[0, 2] = 0.1  # the held value now feeds state 1: not a held value any more
    assert not _holds(read, P, keep, 0.7)


def test_certify_report_and_a_destabilising_gain_set_exits_3(tmp_path, capsys, lmi_gains):
    seed, certs = lmi_gains
    r = certify(seed, mass_range=(1.121, 3.0), n_masses=2)
    assert r["masses"] == [1.121, 3.0] and len(r["decay_rate"]) == 2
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
    rc = main(["certify", "--gains", str(path), "--masses", "2", "--out", str(out)])
    assert rc == 3, capsys.readouterr().err
    report = json.loads((out / "report.json").read_text())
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
    ],
)
def test_certify_bad_input_exits_2(tmp_path, capsys, args, message):
    out = tmp_path / "cert"
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(["certify", *args, "--out", str(out)]))
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()
