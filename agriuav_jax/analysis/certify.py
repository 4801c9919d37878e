"""A certificate of the whole closed loop over a mass range: decay rates, a common Lyapunov
matrix and stability margins at the plant input.

For each of N masses spanning the range (both ends included), :mod:`agriuav_jax.analysis.linearize`
gives the exact discrete-time closed loop of the simulator over one hyperperiod T_h at its
hover trim. From its transition matrix A(m):

- **decay**: spectral radius ρ, decay rate ``−ln ρ / T_h`` [1/s], the slowest mode's
  frequency [Hz] and the states that dominate it;
- **robust quadratic stability**: a common Lyapunov matrix P ≻ 0 with
  ``A(m)ᵀ P A(m) ⪯ γ² P``, γ = exp(−η T_h), for the two end-point models (an LMI, cvxpy +
  Clarabel), then checked at every mass of the grid;
- **margins with the loop broken at the plant input** (the wrench channels U1, τx, τy, τz),
  from the loop lifted over the hyperperiod
  (:func:`agriuav_jax.analysis.linearize.lifted_sensitivity`,
  :mod:`agriuav_jax.analysis.margins`), exact for the periodic multi-rate loop: per channel the
  classical gain margins (the real factors on the channel that bring ρ to 1), the phase
  margin (the unit complex factors), the delay margin (whole updates of extra delay) and
  the loop-at-a-time disk margin (repeated-scalar disk). Where every loop runs at every
  step (a time-invariant loop at dt) the disk margins are python-control's
  ``disk_margins``, loop-at-a-time and multi-loop (the lifted ones equal them there); for
  a multi-rate loop the multi-loop disk margin is a certified lower bound
  (:func:`agriuav_jax.analysis.margins.multi_loop_disk_margin`).

``certified`` is true when every requirement holds (:class:`Requirements`).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math

import jax.numpy as jnp
import numpy as np
from threadpoolctl import threadpool_limits

from ..dynamics import mixer_matrix
from ..field.conditions import IDEAL, Conditions, conditions_to_dict
from ..flight.laws import Gains
from ..params import UAVParams
from . import linearize as lin
from . import margins

__all__ = ["Requirements", "certify", "certify_work", "common_lyapunov", "common_p", "OMEGA"]

#: Frequency grid of the disk margins [rad/s] (up to the Nyquist frequency of 1 ms).
OMEGA = np.logspace(-2, math.log10(math.pi / 1e-3) - 1e-3, 400)


@dataclasses.dataclass(frozen=True)
class Requirements:
    """What ``certified`` requires (issue 9 defaults).

    - ``min_decay_rate`` [1/s]: at every mass (0.1: e-folding ≤ 10 s).
    - ``min_gain_margin_db`` [dB]: loop-at-a-time disk gain margin at every mass (6 dB:
      disk α ≥ 0.667, ±36.9°), lifted over the hyperperiod where the loop is multi-rate.
    - ``lyapunov``: require a common Lyapunov matrix for the end points, holding on the grid.
    """

    min_decay_rate: float = 0.1
    min_gain_margin_db: float = 6.0
    lyapunov: bool = True


def _loop_transfer(loop, z, mass, gains, params, channels):
    """State-space (A, B, C) of the loop broken at ``channels``: input the plant's wrench on
    them, output the controllers' wanted wrench on them (one step, time-invariant)."""
    brk = np.zeros(4)
    brk[list(channels)] = 1.0
    M = np.asarray(mixer_matrix(params))
    idx, speeds = lin.next_speeds(loop, z, mass, gains)
    offset = lin.trim_wrench(loop, z, mass, gains, params)
    A = np.asarray(lin.jacobian(loop, z, mass, gains, jnp.ones(4), brk, offset))
    B = np.asarray(lin.input_matrix(loop, z, mass, gains, brk, offset))[:, list(channels)]
    J = np.asarray(lin.jacobian(loop, z, mass, gains))
    # u = M s'², s' the speeds the step commands: C = 2 M diag(s') ∂s'/∂z (loop closed)
    C = (2.0 * M * speeds[None, :]) @ J[idx, :]
    return A, B, C[list(channels), :]


