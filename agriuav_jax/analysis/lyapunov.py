"""The common Lyapunov matrix of a mass grid's hyperperiod matrices: robust quadratic
stability over a window (issue 9; docs/certificate.md, "The Lyapunov requirement").

For the transition matrices ``A(m)`` of the closed loop over one hyperperiod T_h at N
masses, a P ≻ 0 with ``(A^N)ᵀ P A^N ⪯ γ² P``, γ = exp(−η W), over a window of W seconds
(:data:`LYAPUNOV_WINDOWS`). Cheapest first: a necessary condition (each matrix decays at
the rate), a proof of infeasibility from a growing product (:func:`_no_common_p`), P from
discrete Lyapunov equations (:func:`_lyapunov_equation_p`, issue 32 §1), and only then the
SDP (cvxpy + Clarabel) on the end points, per strongly connected component of the states
(:func:`_lyapunov`). Whatever finds P, one eigenvalue check (:func:`_holds`) accepts it at
every matrix. Pure NumPy/SciPy; the matrices come from
:mod:`agriuav_jax.analysis.linearize`.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["LYAPUNOV_WINDOWS", "common_lyapunov", "common_p", "parameter_dependent_p"]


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
        try:
            X = scipy.linalg.solve_discrete_lyapunov(C.T / gamma, eye)
        except (np.linalg.LinAlgError, ValueError):  # a singular Schur system: no candidate
            return None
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


def common_p(Aw: list[np.ndarray], gamma: float, *, sdp: bool = True, tried: bool = False):
    """A P ≻ 0 with ``Aᵀ P A ⪯ γ² P`` for every window matrix of ``Aw`` (a mass grid, its ends
    first and last): the Lyapunov equations' candidates first
    (:func:`_lyapunov_equation_p`), then the SDP on the end points (:func:`_lyapunov`).
    Whatever finds P, :func:`_holds` checks it at every matrix. ``sdp=False``: the cheap
    steps only (status ``"no candidate"`` when they find nothing); ``tried=True``: they
    have already failed for this window, so straight to the SDP.

    **Returns:** ``(status, P, keep, holds_on_grid)``; status ``"lyapunov equation
    (NAME)"`` for a candidate, the SDP's status otherwise; P None (and ``holds_on_grid``
    None) when none is found: proven impossible by a growing product
    (:func:`_no_common_p`, status ``"infeasible"``) or not found by the SDP."""
    if not tried:
        if _no_common_p([Aw[0], Aw[-1]], gamma):
            return "infeasible", None, None, None
        cheap = _lyapunov_equation_p(Aw, gamma)
        if cheap is not None:
            name, P, keep = cheap
            return f"lyapunov equation ({name})", P, keep, True
        if not sdp:
            return "no candidate", None, None, None
    status, P, keep = _lyapunov([Aw[0], Aw[-1]], gamma)
    if P is None:
        return status, None, keep, None
    return status, P, keep, all(_holds(A, P, keep, gamma) for A in Aw)


def _solve_pd_lmi(Bs, masses, gamma: float, delta: float):
    """P(m) = P₀ + (m − m̄)/span · P₁ ≻ 0 on [m₀, m_end] with ``Bᵢᵀ P(m′) Bᵢ ⪯ γ² P(mᵢ)``
    (strictly, by 1e-8) at every grid mass mᵢ for m′ = mᵢ and m′ = max(m₀, mᵢ − ``delta``):
    a mass that only falls, by at most ``delta`` [kg] a window (cvxpy + Clarabel, balanced
    coordinates of the centre matrix). The LMI is linear in P(m′) and P is affine in m′, so
    the two ends of [mᵢ − δ, mᵢ] give every m′ between. **Returns:** ``(status, P0, P1)``
    in the original coordinates (P1 per unit of the normalised mass), or ``(status, None,
    None)``."""
    import cvxpy as cp
    import scipy.linalg

    _, (scale, _) = scipy.linalg.matrix_balance(Bs[len(Bs) // 2], permute=False, separate=True)
    T, Ti = np.diag(scale), np.diag(1.0 / scale)
    Cs = [Ti @ B @ T for B in Bs]
    n = Bs[0].shape[0]
    lo, hi = float(masses[0]), float(masses[-1])
    mid, span = 0.5 * (lo + hi), 0.5 * (hi - lo)
    P0 = cp.Variable((n, n), symmetric=True)
    P1 = cp.Variable((n, n), symmetric=True)

    def at(m):
        return P0 + ((m - mid) / span) * P1

    cons = [at(lo) >> np.eye(n), at(hi) >> np.eye(n)]
    for C, m in zip(Cs, masses, strict=True):
        for m_next in {float(m), max(lo, float(m) - delta)}:
            M = C.T @ at(m_next) @ C - gamma**2 * at(float(m))
            cons.append(0.5 * (M + M.T) << -1e-8 * np.eye(n))
    prob = cp.Problem(cp.Minimize(cp.trace(P0)), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.SolverError:
        return "solver_error", None, None
    if prob.status not in ("optimal", "optimal_inaccurate") or P0.value is None:
        return str(prob.status), None, None
    return str(prob.status), Ti.T @ P0.value @ Ti, Ti.T @ P1.value @ Ti


def parameter_dependent_p(Aw: list[np.ndarray], masses, gamma: float, delta: float) -> dict:
    """Issue 52 §2: a Lyapunov matrix that depends on the mass, P(m) = P₀ + m P₁, for a
    mass that falls by at most ``delta`` [kg] over a window (a tank draining at a bounded
    rate), where no common P exists: the standard LPV condition ``A(m)ᵀ P(m′) A(m) ⪯ γ²
    P(m)`` for m′ ∈ [m − δ, m] at every grid mass (:func:`_solve_pd_lmi`, on the states that
    influence the future), then checked by the same eigenvalue test as a common P
    (:func:`_lmi_value`) at every grid mass and both ends of its m′, and P(m) ≻ 0 at the
    ends. **Returns:** ``{"status", "holds_on_grid"}`` (``holds_on_grid`` None when the
    SDP finds nothing)."""
    keep = np.flatnonzero(sum(np.abs(A).sum(axis=0) for A in Aw) > 1e-12)
    rest = np.setdiff1d(np.arange(Aw[0].shape[0]), keep)
    if rest.size and any(np.max(np.abs(A[:, rest])) > 1e-12 for A in Aw):
        return {"status": "held states feed others", "holds_on_grid": None}
    Bs = [A[np.ix_(keep, keep)] for A in Aw]
    status, P0, P1 = _solve_pd_lmi(Bs, masses, gamma, delta)
    if P0 is None:
        return {"status": status, "holds_on_grid": None}
    lo, hi = float(masses[0]), float(masses[-1])
    mid, span = 0.5 * (lo + hi), 0.5 * (hi - lo)

    def P(m):
        return P0 + ((m - mid) / span) * P1

    def value(B, m, m_next):
        M = B.T @ P(m_next) @ B - gamma**2 * P(m)
        top = float(np.max(np.linalg.eigvalsh(P(m))))
        return float(np.max(np.linalg.eigvalsh(0.5 * (M + M.T)))) / top

    positive = all(float(np.min(np.linalg.eigvalsh(P(m)))) > 0.0 for m in (lo, hi))
    holds = positive and all(
        value(B, float(m), m_next) < 0.0
        for B, m in zip(Bs, masses, strict=True)
        for m_next in (float(m), max(lo, float(m) - delta))
    )
    return {"status": status, "holds_on_grid": bool(holds)}


def common_lyapunov(
    As: list[np.ndarray], period: float, decay_rate: float, progress=None, shortest=False,
    masses=None, drain: float | None = None,
) -> dict:  # fmt: skip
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

    Where no common P is found and the mass can only fall at a bounded rate (``drain``
    [kg/s] > 0, with the grid's ``masses`` [kg]: a draining tank), a parameter-dependent
    P(m) is looked for at each window in turn (:func:`parameter_dependent_p`, δ = drain ×
    window); the result then says ``"kind": "parameter-dependent"`` and the drain rate.

    **Returns:** ``{"status", "decay_rate", "window_s", "holds_on_grid", "kind"}``
    (``window_s`` None when no window works; ``kind`` "common" or "parameter-dependent").
    ``progress(label)``, when given, is called after each window tried, at most twice per
    window (and once more per window for the parameter-dependent matrix).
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
    cheap_failed = {}  # window index -> what its cheap steps found ("infeasible" a proof)
    if not shortest:
        for k, (n_win, gamma, Aw) in enumerate(windows):
            status, P, _, _ = common_p(Aw, gamma, sdp=False)
            tick(f"Lyapunov {n_win * period:g} s window, Lyapunov equations")
            if P is not None:
                return {**lyap, "status": status, "window_s": n_win * period, "holds_on_grid": True}
            cheap_failed[k] = status
    for k, (n_win, gamma, Aw) in enumerate(windows):
        if cheap_failed.get(k) == "infeasible":
            continue  # proven impossible above
        status, P, _, holds = common_p(Aw, gamma, tried=k in cheap_failed)
        tick(f"Lyapunov {n_win * period:g} s window")
        if P is None:
            continue
        lyap = {**lyap, "status": status, "window_s": n_win * period, "holds_on_grid": bool(holds)}
        if holds:
            break
    if lyap["holds_on_grid"] or not drain or masses is None:
        return lyap
    tries = []  # what each window's P(m) came to: the report says it where none holds
    for n_win, gamma, Aw in windows:  # a mass that falls at a bounded rate (issue 52 §2)
        pd = parameter_dependent_p(Aw, masses, gamma, drain * n_win * period)
        tick(f"Lyapunov {n_win * period:g} s window, P(m) for a drain of {drain:g} kg/s")
        if pd["holds_on_grid"]:
            return {**lyap, "status": pd["status"], "window_s": n_win * period,
                    "holds_on_grid": True, "kind": "parameter-dependent",
                    "drain_kg_s": drain}  # fmt: skip
        tries.append({"window_s": n_win * period, **pd})
    return {**lyap, "parameter_dependent_tries": tries, "drain_kg_s": drain}
