"""LMI synthesis (SPEC §6, corrected eq. 30) and its certificate."""

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

from agriuav_jax import LMIError
from agriuav_jax.gains.synthesis import (
    ATTITUDE_R,
    attitude_vertex_models,
    solve_pdc_lmi,
    translational_error_model,
)


def test_one_vertex_zero_eta_is_lqr():
    """With one vertex and eta = 0 the LMI is LQR: mu = trace(X_are), K = -R^-1 B' X_are."""
    A, B = attitude_vertex_models()
    a0 = A[0]
    R = ATTITUDE_R
    x_are = solve_continuous_are(a0, B, np.eye(9), R)
    k_lqr = -np.linalg.solve(R, B.T @ x_are)
    K, cert = solve_pdc_lmi(
        a0[None], B, np.eye(9), R, 0.0, input_scale=np.array([0.03, 0.03, 0.06])
    )
    assert cert.mu == pytest.approx(np.trace(x_are), rel=1e-5)
    np.testing.assert_allclose(K[0], k_lqr, rtol=2e-3, atol=2e-3 * np.abs(k_lqr).max())


def test_translational_lqr_matches_are():
    A, B = translational_error_model()
    x_are = solve_continuous_are(A[0], B, np.eye(9), np.eye(3))
    K, cert = solve_pdc_lmi(A, B, np.eye(9), np.eye(3), 0.0)
    assert cert.mu == pytest.approx(np.trace(x_are), rel=1e-5)
    np.testing.assert_allclose(K[0], -B.T @ x_are, atol=2e-3)


def test_printed_homogeneous_eq30_collapses():
    A, B = attitude_vertex_models()
    _, cert = solve_pdc_lmi(
        A,
        B,
        np.eye(9),
        ATTITUDE_R,
        0.5,
        homogeneous=True,
        eps=1e-9,
        input_scale=np.array([0.03, 0.03, 0.06]),
        check=False,
    )
    assert cert.mu < 1e-5  # P, W, Y driven to zero: meaningless gains (SPEC §9.5)


def test_default_attitude_certificate_holds(lmi_gains):
    gains, certs = lmi_gains
    c = certs["attitude"]
    assert c.status == "optimal"  # scaled problem (SPEC §6)
    assert c.ok and not c.failures
    assert c.mu == pytest.approx(24.37, abs=0.01)
    assert c.mu_recomputed == pytest.approx(c.mu, rel=1e-6)
    assert c.lambda_min_X > 0
    assert len(c.vertex_decay_rates) == 8 and min(c.vertex_decay_rates) > 0.5
    assert max(c.lyapunov_residuals) <= 0.0
    # independent re-check of every vertex with numpy
    A, B = attitude_vertex_models()
    k = np.asarray(gains.K_ts)
    assert k.shape == (8, 3, 9)
    for i in range(8):
        assert np.max(np.linalg.eigvals(A[i] + B @ k[i]).real) < -0.5


def test_pid_seed_gains(lmi_gains):
    gains, certs = lmi_gains
    k = np.asarray(gains.K_pid)
    assert certs["pid"].status == "optimal" and certs["pid"].ok
    for j in range(3):
        assert -k[j, 2 * j] == pytest.approx(4.33, abs=0.01)
        assert -k[j, 2 * j + 1] == pytest.approx(3.42, abs=0.01)
        assert -k[j, 6 + j] == pytest.approx(2.07, abs=0.01)
    off = k.copy()
    for j in range(3):
        off[j, [2 * j, 2 * j + 1, 6 + j]] = 0
    assert np.abs(off).max() < 1e-4  # decoupled axes


def test_infeasible_lmi_is_refused():
    A, _ = translational_error_model()
    with pytest.raises(LMIError, match="infeasible|fails its certificate"):
        solve_pdc_lmi(A, np.zeros((9, 3)), np.eye(9), np.eye(3), 0.3)


def test_bad_weights_are_refused():
    A, B = translational_error_model()
    with pytest.raises(ValueError, match="R must be"):
        solve_pdc_lmi(A, B, np.eye(9), -np.eye(3), 0.3)
    with pytest.raises(ValueError, match="eta"):
        solve_pdc_lmi(A, B, np.eye(9), np.eye(3), -1.0)