def _python_control_disk(loop, z, mass, gains, params, dt):
    """Loop-at-a-time and multi-loop disk margins of a single-rate loop (python-control)."""
    import control as ct

    per_loop = []
    for j in range(4):
        A, B, C = _loop_transfer(loop, z, mass, gains, params, [j])
        L = ct.ss(A, B, -C, np.zeros((1, 1)), dt)  # negative feedback: u_p = -L(-u)
        dm, dgm, dpm = ct.disk_margins(L, OMEGA)
        _, dgm_w, _ = ct.disk_margins(L, OMEGA, returnall=True)
        per_loop.append(
            {
                "disk_margin": float(dm),
                "disk_gain_margin_db": float(dgm),
                "disk_phase_margin_deg": float(dpm),
                "disk_gain_margin_db_vs_omega": np.asarray(dgm_w, float).tolist(),
            }
        )
    multi = None
    try:
        A, B, C = _loop_transfer(loop, z, mass, gains, params, [0, 1, 2, 3])
        L = ct.ss(A, B, -C, np.zeros((4, 4)), dt)
        dm, dgm, dpm = ct.disk_margins(L, OMEGA)
        multi = {
            "disk_margin": float(dm),
            "disk_gain_margin_db": float(dgm),
            "disk_phase_margin_deg": float(dpm),
        }
    except ct.ControlMIMONotImplemented:  # slycot missing: loop-at-a-time only
        multi = None
    return per_loop, multi


def _finite(x):
    return float(x) if math.isfinite(x) else None


def _margins(loop, z, mass, gains, params, dt) -> dict:
    """Every margin at the plant input of the stable loop at trim ``z`` (lifted)."""
    A, B, C, D = lin.lifted_sensitivity(loop, z, mass, gains)
    N = B.shape[1] // 4
    update_s = loop.period / N
    single_rate = N == 1 and loop.steps == 1
    omega = OMEGA if single_rate else margins.frequency_grid(loop.period)
    loops, rho_curves = {}, []
    for j, ch in enumerate(lin.CHANNELS):
        sl = slice(j * N, (j + 1) * N)
        G = margins.broken_loop(A, B[:, sl], C[sl], D[sl, sl])
        lo, hi = margins.gain_margins(G)
        row = {
            "gain_margins_db": [20 * math.log10(lo), 20 * math.log10(hi)],
            "phase_margin_deg": _finite(margins.phase_margin(G)),
            "delay_margin_s": margins.delay_margin(G, update_s),
        }
        if not single_rate:
            alpha, alpha_w, w_worst = margins.disk_margin(
                A, B[:, sl], C[sl], D[sl, sl], loop.period, omega
            )
            gm_db, pm_deg = margins.disk_gain_phase(alpha)
            rho_curves.append(1.0 / alpha_w)
            row.update(
                disk_margin=alpha,
                disk_gain_margin_db=gm_db,
                disk_phase_margin_deg=pm_deg,
                worst_omega_rad_s=w_worst,
                disk_gain_margin_db_vs_omega=[margins.disk_gain_phase(a)[0] for a in alpha_w],
            )
        loops[ch] = row
    if single_rate:
        per_loop, multi = _python_control_disk(loop, z, mass, gains, params, dt)
        for ch, d in zip(lin.CHANNELS, per_loop, strict=True):
            loops[ch].update(d)
        if multi is not None:
            multi["method"] = "python-control disk_margins (SLICOT ab13md)"
    else:
        alpha, _, w_worst = margins.multi_loop_disk_margin(
            A, B, C, D, loop.period, 4, omega, lower=np.max(rho_curves, axis=0)
        )
        gm_db, pm_deg = margins.disk_gain_phase(alpha)
        multi = {
            "disk_margin": alpha,
            "disk_gain_margin_db": gm_db,
            "disk_phase_margin_deg": pm_deg,
            "worst_omega_rad_s": w_worst,
            "method": "lower bound: 1 / max over the grid of inf_D sigma_max(D (S - I/2) D^-1), "
            "D one scale per channel (lifted repeated scalars)",
        }
    return {"loops": loops, "multi_loop": multi, "lifted_updates": N, "omega": omega}


#: Windows [s] tried, shortest first, for the common Lyapunov matrix (whole hyperperiods).
LYAPUNOV_WINDOWS = (1.0, 2.0, 5.0, 10.0)


