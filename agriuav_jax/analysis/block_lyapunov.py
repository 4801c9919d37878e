"""A Lyapunov matrix for a loop with payload modes whose mass falls at a bounded rate: a
rate per mode block, and a matrix that follows the mass (issue 52 §1 and §2;
docs/certificate.md, "Rates per mode block").

A bare tank's slosh decays at its own ζω, 0.001–0.02 /s over the fill, while the rigid
modes are asked 0.1 /s; and its frequency goes from 0.1 Hz at a 1 mm film to 1.4 Hz full.
A single matrix common to the masses at one rate cannot follow that (measured:
docs/certificate.md). Here, at each grid mass mᵢ:

- the hyperperiod matrix is split into its **payload modes** (participation more than half on
  the payload's states, :func:`agriuav_jax.analysis.certificate.split_payload_modes`'s rule)
  and the others, ``A = T diag(Aᵣ, Aₚ) T⁻¹``. T's columns are the two invariant subspaces,
  the rigid one normalised to the identity on the rigid states and the payload one to the
  identity on the payload's states, so that ``Aₚ`` is the payload's motion in its own
  coordinates (displacement, velocity) and T changes smoothly with the mass;
- ``Pᵢ = Tᵢ⁻ᵀ diag(cᵢ Xᵢ, Yᵢ) Tᵢ⁻¹``: Xᵢ the rigid block's own discrete Lyapunov solution at
  the rigid rate (its shape fixed, ``cᵢ ≥ 1`` free), Yᵢ ⪰ I free (k × k, k payload states);
- over a window of N hyperperiods, with W = N T_h, the condition is ``ΓPΓ`` with a
  block-diagonal Γ: ``Aᵢᵀ P(m′) Aᵢ ⪯ Rᵢ = Tᵢ⁻ᵀ diag(γᵣ² cᵢ Xᵢ, γₚ,ᵢ² Yᵢ) Tᵢ⁻¹`` for every
  m′ in [mᵢ − δ, mᵢ] (δ the drain over a window), γᵣ = e^{−ηᵣ W} at the rigid rate ηᵣ
  (``min_decay_rate``) and γₚ,ᵢ = e^{−ηₚ,ᵢ W} at the payload's required rate at mᵢ
  (``min_payload_damping`` × its own decay there);
- between grid masses, T(m), X(m), c(m), Y(m) and the payload's rate are interpolated
  linearly and ``P(m) = T(m)⁻ᵀ diag(c(m) X(m), Y(m)) T(m)⁻¹`` (R(m) likewise): P(m′) is
  linear in the unknowns, so the SDP stays one SDP. The condition is asked at m′ = mᵢ, at
  mᵢ − δ and at the grid masses between (:func:`_nexts`).

One SDP (cvxpy + Clarabel) in the cᵢ and Yᵢ (1 + k(k+1)/2 unknowns per mass), asked each
block's rate a fraction :data:`SLACK` of the way to the decay the block has (never less
than its requirement), then the independent eigenvalue check at the required rates at every
grid mass, and **between the grid masses**: at each midpoint, on the loop linearised there.
What it proves where both hold: with the mass held over each window and falling by at most
δ from one window to the next, ``V(x, m) = xᵀ P(m) x`` falls every window to at most
``xᵀ R(m) x``: in the block coordinates the rigid part by e^{−2ηᵣW} and the payload part by
e^{−2ηₚW}, so V by at least the slowest payload rate. Checked at the grid and the midpoints
only (a finer ``--masses`` checks more; no bound between the points checked). Pure
NumPy/SciPy/cvxpy; the matrices come from :mod:`agriuav_jax.analysis.linearize`.
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np

__all__ = ["BlockRates", "block_rate_lyapunov", "modal_split", "participation"]


@dataclasses.dataclass(frozen=True)
class BlockRates:
    """The rates [1/s] each block is asked: ``rigid`` (one for every mass) and ``payload``
    (one per grid mass), with ``drain`` [kg/s] the fastest the mass falls."""

    rigid: float
    payload: tuple[float, ...]
    drain: float


def participation(A: np.ndarray):
    """The eigenvalues of ``A`` (n, n), its left and right eigenvectors and each mode's
    participation factors per state (|left* · right|, each mode's summing to 1): the rule
    that tells payload modes from the rest here and in
    :func:`agriuav_jax.analysis.certificate.split_payload_modes`. **Returns:**
    ``(lam (n,), left (n, n), right (n, n), share (n states, n modes))``."""
    import scipy.linalg

    lam, left, right = scipy.linalg.eig(A, left=True, right=True)
    share = np.abs(np.conj(left) * right)
    return lam, left, right, share / np.maximum(share.sum(axis=0, keepdims=True), 1e-300)


def modal_split(A: np.ndarray, payload: np.ndarray):
    """``A`` (n, n) split into its payload modes and the others (module docstring).
    ``payload``: the indices of the payload's states (k of them). **Returns:** ``(T, Ti)``
    with ``Ti A T = diag(Aᵣ, Aₚ)`` (rigid states first, then the k payload coordinates), or
    None where the payload modes are not k (a mode shared half and half) or their subspace
    does not map onto the payload's states."""
    import scipy.linalg

    n, k = A.shape[0], payload.size
    rigid = np.setdiff1d(np.arange(n), payload)
    _, left, right, share = participation(A)
    mine = np.flatnonzero(share[payload].sum(axis=0) > 0.5)
    if mine.size != k:
        return None
    Vp = scipy.linalg.orth(np.hstack([right[:, mine].real, right[:, mine].imag]))
    Wp = scipy.linalg.orth(np.hstack([left[:, mine].real, left[:, mine].imag]))
    if Vp.shape[1] != k or Wp.shape[1] != k:
        return None
    Vr = scipy.linalg.null_space(Wp.T)  # the complement the payload's left vectors annihilate
    try:
        Vp = Vp @ np.linalg.inv(Vp[payload])
        Vr = Vr @ np.linalg.inv(Vr[rigid])
    except np.linalg.LinAlgError:
        return None
    T = np.hstack([Vr, Vp])
    try:
        Ti = np.linalg.inv(T)
    except np.linalg.LinAlgError:
        return None
    D = Ti @ A @ T
    coupling = max(np.max(np.abs(D[: n - k, n - k :])), np.max(np.abs(D[n - k :, : n - k])))
    if not coupling <= 1e-8 * max(1.0, float(np.max(np.abs(D)))):
        return None
    return T, Ti


#: Windows [s] tried, in turn. A short window: the window matrix A(m)^N then changes slowly
#: with the mass, so what holds on the grid nearly holds between (docs/certificate.md: on the
#: heavy sprayer the midpoints fail by 2e-6 of P's scale over 0.3 s, 2e-4 over 1 s, 0.1 over
#: 10 s); over one hyperperiod (0.1 s) the grid itself holds only to round-off.
WINDOWS = (0.3,)

#: The SDP asks each block this fraction of the way from its required rate to the decay it
#: has (never less than the requirement), and the check the required rates: the masses
#: between those the SDP saw then keep a margin (docs/certificate.md).
SLACK = 0.8

#: How strictly the SDP asks each condition (P is at least the identity), as lyapunov's.
STRICT = 1e-8


def _asked(rates: BlockRates, splits, Bs, k: int, period: float, slack: float) -> BlockRates:
    """The rates [1/s] the SDP asks: per block ``required + slack × (has − required)``, where
    the frozen loop's block (the last ``k`` coordinates of each split of ``Bs``: the payload)
    decays at ``has`` (its slowest eigenvalue's −ln|λ| / ``period``); the required rate where
    it decays slower (the SDP then fails, as it must)."""

    def decay(M):
        return -math.log(max(float(np.max(np.abs(np.linalg.eigvals(M)))), 1e-300)) / period

    def ask(required, has):
        return required + slack * max(0.0, has - required)

    rigid, payload = [], []
    for (T, Ti), B in zip(splits, Bs, strict=True):
        D = Ti @ B @ T
        rigid.append(decay(D[:-k, :-k]))
        payload.append(decay(D[-k:, -k:]))
    return BlockRates(
        rigid=ask(rates.rigid, min(rigid)),
        payload=tuple(ask(r, h) for r, h in zip(rates.payload, payload, strict=True)),
        drain=rates.drain,
    )


def _weights(masses: np.ndarray, m: float) -> list[tuple[int, float]]:
    """``(grid index, weight)`` pairs of the linear interpolation at ``m`` [kg] (clamped to
    the grid's range)."""
    j = int(np.searchsorted(masses, m))
    if j == 0 or m <= masses[0]:
        return [(0, 1.0)]
    if j >= masses.size:
        return [(masses.size - 1, 1.0)]
    t = (m - masses[j - 1]) / (masses[j] - masses[j - 1])
    return [(j - 1, 1.0 - t), (j, t)]


def _nexts(masses: np.ndarray, m: float, delta: float) -> list[float]:
    """The masses m′ where the condition at ``m`` is asked: m, max(m₀, m − δ) and the grid
    masses between (P is affine in m′ between them)."""
    low = max(float(masses[0]), m - delta)
    inside = [float(x) for x in masses if low < x < m]
    return sorted({m, low, *inside})


class _Family:
    """P(m) and R(m) of the module docstring, linear in the unknowns ``x`` (M, 1 + k(k+1)/2):
    at a mass m between two grid masses, T(m), X(m), cᵢ, Yᵢ and the payload's rate are
    interpolated linearly, and ``P(m) = T(m)⁻ᵀ diag(c(m) X(m), Y(m)) T(m)⁻¹``. At a grid mass
    T(m) is that mass's own split, so that the blocks decouple exactly there."""

    def __init__(self, masses, splits, Aw, k: int, window: float, rates: BlockRates):
        import scipy.linalg

        self.masses, self.k, self.window = masses, k, window
        self.T = [T for T, _ in splits]
        self.rigid_gamma2 = math.exp(-2.0 * rates.rigid * window)
        self.payload_rate = np.asarray(rates.payload, float)
        n = Aw[0].shape[0]
        sym = []
        for i in range(k):
            for j in range(i, k):
                E = np.zeros((k, k))
                E[i, j] = E[j, i] = 1.0
                sym.append(E)
        self.sym = sym
        self.blocks = []  # per grid mass (nv, n, n) in the split's coordinates
        for (T, Ti), A in zip(splits, Aw, strict=True):
            Ar = (Ti @ A @ T)[: n - k, : n - k]
            gamma = math.exp(-rates.rigid * window)
            X = scipy.linalg.solve_discrete_lyapunov((Ar / gamma).T, np.eye(n - k))
            X = 0.5 * (X + X.T) / float(np.max(np.linalg.eigvalsh(X)))
            Z = np.zeros((k, k))
            self.blocks.append(
                np.array(
                    [scipy.linalg.block_diag(X, Z)]
                    + [scipy.linalg.block_diag(np.zeros((n - k, n - k)), E) for E in sym]
                )
            )
        self.nv = 1 + len(sym)

    def at_rates(self, rates: BlockRates) -> _Family:
        """The same P(m) (the same blocks), its R(m) at ``rates``."""
        other = copy.copy(self)
        other.rigid_gamma2 = math.exp(-2.0 * rates.rigid * self.window)
        other.payload_rate = np.asarray(rates.payload, float)
        return other

    def terms(self, m: float, which: str) -> list[tuple[int, np.ndarray]]:
        """``(j, stack)`` pairs, stack (nv, n, n), with P(m) (``which`` "P") or R(m) ("R") =
        Σ stack · x[j]."""
        weights = _weights(self.masses, m)
        Ti = np.linalg.inv(sum(w * self.T[j] for j, w in weights))
        scale = np.ones(self.nv)
        if which == "R":
            rate = sum(w * self.payload_rate[j] for j, w in weights)
            scale[0] = self.rigid_gamma2
            scale[1:] = math.exp(-2.0 * rate * self.window)
        return [
            (j, w * scale[:, None, None] * np.einsum("ji,kjl,lm->kim", Ti, self.blocks[j], Ti))
            for j, w in weights
        ]

    def value(self, x: np.ndarray, m: float, which: str) -> np.ndarray:
        """P(m) or R(m) (n, n) at the unknowns ``x``."""
        return sum(np.tensordot(x[j], stack, 1) for j, stack in self.terms(m, which))


def _solve(conditions, family: _Family, delta: float, floor: str = "blocks"):
    """The SDP (module docstring) asked at ``conditions``, ``(m, A)`` pairs: a mass [kg] and
    its window matrix; P's scale fixed by ``floor``: "blocks" (c ≥ 1 and Y ⪰ I) or "states"
    (P ⪰ I at every grid mass, in the loop's own coordinates: the retry where Clarabel
    fails on the first, whose two floors can be far from the scales the blocks need).
    **Returns:** ``(status, x)``, x (M, nv) or None."""
    import cvxpy as cp

    M, nv = len(family.masses), family.nv
    n = conditions[0][1].shape[0]
    x = cp.Variable((M, nv))
    eye = np.eye(family.k)
    cons = []

    def linear(pairs, A=None):
        out = []
        for j, stack in pairs:
            if A is not None:
                stack = np.einsum("ji,kjl,lm->kim", A, stack, A)
            out.append(stack.reshape(nv, -1).T @ x[j])
        return sum(out)

    for i in range(M):
        Y = sum(x[i, 1 + j] * E for j, E in enumerate(family.sym))
        if floor == "blocks":
            cons += [x[i, 0] >= 1.0, Y >> eye]
        else:
            P = linear(family.terms(float(family.masses[i]), "P"))
            P = cp.reshape(P, (n, n), order="C")
            cons += [x[i, 0] >= 0.0, Y >> 0, 0.5 * (P + P.T) >> np.eye(n)]

    for m, A in conditions:
        rhs = linear(family.terms(m, "R"))
        for m_next in _nexts(family.masses, m, delta):
            lhs = cp.reshape(linear(family.terms(m_next, "P"), A) - rhs, (n, n), order="C")
            cons.append(0.5 * (lhs + lhs.T) << -STRICT * np.eye(n))
    if floor == "blocks":
        diagonal = [1 + j for j, E in enumerate(family.sym) if E.trace()]
        trace = cp.sum(x[:, 0]) + sum(cp.sum(x[:, j]) for j in diagonal)
    else:
        trace = sum(cp.trace(cp.reshape(linear(family.terms(float(m), "P")), (n, n), order="C"))
                    for m in family.masses)  # fmt: skip
    prob = cp.Problem(cp.Minimize(trace), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.SolverError:
        return "solver_error", None
    if prob.status not in ("optimal", "optimal_inaccurate") or x.value is None:
        return str(prob.status), None
    return str(prob.status), np.asarray(x.value)


def _worst(A, family: _Family, x, m: float, delta: float) -> float:
    """The largest eigenvalue of ``Aᵀ P(m′) A − R(m)`` over the m′ of ``m``, relative to
    P(m)'s largest (negative: the condition holds at ``m``)."""
    Pm = family.value(x, m, "P")
    Rm = family.value(x, m, "R")
    top = float(np.max(np.linalg.eigvalsh(Pm)))
    worst = -math.inf
    for m_next in _nexts(family.masses, m, delta):
        E = A.T @ family.value(x, m_next, "P") @ A - Rm
        worst = max(worst, float(np.max(np.linalg.eigvalsh(0.5 * (E + E.T)))) / top)
    return worst


def _closest(found) -> float:
    """The worst value of a check between the grid masses (module docstring)."""
    return max(b["value"] for b in found)


def block_rate_lyapunov(
    As: list[np.ndarray],
    masses,
    period: float,
    payload: np.ndarray,
    rates: BlockRates,
    windows=WINDOWS,
    between=None,
    progress=None,
) -> dict:
    """The matrix of the module docstring for the hyperperiod matrices ``As`` (n, n) of the
    grid ``masses`` [kg] (increasing), hyperperiod ``period`` [s], the payload's state indices
    ``payload``, asked ``rates``; ``windows`` [s] tried in turn until one holds on the grid
    and between its masses. ``between(masses) -> list of (n, n)``, when given, linearises
    the loop at the midpoints of the grid (once, when a window first holds on the grid),
    where the same check is made (masses the SDP did not see). ``progress(label)`` is
    called after each window.

    **Returns:** ``{"status", "kind", "window_s", "holds_on_grid", "holds_between",
    "between", "rates", "drain_kg_s", "decay_rate"}``: ``kind`` "rates per block";
    ``between`` per midpoint its mass and the check's value (the largest eigenvalue of the
    condition relative to P's: negative where it holds); ``decay_rate`` the slowest rate
    asked [1/s]; ``window_s`` None where no window holds on the grid (then ``tries`` says
    what each came to). Where none holds between, the window that came closest."""
    tick = progress or (lambda label: None)
    masses = np.asarray(masses, float)
    report = {
        "status": "no window holds on the grid",
        "kind": "rates per block",
        "decay_rate": min(rates.rigid, *rates.payload),
        "rates": {"rigid": rates.rigid, "payload": list(rates.payload)},
        "drain_kg_s": rates.drain,
        "window_s": None,
        "holds_on_grid": None,
        "holds_between": None,
        "between": [],
    }
    keep = np.flatnonzero(sum(np.abs(A).sum(axis=0) for A in As) > 1e-12)
    rest = np.setdiff1d(np.arange(As[0].shape[0]), keep)
    if rest.size and any(np.max(np.abs(A[:, rest])) > 1e-12 for A in As):
        return {**report, "status": "held states feed others"}
    if not np.all(np.isin(payload, keep)):
        return {**report, "status": "a payload state influences nothing"}
    Bs = [A[np.ix_(keep, keep)] for A in As]
    splits = [modal_split(B, np.searchsorted(keep, payload)) for B in Bs]
    if any(s is None for s in splits):
        return {**report, "status": "payload modes not separable"}
    mids = 0.5 * (masses[:-1] + masses[1:])
    off = None  # the midpoints' matrices, linearised once a window holds on the grid
    asked = _asked(rates, splits, Bs, payload.size, period, SLACK)
    tries, best = [], None
    for window in windows:
        N = max(1, round(window / period))
        W = round(N * period, 9)
        delta = rates.drain * W
        Aw = [np.linalg.matrix_power(B, N) for B in Bs]
        asking = _Family(masses, splits, Aw, payload.size, W, asked)
        family = asking.at_rates(rates)
        conditions = list(zip(masses.tolist(), Aw, strict=True))
        status, x = _solve(conditions, asking, delta)
        if status == "solver_error":
            status, x = _solve(conditions, asking, delta, floor="states")
        tick(f"Lyapunov {W:g} s window, rates per block")
        if x is None:
            tries.append({"window_s": W, "status": status})
            continue
        grid = max(_worst(A, family, x, m, delta) for m, A in zip(masses.tolist(), Aw, strict=True))
        positive = all(float(np.min(np.linalg.eigvalsh(family.value(x, m, "P")))) > 0.0
                       for m in masses.tolist())  # fmt: skip
        tries.append({"window_s": W, "status": status, "worst_on_grid": grid})
        if not (positive and grid < 0.0):
            continue
        if off is None:
            found = [] if between is None else between(mids)
            off = [np.asarray(A)[np.ix_(keep, keep)] for A in found]
        found = [
            {"mass": float(m), "value": _worst(np.linalg.matrix_power(A, N), family, x, m, delta)}
            for m, A in zip(mids.tolist(), off, strict=False)  # off: empty without between
        ]
        holds = all(b["value"] < 0.0 for b in found) if off else None
        this = {**report, "status": status, "window_s": W, "holds_on_grid": True,
                "holds_between": holds, "between": found}  # fmt: skip
        if holds is not False:
            return this
        if best is None or _closest(found) < _closest(best["between"]):
            best = this
    return best if best is not None else {**report, "tries": tries}
