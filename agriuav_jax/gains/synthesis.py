"""LMI synthesis of the PDC gains (SPEC §6, paper eq. 26–30 corrected) with a checked certificate.

This module is NumPy/cvxpy, not traced: it runs once, outside the jitted path, and hands
plain arrays to the simulator.

The problem (SPEC §6; the paper's eq. 30 lacks the ``+I`` and is homogeneous, §9.5)::

    minimise mu  over X = X' (n×n), Y = Y' (m×m), W_i (m×n)
      He(A_i X + B W_i) + 2 eta X + I <= 0          i = 1..r
      [[Y, R^½ W_i], [W_i' R^½, X]] >= 0
      trace(Q^½ X Q^½) + trace(Y) <= mu,   X >= eps I
    K_i = W_i X^-1,  u = sum_i h_i K_i x

It is solved with Clarabel through cvxpy, with the inputs scaled (``u = D ũ``) so that the
solver reports ``optimal``. Every solution is checked after the solve (:class:`Certificate`);
a failed check raises :class:`LMIError` whatever the solver's status.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..flight.laws import ControllerConfig, Gains, rule_vertices
from ..model.params import UAVParams

__all__ = [
    "LMIError",
    "Certificate",
    "attitude_vertex_models",
    "translational_error_model",
    "solve_pdc_lmi",
    "synthesize_attitude_gains",
    "synthesize_pid_gains",
    "synthesize",
    "ATTITUDE_R",
    "ATTITUDE_ETA",
    "PID_ETA",
]

#: SPEC §6 defaults: attitude input weight (paper eq. 30's R), decay rates.
ATTITUDE_R = np.diag([2.0, 0.5, 0.5])
ATTITUDE_ETA = 0.5
PID_ETA = 0.3


class LMIError(ValueError):
    """The LMI is infeasible, the solver failed, or the solution fails its certificate."""


@dataclasses.dataclass(frozen=True)
class Certificate:
    """What was checked after the solve, in the original (unscaled) coordinates.

    - ``status``: the solver's status string; ``solve_time_s`` [s] wall time of the solve.
    - ``mu``: the optimal bound; ``mu_recomputed``: ``trace(Q X) + trace(Y)`` from the returned
      matrices.
    - ``lambda_min_X``: smallest eigenvalue of X (> 0 required).
    - ``vertex_decay_rates``: (r,) ``-max Re eig(A_i + B K_i)`` [1/s] (> eta required).
    - ``lyapunov_residuals``: (r,) ``lambda_max(He((A_i + B K_i) X) + 2 eta X)`` (<= 0 required).
    - ``schur_margin``: ``min_i lambda_min(Y - R^½ K_i X K_i' R^½)`` (>= -tol required).
    - ``eta``: the decay rate asked for [1/s]; ``ok``: all checks hold; ``failures``: which not.
    """

    status: str
    solve_time_s: float
    mu: float
    mu_recomputed: float
    lambda_min_X: float
    vertex_decay_rates: tuple[float, ...]
    lyapunov_residuals: tuple[float, ...]
    schur_margin: float
    eta: float
    ok: bool
    failures: tuple[str, ...]

    def to_dict(self) -> dict:
        """JSON-ready dict (floats and lists)."""
        d = dataclasses.asdict(self)
        d["vertex_decay_rates"] = list(self.vertex_decay_rates)
        d["lyapunov_residuals"] = list(self.lyapunov_residuals)
        d["failures"] = list(self.failures)
        return d


def attitude_vertex_models(
    params: UAVParams = UAVParams(), cfg: ControllerConfig = ControllerConfig()
) -> tuple[np.ndarray, np.ndarray]:
    """The 8 vertex models of eq. 26/29 for ``X_E`` (SPEC §6).

    The couplings ``a1 theta_dot psi_dot`` etc. are split symmetrically between the two rates,
    so A depends affinely on the premises and the vertices (Table 1's order) cover the box.

    **Returns:** ``A`` (8, 9, 9) [1/s], ``B`` (9, 3) [1/(kg m²)].
    """
    ixx, iyy, izz = float(params.Ixx), float(params.Iyy), float(params.Izz)
    a1, a2, a3 = (iyy - izz) / ixx, (izz - ixx) / iyy, (ixx - iyy) / izz
    base = np.zeros((9, 9))
    for j in range(3):
        base[2 * j, 2 * j + 1] = 1.0  # d e_j / dt = ė_j
        base[6 + j, 2 * j] = 1.0  # q̇_j = e_j
    mats = []
    for dphi, dtheta, dpsi in rule_vertices(cfg):
        a = base.copy()
        a[1, 3], a[1, 5] = 0.5 * a1 * dpsi, 0.5 * a1 * dtheta
        a[3, 1], a[3, 5] = 0.5 * a2 * dpsi, 0.5 * a2 * dphi
        a[5, 1], a[5, 3] = 0.5 * a3 * dtheta, 0.5 * a3 * dphi
        mats.append(a)
    b = np.zeros((9, 3))
    b[1, 0], b[3, 1], b[5, 2] = 1.0 / ixx, 1.0 / iyy, 1.0 / izz
    return np.stack(mats), b


def translational_error_model() -> tuple[np.ndarray, np.ndarray]:
    """``xi_dot = A_p xi + B_p a``: three double integrators with integral states (SPEC §6).

    State ``xi = [e_x, ė_x, e_y, ė_y, e_z, ė_z, ∫e_x, ∫e_y, ∫e_z]``, input the commanded
    acceleration deviation [m/s²]. **Returns:** ``A`` (1, 9, 9), ``B`` (9, 3).
    """
    a = np.zeros((9, 9))
    b = np.zeros((9, 3))
    for j in range(3):
        a[2 * j, 2 * j + 1] = 1.0
        a[6 + j, 2 * j] = 1.0
        b[2 * j + 1, j] = 1.0
    return a[None], b


def _sqrtm_psd(m: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(m)
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def _sym(m: np.ndarray) -> np.ndarray:
    return 0.5 * (m + m.T)


def _lmi_inputs(A, B, Q, R, eta, input_scale):
    """The LMI's data as float arrays and the input scaling ``d`` (m,), checked.
    **Raises:** ``ValueError`` naming the argument with a wrong shape or value."""
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    Q = np.asarray(Q, dtype=float)
    R = np.asarray(R, dtype=float)
    if A.ndim != 3 or A.shape[1] != A.shape[2]:
        raise ValueError(f"A must have shape (r, n, n), got {A.shape}")
    r, n, _ = A.shape
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"B must have shape ({n}, m), got {B.shape}")
    m = B.shape[1]
    if Q.shape != (n, n) or np.min(np.linalg.eigvalsh(_sym(Q))) < -1e-12:
        raise ValueError(f"Q must be a ({n}, {n}) positive semidefinite matrix")
    if R.shape != (m, m) or np.min(np.linalg.eigvalsh(_sym(R))) <= 0.0:
        raise ValueError(f"R must be a ({m}, {m}) positive definite matrix")
    if not (np.isfinite(eta) and eta >= 0.0):
        raise ValueError(f"eta (decay rate) must be finite and >= 0 [1/s], got {eta!r}")
    d = np.ones(m) if input_scale is None else np.asarray(input_scale, dtype=float)
    if d.shape != (m,) or np.any(d <= 0.0):
        raise ValueError(f"input_scale must be ({m},) positive, got {d}")
    return A, B, Q, R, d


def _certificate(A, B, R, K, x, y, q_half, eta, tol, status, solve_time, mu) -> Certificate:
    """The certificate of the gains ``K`` (r, m, n) with the LMI's ``X = x``, ``Y = y``,
    re-checked in the original coordinates: X ≻ 0, each vertex's decay rate above ``eta``
    and its Lyapunov residual ≤ 0, the Schur complement ≥ 0 (to ``tol`` of the scale)."""
    r = A.shape[0]
    r_half_orig = _sqrtm_psd(_sym(R))
    lam_x = float(np.min(np.linalg.eigvalsh(x)))
    decay, resid, schur = [], [], []
    for i in range(r):
        acl = A[i] + B @ K[i]
        decay.append(float(-np.max(np.linalg.eigvals(acl).real)))
        resid.append(float(np.max(np.linalg.eigvalsh(_sym(acl @ x + x @ acl.T) + 2.0 * eta * x))))
        rk = r_half_orig @ K[i]
        schur.append(float(np.min(np.linalg.eigvalsh(y - _sym(rk @ x @ rk.T)))))
    mu_re = float(np.trace(q_half @ x @ q_half) + np.trace(y))
    scale = max(1.0, float(np.max(np.abs(x))), float(np.max(np.abs(y))))
    failures = []
    if not lam_x > 0.0:
        failures.append(f"lambda_min(X) = {lam_x:.3g} is not > 0")
    for i, (dr, res) in enumerate(zip(decay, resid, strict=True)):
        if not dr > eta:
            failures.append(f"vertex {i + 1}: decay rate {dr:.4g} is not > eta = {eta}")
        if not res <= tol * scale:
            failures.append(f"vertex {i + 1}: Lyapunov residual {res:.3g} is not <= 0")
    if not min(schur) >= -tol * scale:
        failures.append(f"Schur complement margin {min(schur):.3g} < 0")
    if not np.all(np.isfinite(K)):
        failures.append("non-finite gains")
    return Certificate(
        status=status,
        solve_time_s=solve_time,
        mu=mu,
        mu_recomputed=mu_re,
        lambda_min_X=lam_x,
        vertex_decay_rates=tuple(decay),
        lyapunov_residuals=tuple(resid),
        schur_margin=float(min(schur)),
        eta=float(eta),
        ok=not failures,
        failures=tuple(failures),
    )


def solve_pdc_lmi(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    eta: float,
    *,
    input_scale: np.ndarray | None = None,
    eps: float = 1e-6,
    homogeneous: bool = False,
    check: bool = True,
    tol: float = 1e-7,
) -> tuple[np.ndarray, Certificate]:
    """Solve the corrected eq. 30 for vertex models ``A`` (r, n, n) with common ``B`` (n, m).

    **Arguments:**

    - ``Q`` (n, n) >= 0, ``R`` (m, m) > 0: LQ weights; ``eta`` >= 0: decay rate [1/s].
    - ``input_scale``: (m,) diagonal ``D`` of the input scaling ``u = D ũ`` (improves the
      conditioning; the gains returned are for the unscaled ``u``). ``None``: no scaling.
    - ``eps``: lower bound on X's eigenvalues.
    - ``homogeneous``: solve the paper's printed eq. 30 (without ``+I``); it collapses to
      ``mu ≈ 0`` and is only for the check that shows so.
    - ``check``: raise :class:`LMIError` when the certificate fails.

    **Returns:** ``K`` (r, m, n) with ``u = K_i x``, and the :class:`Certificate`.

    **Raises:** ``ValueError`` for wrong shapes or values; :class:`LMIError` when infeasible
    or when the certificate fails (with ``check=True``).
    """
    import cvxpy as cp

    A, B, Q, R, d = _lmi_inputs(A, B, Q, R, eta, input_scale)
    r, n, _ = A.shape
    m = B.shape[1]
    b_s = B * d[None, :]
    r_s = _sym(d[:, None] * R * d[None, :])
    r_half = _sqrtm_psd(r_s)
    q_half = _sqrtm_psd(_sym(Q))

    X = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m, m), symmetric=True)
    W = [cp.Variable((m, n)) for _ in range(r)]
    mu = cp.Variable()
    cons = [X >> eps * np.eye(n)]
    for i in range(r):
        ax_bw = A[i] @ X + b_s @ W[i]
        lyap = ax_bw + ax_bw.T + 2.0 * eta * X
        if not homogeneous:
            lyap = lyap + np.eye(n)
        cons.append(lyap << 0)
        cons.append(cp.bmat([[Y, r_half @ W[i]], [(r_half @ W[i]).T, X]]) >> 0)
    cons.append(cp.trace(q_half @ X @ q_half) + cp.trace(Y) <= mu)
    prob = cp.Problem(cp.Minimize(mu), cons)
    t0 = time.perf_counter()
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.error.SolverError as exc:  # numerical breakdown, e.g. an absurd eta
        raise LMIError(f"LMI solver failed: {exc}") from exc
    solve_time = time.perf_counter() - t0
    status = str(prob.status)
    if status not in ("optimal", "optimal_inaccurate") or X.value is None:
        raise LMIError(f"LMI is {status}: no gains for eta = {eta} (try a smaller decay rate)")

    x = _sym(X.value)
    y = _sym(Y.value)
    x_inv = np.linalg.inv(x)
    K = np.stack([d[:, None] * (W[i].value @ x_inv) for i in range(r)])

    cert = _certificate(A, B, R, K, x, y, q_half, eta, tol, status, solve_time, float(mu.value))
    failures = cert.failures
    if check and failures:
        raise LMIError("LMI solution fails its certificate: " + "; ".join(failures))
    return K, cert


def synthesize_attitude_gains(
    params: UAVParams = UAVParams(),
    cfg: ControllerConfig = ControllerConfig(),
    *,
    eta: float = ATTITUDE_ETA,
    R: np.ndarray | None = None,
    Q: np.ndarray | None = None,
) -> tuple[np.ndarray, Certificate]:
    """PDC attitude gains ``K_ts`` (8, 3, 9) for the 8 vertices (SPEC §6 defaults).

    Inputs are scaled by the inertias (``D = diag(Ixx, Iyy, Izz)``) so that Clarabel
    reports ``optimal`` (SPEC §6). ``R`` (3, 3) [1/(N m)²]: default SPEC §6's
    ``ATTITUDE_R`` for the paper's inertia ``D₀``, and ``S R S`` with ``S = D₀ / D`` for
    another airframe (``docs/vehicles.md``): SPEC's weight is on the paper airframe's
    torques, and weighting the angular accelerations ``τ / I`` instead designs the same
    attitude dynamics for any inertia (a 50 kg sprayer's torques are ~300× the paper's).
    For the paper's inertia ``S = I`` exactly.
    """
    A, B = attitude_vertex_models(params, cfg)
    D = np.array([float(params.Ixx), float(params.Iyy), float(params.Izz)])
    if R is None:
        p0 = UAVParams()
        S = np.array([float(p0.Ixx), float(p0.Iyy), float(p0.Izz)]) / D
        R = S[:, None] * ATTITUDE_R * S[None, :]
    return solve_pdc_lmi(A, B, np.eye(9) if Q is None else Q, R, eta, input_scale=D)


def synthesize_pid_gains(
    *, eta: float = PID_ETA, R: np.ndarray | None = None, Q: np.ndarray | None = None
) -> tuple[np.ndarray, Certificate]:
    """Seed ``K_pid`` (3, 9) from the translational error model.

    SPEC §6 defaults: R = I3, Q = I9, eta = 0.3 [1/s].
    """
    A, B = translational_error_model()
    K, cert = solve_pdc_lmi(A, B, np.eye(9) if Q is None else Q, np.eye(3) if R is None else R, eta)
    return K[0], cert


def synthesize(
    params: UAVParams = UAVParams(),
    cfg: ControllerConfig = ControllerConfig(),
    *,
    eta: float = ATTITUDE_ETA,
    pid_eta: float = PID_ETA,
) -> tuple[Gains, dict[str, Certificate]]:
    """Both gain sets with their certificates: ``(Gains, {"attitude": ..., "pid": ...})``."""
    k_ts, cert_att = synthesize_attitude_gains(params, cfg, eta=eta)
    k_pid, cert_pid = synthesize_pid_gains(eta=pid_eta)
    return Gains(K_pid=k_pid, K_ts=k_ts), {"attitude": cert_att, "pid": cert_pid}