def _lmi_value(A, P, gamma) -> float:
    """Largest eigenvalue of ``Aᵀ P A − γ² P`` relative to P's scale (negative: it holds)."""
    M = A.T @ P @ A - gamma**2 * P
    return float(np.max(np.linalg.eigvalsh(0.5 * (M + M.T)))) / float(np.max(np.linalg.eigvalsh(P)))


def _solve_lmi(Bs: list[np.ndarray], gamma: float) -> tuple[str, np.ndarray | None]:
    """min trace P over P ⪰ I with ``Bᵀ P B ⪯ γ² P`` (strictly, by 1e-8) for every B in
    ``Bs`` (cvxpy + Clarabel, in balanced coordinates). **Returns:** ``(status, P)``."""
    import cvxpy as cp
    import scipy.linalg

    _, (scale, _) = scipy.linalg.matrix_balance(Bs[0], permute=False, separate=True)
    T, Ti = np.diag(scale), np.diag(1.0 / scale)
    Cs = [Ti @ B @ T for B in Bs]
    n = Bs[0].shape[0]
    P = cp.Variable((n, n), symmetric=True)
    cons = [P >> np.eye(n)]
    for A in Cs:
        M = A.T @ P @ A - gamma**2 * P
        cons.append(0.5 * (M + M.T) << -1e-8 * np.eye(n))
    prob = cp.Problem(cp.Minimize(cp.trace(P)), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.SolverError:
        return "solver_error", None
    if prob.status not in ("optimal", "optimal_inaccurate") or P.value is None:
        return str(prob.status), None
    return str(prob.status), Ti.T @ P.value @ Ti  # back to the original coordinates


def _components(Bs: list[np.ndarray]) -> list[tuple[np.ndarray, int]]:
    """The strongly connected components of the states of ``Bs`` (an edge j → i where some
    B has ``B[i, j] ≠ 0``: state j feeds state i), each with its level: the longest chain of
    components it feeds (0: it feeds no other component)."""
    import scipy.sparse
    import scipy.sparse.csgraph

    feeds = (sum(np.abs(B) for B in Bs) > 1e-12).T  # feeds[j, i]: j feeds i
    k, label = scipy.sparse.csgraph.connected_components(
        scipy.sparse.csr_array(feeds), directed=True, connection="strong"
    )
    down = [set() for _ in range(k)]
    for j, i in zip(*np.nonzero(feeds), strict=True):
        if label[j] != label[i]:
            down[label[j]].add(label[i])
    level: dict[int, int] = {}

    def depth(c):
        if c not in level:
            level[c] = 1 + max((depth(d) for d in down[c]), default=-1)
        return level[c]

    return [(np.flatnonzero(label == c), depth(c)) for c in range(k)]


def _lyapunov(As: list[np.ndarray], gamma: float) -> tuple[str, np.ndarray | None, np.ndarray]:
    """A common P ≻ 0 with Aᵀ P A ⪯ γ² P for every A in ``As``, on the states that influence
    the future. **Returns:** ``(status, P, keep)``: P on the states ``keep`` (None when the
    LMI has no solution).

    Held values that the next step overwrites have zero columns: they influence nothing, the
    other states evolve on their own (``x_k' = A_kk x_k``) and the held ones follow as a
    function of them, so a Lyapunov function of the kept block proves the whole loop stable.

    Where the kept states split into several strongly connected components (under
    ``field`` the position estimator's covariance: a Riccati recursion that no vehicle
    state feeds), the matrices are block-triangular: a component's LMI is solved on its own
    diagonal blocks (each is necessary: a common P of the whole restricts to one of each
    component) and P is composed as ``diag(t^level P_c)``, a component that feeds others
    weighted above them, with t the first of 10, 10², … that makes the whole LMI hold at
    every A (then checked, as every P is). Where no t does although every component's P
    holds for it, the whole LMI is solved; where a component's own P fails (the solver's
    ``optimal_inaccurate``), the composed P is returned, and fails the check."""
    keep = np.flatnonzero(sum(np.abs(A).sum(axis=0) for A in As) > 1e-12)
    Bs = [A[np.ix_(keep, keep)] for A in As]
    parts = _components(Bs)
    if len(parts) > 1:
        found, statuses = [], []
        for idx, lvl in parts:
            status, P = _solve_lmi([B[np.ix_(idx, idx)] for B in Bs], gamma)
            if P is None:
                return status, None, keep
            found.append((idx, lvl, P / np.max(np.linalg.eigvalsh(P))))
            statuses.append(status)
        inexact = [x for x in statuses if x != "optimal"]
        status = inexact[0] if inexact else "optimal"
        for t in 10.0 ** np.arange(1, 13):
            P = np.zeros((keep.size, keep.size))
            for idx, lvl, Pc in found:
                P[np.ix_(idx, idx)] = t**lvl * Pc
            if all(_lmi_value(B, P, gamma) < 0.0 for B in Bs):
                return status, P, keep
        own = all(
            _lmi_value(B[np.ix_(idx, idx)], Pc, gamma) < 0.0 for idx, _, Pc in found for B in Bs
        )
        if not own:  # a component's own P fails (an inaccurate solve): so does any composition
            return status, P, keep
    status, P = _solve_lmi(Bs, gamma)
    return status, P, keep


def _holds(A: np.ndarray, P: np.ndarray, keep: np.ndarray, gamma: float) -> bool:
    """Whether the kept-states P proves A: A's other columns are zero, and the LMI holds on
    the kept block."""
    rest = np.setdiff1d(np.arange(A.shape[0]), keep)
    if rest.size and np.max(np.abs(A[:, rest])) > 1e-12:
        return False
    return _lmi_value(A[np.ix_(keep, keep)], P, gamma) < 0.0


def _no_common_p(Bs: list[np.ndarray], gamma: float, length: int = 3) -> bool:
    """A proof that no P ≻ 0 has ``Bᵀ P B ⪯ γ² P`` for every B in ``Bs``, without solving
    the LMI: a product M of k ≤ ``length`` of them with ρ(M) > γᵏ (such a P would give
    ``Mᵀ P M ⪯ γ²ᵏ P``, so ρ(M) ≤ γᵏ). False: no proof (the LMI may still be infeasible)."""
    import itertools

    for k in range(1, length + 1):
        for word in itertools.product(range(len(Bs)), repeat=k):
            M = Bs[word[0]]
            for i in word[1:]:
                M = Bs[i] @ M
            if float(np.max(np.abs(np.linalg.eigvals(M)))) > gamma**k * (1.0 + 1e-9):
                return True
    return False


def _lyapunov_equation_p(Aw: list[np.ndarray], gamma: float):
    """A common P from discrete Lyapunov equations, no SDP (issue 32 §1): ``P`` with
    ``Cᵀ P C − γ² P = −I`` (balanced coordinates, scipy's Bartels–Stewart solver) for C
    the centre mass's matrix, the grid's average, each end, and the sum of every grid
    matrix's own P (each scaled to unit trace); the first candidate that the same
    eigenvalue check as an SDP's P (:func:`_holds`) accepts at every matrix of ``Aw``.
    O(n³) per candidate, where the SDP has n(n+1)/2 variables.

    **Returns:** ``(name, P, keep)`` (P on the states ``keep`` that influence the future,
    as :func:`_lyapunov`'s), or None when no candidate holds."""
    import scipy.linalg

    keep = np.flatnonzero(sum(np.abs(A).sum(axis=0) for A in Aw) > 1e-12)
    Bs = [A[np.ix_(keep, keep)] for A in Aw]
    _, (scale, _) = scipy.linalg.matrix_balance(Bs[len(Bs) // 2], permute=False, separate=True)
    T, Ti = np.diag(scale), np.diag(1.0 / scale)
    eye = np.eye(keep.size)

    def solve(C):
        if not float(np.max(np.abs(np.linalg.eigvals(C)))) < gamma:
            return None  # C itself does not decay at the rate: no P for it
        C = Ti @ C @ T
        X = scipy.linalg.solve_discrete_lyapunov(C.T / gamma, eye)
        X = Ti.T @ (0.5 * (X + X.T)) @ Ti  # back to the original coordinates
        return X / np.trace(X) if np.all(np.isfinite(X)) else None

    own = [solve(B) for B in Bs]
    candidates = {
        "centre": own[len(Bs) // 2],
        "average": solve(sum(Bs) / len(Bs)),
        "first end": own[0],
        "last end": own[-1],
        "sum over the grid": None if any(X is None for X in own) else sum(own),
    }
    for name, P in candidates.items():
        if P is None or not float(np.min(np.linalg.eigvalsh(P))) > 0.0:
            continue
        if all(_holds(A, P, keep, gamma) for A in Aw):
            return name, P, keep
    return None


def common_p(Aw: list[np.ndarray], gamma: float):
    """A P ≻ 0 with ``Aᵀ P A ⪯ γ² P`` for every window matrix of ``Aw`` (a mass grid, its ends
    first and last): the Lyapunov equations' candidates first
    (:func:`_lyapunov_equation_p`), then the SDP on the end points (:func:`_lyapunov`).
    Whatever finds P, :func:`_holds` checks it at every matrix.

    **Returns:** ``(status, P, keep, holds_on_grid)``; status ``"lyapunov equation
    (NAME)"`` for a candidate, the SDP's status otherwise; P None (and ``holds_on_grid``
    None) when none is found: proven impossible by a growing product
    (:func:`_no_common_p`, status ``"infeasible"``) or not found by the SDP."""
    if _no_common_p([Aw[0], Aw[-1]], gamma):
        return "infeasible", None, None, None
    cheap = _lyapunov_equation_p(Aw, gamma)
    if cheap is not None:
        name, P, keep = cheap
        return f"lyapunov equation ({name})", P, keep, True
    status, P, keep = _lyapunov([Aw[0], Aw[-1]], gamma)
    if P is None:
        return status, None, keep, None
    return status, P, keep, all(_holds(A, P, keep, gamma) for A in Aw)


def common_lyapunov(
    As: list[np.ndarray], period: float, decay_rate: float, progress=None, shortest=False
) -> dict:
    """A common quadratic Lyapunov function for the hyperperiod matrices ``As`` of a mass
    grid (its ends first and last), decaying at ``decay_rate`` [1/s], over a window of
    :data:`LYAPUNOV_WINDOWS`.

    A common quadratic Lyapunov function of the per-step models does not exist even for the
    LMI seed gains (their two end-point models differ too much; tested). Over a window of
    W seconds it does: P with (A^N)ᵀ P A^N ⪯ e^{-2 η W} P for the end points, N = W / T_h,
    so every W seconds the state's P-norm shrinks by e^{-η W} whichever mass (of the end
    points; then checked at every grid mass).

    Cheapest first (issue 32 §1): a grid mass that decays slower than η has no such P at any
    window (ρ(A) ≤ γ is necessary), so none is looked for. Then the Lyapunov equations'
    candidates (:func:`_lyapunov_equation_p`, milliseconds) at every window, shortest
    first; only when none holds, each window in turn with the SDP (:func:`common_p`). A
    window whose end-point models have a product that grows faster than γ per model
    (:func:`_no_common_p`) is infeasible without solving the LMI (the windows too short
    for the slowest interaction between the end points; under ``field`` the 1 s window).
    ``shortest=True`` reports the shortest window that has a P (each window's candidates
    and then its SDP before the next window: the SDPs of the short windows are paid even
    where a longer window's candidate holds).

    **Returns:** ``{"status", "decay_rate", "window_s", "holds_on_grid"}`` (``window_s``
    None when no window works). ``progress(label)``, when given, is called after each
    window tried, at most twice per window.
    """
    lyap = {
        "status": "infeasible",
        "decay_rate": decay_rate,
        "window_s": None,
        "holds_on_grid": None,
    }
    tick = progress or (lambda label: None)
    step_gamma = math.exp(-decay_rate * period)
    slow = [i for i, A in enumerate(As) if np.max(np.abs(np.linalg.eigvals(A))) >= step_gamma]
    if slow:
        lyap["status"] = f"infeasible: grid mass {slow[0]} decays slower than {decay_rate:g} /s"
        return lyap
    windows = []
    for window in LYAPUNOV_WINDOWS:
        n_win = max(1, round(window / period))
        gamma = math.exp(-decay_rate * n_win * period)
        windows.append((n_win, gamma, [np.linalg.matrix_power(A, n_win) for A in As]))
    if not shortest:
        for n_win, gamma, Aw in windows:
            tick(f"Lyapunov {n_win * period:g} s window, Lyapunov equations")
            if _no_common_p([Aw[0], Aw[-1]], gamma):
                continue
            cheap = _lyapunov_equation_p(Aw, gamma)
            if cheap is not None:
                return {
                    **lyap,
                    "status": f"lyapunov equation ({cheap[0]})",
                    "window_s": n_win * period,
                    "holds_on_grid": True,
                }
    for n_win, gamma, Aw in windows:
        status, P, _, holds = common_p(Aw, gamma)
        tick(f"Lyapunov {n_win * period:g} s window")
        if P is None:
            continue
        lyap = {**lyap, "status": status, "window_s": n_win * period, "holds_on_grid": bool(holds)}
        if holds:
            break
    return lyap


def certify(
    gains: Gains,
    *,
    conditions: Conditions = IDEAL,
    mass_range: tuple[float, float] = (1.121, 3.0),
    n_masses: int = 9,
    params: UAVParams = UAVParams(),
    requirements: Requirements = Requirements(),
    dt: float = 1e-3,
    progress=None,
) -> dict:
    """Certify the closed loop of ``gains`` under ``conditions`` hovering at every mass of
    ``mass_range`` [kg] (``n_masses`` ≥ 2 points, both ends included).

    **Returns:** the report (``docs/tuning.md`` "certify"): ``certified``, ``masses``,
    ``spectral_radius``, ``decay_rate`` [1/s], ``slowest_mode`` (frequency [Hz], dominant
    states), ``gain_margins_db`` (per mass and channel, lower and upper), disk margins
    (``disk_gain_margin_db``, ``disk_phase_margin_deg``: per mass the smallest over the
    loops, lifted for multi-rate loops; ``None`` where the loop is unstable),
    ``delay_margin_s``, ``lyapunov`` and
    ``requirements`` with each one's value and pass/fail. Without
    ``requirements.lyapunov`` no LMI is solved and ``lyapunov["status"]`` is
    ``"not asked"``.

    ``progress(label)``, when given, is called after each unit of work: a mass's trim and
    linearisation, a mass's margins, a Lyapunov window tried; :func:`certify_work` counts
    them at most (the windows stop at the first that holds).

    **Raises:** ``ValueError`` for a bad range or grid.
    """
    lo, hi = mass_range
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
        raise ValueError(f"mass_range must satisfy 0 < lo < hi [kg], got {mass_range}")
    if not (isinstance(n_masses, int) and n_masses >= 2):
        raise ValueError(f"n_masses must be an integer >= 2, got {n_masses!r}")
    loop = lin.closed_loop(conditions=conditions, params=params, dt=dt, gains=gains)
    masses = np.linspace(lo, hi, n_masses)
    with threadpool_limits(1, "blas"):  # small matrices: one BLAS thread each, a thread per core
        rows, As, omega = _per_mass(loop, masses, gains, params, dt, progress)
        if requirements.lyapunov:
            lyap = common_lyapunov(As, loop.period, requirements.min_decay_rate, progress)
        else:  # not asked for: no LMI solved
            lyap = {
                "status": "not asked",
                "decay_rate": requirements.min_decay_rate,
                "window_s": None,
                "holds_on_grid": None,
            }
    return _report(rows, lyap, loop, conditions, requirements, omega)


def certify_work(n_masses: int, requirements: Requirements = Requirements()) -> int:
    """The most ``progress`` calls :func:`certify` makes: ``2 n_masses`` (a trim and the
    margins per mass) plus two per Lyapunov window when the matrix is asked for (its
    Lyapunov equations, then its SDP where they fail)."""
    return 2 * n_masses + (2 * len(LYAPUNOV_WINDOWS) if requirements.lyapunov else 0)


def _per_mass(
    loop, masses, gains, params, dt, progress=None
) -> tuple[list[dict], list[np.ndarray], object]:
    """Each mass's trim, hyperperiod matrix, decay and (where stable) margins: the trims and
    linearisations in JAX one after the other, the margins (NumPy, LAPACK: they release
    the GIL) on a thread per core. **Returns:** ``(rows, As, omega)``."""
    tick = progress or (lambda label: None)
    rows, As, trims, omega = [], [], [], None
    for m in masses:
        z, res = lin.trim(loop, float(m), gains)
        A = np.asarray(lin.jacobian(loop, z, float(m), gains))
        As.append(A)
        trims.append(z)
        lam, vec = np.linalg.eig(A)
        i = int(np.argmax(np.abs(lam)))
        rho = float(np.abs(lam[i]))
        v = np.abs(vec[:, i])
        dominant = [loop.names[k] for k in np.argsort(-v)[:3]]
        row = {
            "mass": float(m),
            "trim_residual": float(res),
            "spectral_radius": rho,
            "decay_rate": -math.log(rho) / loop.period,
            "slowest_mode_hz": abs(float(np.angle(lam[i]))) / (2 * math.pi * loop.period),
            "slowest_mode_states": dominant,
            "gain_margins_db": {ch: [None, None] for ch in lin.CHANNELS},
        }
        rows.append(row)
        tick(f"trim {m:.4g} kg")
    stable = [i for i, r in enumerate(rows) if r["spectral_radius"] < 1.0]
    for r in rows:
        if r["spectral_radius"] >= 1.0:
            tick(f"unstable at {r['mass']:.4g} kg: no margins")
    with concurrent.futures.ThreadPoolExecutor(margins.threads_for(len(stable))) as pool:
        found = pool.map(
            lambda i: _margins(loop, trims[i], rows[i]["mass"], gains, params, dt), stable
        )
        for i, mg in zip(stable, found, strict=True):
            omega = mg.pop("omega")
            rows[i]["gain_margins_db"] = {ch: d["gain_margins_db"] for ch, d in mg["loops"].items()}
            rows[i]["disk_margins"] = mg
            tick(f"margins {rows[i]['mass']:.4g} kg")
    return rows, As, omega


def _report(rows, lyap, loop, conditions, requirements, omega) -> dict:
    """The certificate's report from the per-mass rows and the Lyapunov result."""
    status = lyap["status"]
    holds = lyap["holds_on_grid"]

    def smallest_margin(r):
        if "disk_margins" not in r:
            return None  # unstable: no margin
        return min(x["disk_gain_margin_db"] for x in r["disk_margins"]["loops"].values())

    decay = [r["decay_rate"] for r in rows]
    margin = [smallest_margin(r) for r in rows]
    req = {
        "decay_rate": {
            "required": requirements.min_decay_rate,
            "value": min(decay),
            "pass": min(decay) >= requirements.min_decay_rate,
        },
        "gain_margin_db": {
            "required": requirements.min_gain_margin_db,
            "kind": "disk, loop-at-a-time"
            + ("" if loop.steps == 1 else ", lifted over the hyperperiod (multi-rate loop)"),
            "value": None if None in margin else min(margin),
            "pass": None not in margin and min(margin) >= requirements.min_gain_margin_db,
        },
    }
    if requirements.lyapunov:
        if lyap["window_s"] is None:
            text = f"none found for the end points ({status})"
        else:
            grid = "holds" if holds else "fails"
            text = (
                f"found for the end points over {lyap['window_s']:g} s windows, {grid} on the grid"
            )
        req["lyapunov"] = {"required": True, "value": text, "pass": bool(holds)}
    disk = [r.get("disk_margins") for r in rows]
    return {
        "certified": all(v["pass"] for v in req.values()),
        "conditions": conditions_to_dict(conditions),
        "hyperperiod_s": loop.period,
        "masses": [r["mass"] for r in rows],
        "spectral_radius": [r["spectral_radius"] for r in rows],
        "decay_rate": decay,
        "disk_gain_margin_db": [
            None if d is None else min(x["disk_gain_margin_db"] for x in d["loops"].values())
            for d in disk
        ],
        "disk_phase_margin_deg": [
            None if d is None else min(x["disk_phase_margin_deg"] for x in d["loops"].values())
            for d in disk
        ],
        "multi_loop_disk_gain_margin_db": [
            None if d is None or d["multi_loop"] is None else d["multi_loop"]["disk_gain_margin_db"]
            for d in disk
        ],
        "delay_margin_s": [
            None if d is None else min(x["delay_margin_s"] for x in d["loops"].values())
            for d in disk
        ],
        "lyapunov": lyap,
        "requirements": req,
        "per_mass": rows,
        "omega_rad_s": None if omega is None else np.asarray(omega).tolist(),
    }
