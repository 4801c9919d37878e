"""Stability margins of a periodic (multi-rate) loop at the plant input, from its lifted
realisation (:func:`agriuav_jax.analysis.linearize.lifted_sensitivity`).

A multi-rate loop (the ``field`` preset: position loop at 50 Hz, attitude loop at 500 Hz,
GNSS fixes at 10 Hz) is periodic, with no transfer function at the step for python-control's
``disk_margins``. Over a hyperperiod T_h it is time-invariant: lifted, a wrench channel is N
samples per period (the updates of the attitude loop) and a gain or phase on the channel,
the same at every update, is the **repeated scalar** f I_N. For one channel j, with S_jj
the lifted input sensitivity (N, N) at ζ = exp(iΩT_h), Ω ∈ [0, π/T_h]:

- **disk margin** (balanced, skew 0): the loop stays stable for every f in the disk of
  size α exactly when ``α ρ(S_jj(ζ) − I/2) < 1`` for every Ω: for a repeated complex scalar
  the structured singular value is the spectral radius ρ, where a full block would give the
  largest singular value. For a time-invariant loop the lifted value equals the usual one
  (the lifting diagonalises into the N aliased frequencies), which the tests check against
  python-control;
- **gain and phase margins**: the real factors, and the unit complex factors exp(±iφ), on
  the channel at which the closed loop's hyperperiod matrix first reaches ρ = 1;
- **delay margin**: the largest extra delay of the channel, in whole updates, that keeps
  ρ < 1 (the mixer receives the wrench wanted d updates before).

- **multi-loop disk margin** (the same disk on every channel at once, independent factors):
  the perturbation is ``diag(f_1 I_N, …, f_m I_N)``, m repeated scalars. Its structured
  singular value has no closed form; :func:`multi_loop_disk_margin` bounds it from above by
  ``inf_D σ̄(D (S − I/2) D⁻¹)`` over ``D = diag(d_1 I_N, …, d_m I_N) > 0`` (each d_j I_N
  commutes with its block, so every such D gives a bound; convex in log d, Sezginer and
  Overton 1990; started at the Perron scaling of the block-norm matrix, Safonov 1982), so
  the margin it reports is **a lower bound**: the loop is certified stable for it, and the
  true margin lies between it and the smallest loop-at-a-time margin. For N = 1 this is
  the usual D-scaled μ bound of complex scalars, which python-control's ``disk_margins``
  (SLICOT ``ab13md``) computes; the tests compare the two.

All functions take numpy arrays (float64 or complex128); ``(A, B, C, D)`` is a lifted
realisation with A (n, n), B (n, m), C (m, n), D (m, m).
"""

from __future__ import annotations

import bisect
import math
from typing import NamedTuple

import numpy as np

__all__ = [
    "threads_for",
    "frequency_grid",
    "mode_frequencies",
    "FREQUENCIES",
    "Modal",
    "modal",
    "sensitivity_response",
    "disk_margin",
    "disk_gain_phase",
    "mu_upper_bound",
    "multi_loop_disk_margin",
    "broken_loop",
    "closed_radius",
    "gain_margins",
    "phase_margin",
    "delay_margin",
]


def threads_for(n: int) -> int:
    """Threads for ``n`` independent margin computations (NumPy and LAPACK release the
    GIL): one per core, at most n, at least one."""
    import os

    return max(1, min(n, os.cpu_count() or 1))


def frequency_grid(period: float, n: int = 300) -> np.ndarray:
    """Lifted frequencies Ω [rad/s], ``n`` points, logarithmic from 1e-3 of the Nyquist
    frequency π / ``period`` up to just below it (the lifted response is periodic in Ω with
    period 2π / T_h and conjugate-symmetric, so [0, π/T_h] covers every base frequency)."""
    top = math.pi / period
    return np.logspace(math.log10(top) - 4.0, math.log10(top) - 1e-4, n)


#: Largest damping ratio ζ = σ/Ω of a closed-loop mode whose frequencies are added to the
#: grid. A mode of ζ resonates over a relative band of about ζ; the grid's points are 3 %
#: apart, so a lightly damped mode (a bare-walled tank's slosh: ζ ≈ 0.002) can fall
#: between two of them and its peak of the sensitivity go unseen (docs/certificate.md,
#: "Lightly damped modes").
LIGHT_DAMPING = 0.2


#: Where the disk margins are evaluated, as a certificate records it
#: (``requirements.gain_margin_db.frequencies``): a certificate without it was made on the
#: grid alone, before the lightly damped modes were added (2026-12-22), and may be optimistic.
FREQUENCIES = "grid and the lightly damped modes' resonances"


def mode_frequencies(lam, period: float, max_damping: float = LIGHT_DAMPING) -> np.ndarray:
    """The lifted frequencies [rad/s] at which the lightly damped modes of a closed loop
    resonate, for :func:`disk_margin` and :func:`multi_loop_disk_margin` to evaluate besides
    their grid: for each eigenvalue λ of its hyperperiod matrix (``lam`` (n,), period
    ``period`` [s]) with Ω = |arg λ| / T_h > 0 and decay σ = −ln|λ| / T_h below
    ``max_damping`` Ω, the points Ω − σ, Ω and Ω + σ (its peak and half-power points)
    within (0, π/T_h). **Returns:** sorted, without repeats (a complex pair gives one Ω)."""
    lam = np.asarray(lam, complex)
    w = np.abs(np.angle(lam)) / period
    with np.errstate(divide="ignore"):
        sigma = -np.log(np.abs(lam)) / period
    light = (w > 0.0) & (np.abs(sigma) < max_damping * w)
    w, sigma = w[light], np.abs(sigma[light])
    pts = np.concatenate([w - sigma, w, w + sigma])
    top = math.pi / period
    return np.unique(pts[(pts > 0.0) & (pts < top)])


def _resonances(A, form, period) -> np.ndarray:
    """:func:`mode_frequencies` of the loop whose hyperperiod matrix is ``A``, from its
    modal ``form``'s eigenvalues where there is one."""
    return mode_frequencies(form.lam if form is not None else np.linalg.eigvals(A), period)


def _merged(omega, values, extra, extra_values) -> tuple[np.ndarray, np.ndarray]:
    """The grid and the extra frequencies with their values, in frequency order."""
    w = np.concatenate([np.asarray(omega, float), np.asarray(extra, float)])
    v = np.concatenate([np.asarray(values, float), np.asarray(extra_values, float)])
    order = np.argsort(w, kind="stable")
    return w[order], v[order]


class Modal(NamedTuple):
    """A realisation ``(A, B, C, D)`` in A's eigenvector coordinates, for responses at many
    frequencies from one decomposition: ``S(ζ) = CV diag(1 / (ζ − λ)) ViB + D``.
    ``lam`` (n,), ``CV`` (m, n), ``ViB`` (n, m), ``D`` (m, m), complex."""

    lam: np.ndarray
    CV: np.ndarray
    ViB: np.ndarray
    D: np.ndarray

    def resolvent(self, omega, period) -> np.ndarray:
        """``1 / (ζ − λ)`` (F, n) at ζ = exp(iΩT_h), Ω in ``omega`` [rad/s]."""
        zeta = np.exp(1j * np.asarray(omega, float) * period)
        return 1.0 / (zeta[:, None] - self.lam[None, :])

    def response(self, R) -> np.ndarray:
        """S at the resolvent rows ``R`` (F, n): (F, m, m)."""
        return (self.CV[None, :, :] * R[:, None, :]) @ self.ViB + self.D


def modal(A, B, C, D) -> Modal | None:
    """The :class:`Modal` form of ``(A, B, C, D)``, or None where A's eigenvectors are too
    ill-conditioned (condition number ≥ 1e8) to use."""
    lam, V = np.linalg.eig(A)
    if not np.linalg.cond(V) < 1e8:
        return None
    return Modal(lam, C @ V, np.linalg.solve(V, B), np.asarray(D, complex))


def sensitivity_response(A, B, C, D, omega, period, form: Modal | None = None) -> np.ndarray:
    """``S(ζ) = C (ζ I − A)⁻¹ B + D`` at ζ = exp(iΩT_h) for each Ω in ``omega`` [rad/s]:
    (F, m, m) complex. Through A's eigenvectors where they are well conditioned (one
    decomposition for every frequency, or the given :func:`modal` ``form``), else by a
    solve per frequency."""
    form = modal(A, B, C, D) if form is None else form
    if form is not None:
        return form.response(form.resolvent(omega, period))
    zeta = np.exp(1j * np.asarray(omega, float) * period)
    lhs = zeta[:, None, None] * np.eye(A.shape[0]) - A  # (F, n, n)
    return C @ np.linalg.solve(lhs, np.broadcast_to(B, (len(zeta),) + B.shape)) + D


def _rho_shifted(S: np.ndarray) -> np.ndarray:
    """ρ(S − I/2) (..., m, m) → (...): the inverse of the repeated-scalar disk margin."""
    return np.max(np.abs(np.linalg.eigvals(S - 0.5 * np.eye(S.shape[-1]))), axis=-1)


#: Relative safety of a skip: a frequency is skipped only when its bound is below the
#: largest value found by this factor (rounding in the bounds is far smaller).
_SKIP = 1.0 - 1e-9
#: Largest condition number (Frobenius) of an eigenvector basis used for a bound: the
#: rounding of ``V⁻¹ S V`` (≈ ε κ² ‖S‖) then stays far below the skip's safety.
_KAPPA = 1e3


def _rank_one_weights(form: Modal, left, right) -> np.ndarray:
    """``a_l = ‖left · c_l‖ ‖b_lᵀ · right‖`` (n,) for the columns c_l of CV and rows b_l of
    ViB: ``‖left (S(ζ₁) − S(ζ₂)) right‖ ≤ Σ_l |R₁ₗ − R₂ₗ| a_l`` (S − S is a sum of n rank-one
    terms ``(R₁ₗ − R₂ₗ) c_l b_lᵀ``; the triangle inequality)."""
    return np.linalg.norm(left @ form.CV, axis=0) * np.linalg.norm(form.ViB @ right, axis=1)


def _pruned_rho(form: Modal, omega, period, stride: int = 30) -> np.ndarray:
    """ρ(S − I/2) (F,) where it can be the largest over ``omega``, NaN where it provably
    cannot: exactly on every ``stride``-th frequency, then in a sweep in frequency order a
    frequency is skipped when ``ρ_p + Σ_l |R_kl − R_pl| a_l(V_p⁻¹, V_p)`` (p the last exact
    one or the next of the first pass, V_p its eigenvectors: every eigenvalue of
    ``V_p⁻¹ (S_k − I/2) V_p = Λ_p + E`` lies within ‖E‖ of the disk of radius ρ_p) is below
    the largest ρ found so far."""
    R = form.resolvent(omega, period)
    m = form.D.shape[0]
    shift = 0.5 * np.eye(m)
    F = len(omega)
    rho = np.full(F, np.nan)
    ref: dict[int, np.ndarray | None] = {}  # the bound's weights at each exact frequency

    def exact(k):
        lam, V = np.linalg.eig(form.response(R[k : k + 1])[0] - shift)
        rho[k] = float(np.max(np.abs(lam)))
        ref[k] = None  # no bound from a (nearly) defective eigenvector basis
        try:
            Vi = np.linalg.inv(V)
        except np.linalg.LinAlgError:
            return
        if np.linalg.norm(V) * np.linalg.norm(Vi) < _KAPPA:
            ref[k] = _rank_one_weights(form, Vi, V)

    coarse = list(range(0, F, stride)) + [F - 1]
    for k in coarse:
        if np.isnan(rho[k]):
            exact(k)
    best = float(np.nanmax(rho))

    def bound(k, p):
        a = ref[p]
        return math.inf if a is None else rho[p] + float(np.abs(R[k] - R[p]) @ a)

    p = 0
    for k in range(F):
        if not np.isnan(rho[k]):
            p = k
            continue
        q = coarse[bisect.bisect_right(coarse, k)]  # the next exact one
        if min(bound(k, p), bound(k, q)) < best * _SKIP:
            continue
        exact(k)
        best = max(best, rho[k])
        p = k
    return rho


def disk_margin(
    A, B, C, D, period, omega=None, *, curve: bool = True
) -> tuple[float, np.ndarray, float]:
    """The balanced disk margin α of the lifted loop whose input sensitivity is (A, B, C, D),
    one repeated scalar on all m inputs (one channel lifted).

    ``curve``: the margin at every grid frequency (default); ``False`` computes it only
    where it can be the smallest (:func:`_pruned_rho`: a rigorous bound skips the others),
    which gives the same α and worst frequency for a fraction of the eigenvalue problems.

    **Returns:** ``(alpha, alpha_vs_omega, omega_worst)``: the margin (the smallest over Ω,
    refined around the worst grid point by a bounded scalar search), the margin at each
    grid frequency (F,) (NaN where skipped) and the frequency [rad/s] where it is smallest.
    """
    omega = frequency_grid(period) if omega is None else np.asarray(omega)
    form = modal(A, B, C, D)
    if curve or form is None:
        rho = _rho_shifted(sensitivity_response(A, B, C, D, omega, period, form))
    else:
        rho = _pruned_rho(form, omega, period)
    # and at the lightly damped modes' resonances, which can fall between grid points
    extra = _resonances(A, form, period)
    rho_x = _rho_shifted(sensitivity_response(A, B, C, D, extra, period, form))
    rho_max, w_max = _refined_peak(
        lambda w: float(_rho_shifted(sensitivity_response(A, B, C, D, [w], period, form))[0]),
        *_merged(omega, rho, extra, rho_x),
    )
    return 1.0 / rho_max, 1.0 / rho, w_max


def _refined_peak(f, omega, values) -> tuple[float, float]:
    """The largest of ``values`` (F,) = f on the grid ``omega`` (NaN: not computed, known
    smaller), refined by a bounded scalar search of ``f`` between the worst point's
    neighbours: ``(peak, its frequency)``."""
    from scipy.optimize import minimize_scalar

    k = int(np.nanargmax(values))
    lo, hi = omega[max(k - 1, 0)], omega[min(k + 1, len(omega) - 1)]
    best = minimize_scalar(
        lambda w: -f(w), bounds=(lo, hi), method="bounded", options={"xatol": 1e-6 * hi}
    )
    if -best.fun > values[k]:
        return float(-best.fun), float(best.x)
    return float(values[k]), float(omega[k])


def _top_singular(X) -> tuple[float, np.ndarray, np.ndarray]:
    """σ̄(X) and its singular vectors ``(σ, u, v)`` (X v = σ u), by LAPACK's SVD (on these
    200 × 200 matrices, whose top singular values cluster at the μ bound's optimum, faster
    than one eigenpair of Xᴴ X)."""
    U, sv, Vh = np.linalg.svd(X)
    return float(sv[0]), U[:, 0], Vh[0].conj()


def mu_upper_bound(M, blocks: int, log_d0=None) -> tuple[float, np.ndarray]:
    """``inf_D σ̄(D M D⁻¹)`` for M (m N, m N) complex and ``D = diag(d_1 I_N, …, d_m I_N)``,
    ``blocks`` = m equal channel-major blocks: an upper bound of the structured singular
    value of m repeated complex scalars.

    Minimised over log d (d_1 = 1) by L-BFGS-B with the exact gradient
    ``∂σ̄/∂log d_j = σ̄ (‖u_j‖² − ‖v_j‖²)`` (u, v the top singular vectors, restricted to
    block j), started at ``log_d0`` or at the Perron scaling
    ``d = sqrt(x / y)`` of the block-norm matrix ``[σ̄(M_ij)]`` (x, y its right and left
    Perron vectors), whose σ̄ is at most the Perron root. **Returns:** ``(bound, log_d)``
    with log_d (m,).
    """
    from scipy.optimize import minimize

    M = np.asarray(M)
    N = M.shape[0] // blocks
    if blocks == 1:
        return float(np.linalg.norm(M, 2)), np.zeros(1)
    if log_d0 is None:
        hat = np.array(
            [
                [
                    np.linalg.norm(M[i * N : (i + 1) * N, j * N : (j + 1) * N], 2)
                    for j in range(blocks)
                ]
                for i in range(blocks)
            ]
        )
        hat = hat + 1e-12 * np.max(hat)  # irreducible, so the Perron vectors are positive
        lam, X = np.linalg.eig(hat)
        lamT, Y = np.linalg.eig(hat.T)
        x = np.abs(X[:, np.argmax(lam.real)].real)
        y = np.abs(Y[:, np.argmax(lamT.real)].real)
        log_d0 = 0.5 * (np.log(x) - np.log(y))
    log_d0 = np.asarray(log_d0, float) - log_d0[0]

    def value_and_grad(t):
        ld = np.concatenate([[0.0], t])
        d = np.repeat(np.exp(ld), N)
        s, u, v = _top_singular(d[:, None] * M / d[None, :])
        g = s * ((np.abs(u) ** 2 - np.abs(v) ** 2).reshape(blocks, N).sum(axis=1))
        return s, g[1:]

    start = value_and_grad(log_d0[1:])[0]
    res = minimize(value_and_grad, log_d0[1:], jac=True, method="L-BFGS-B")
    best, t = (float(res.fun), res.x) if res.fun <= start else (start, log_d0[1:])
    return best, np.concatenate([[0.0], t])


def multi_loop_disk_margin(
    A, B, C, D, period, blocks: int, omega=None, *, lower=None, stride: int = 10
) -> tuple[float, np.ndarray, float]:
    """A lower bound of the balanced multi-loop disk margin: the same disk of size α on
    each of the ``blocks`` channels at once (independent factors, each repeated over its N
    lifted samples), from ``α = 1 / max_Ω inf_D σ̄(D (S − I/2) D⁻¹)``
    (:func:`mu_upper_bound`), then the worst frequency refined by a bounded scalar search
    (warm-started from its scaling), as in :func:`disk_margin`.

    Only the frequencies where the bound can be the largest are optimised: first the
    peak of ``lower`` (F,), a lower bound of it (the largest loop-at-a-time ρ(S_jj − I/2)
    per frequency, which the bound is never below), or without it every ``stride``-th
    frequency (each warm-started from the previous one's scaling); then, in a sweep
    in frequency order, a frequency is skipped when ``σ_p + Σ_l |R_kl − R_pl| a_l(D_p,
    D_p⁻¹)`` (p the last frequency with a known ``σ_p = σ̄(D_p X_p D_p⁻¹)``; an upper bound of
    ``σ̄(D_p X_k D_p⁻¹)`` ≥ the bound at k) is below the largest bound found, or else when
    ``‖D_p (X_k − X_p) D_p⁻¹‖_F`` added to σ_p is, or else when
    ``σ̄(D_p X_k D_p⁻¹)`` itself is. The result is the one of optimising at every frequency
    (each bound is a convex minimum in log d), for a fraction of the work.

    **Returns:** ``(alpha, alpha_vs_omega, omega_worst)`` as :func:`disk_margin` (NaN where
    a frequency was skipped): α is certified (the loop is stable for every such
    perturbation of size below it).
    """
    omega = frequency_grid(period) if omega is None else np.asarray(omega)
    form = modal(A, B, C, D)
    m = D.shape[0]
    N = m // blocks
    shift = 0.5 * np.eye(m)
    F = len(omega)
    if form is None:  # no modal form: every frequency, by solves
        S = sensitivity_response(A, B, C, D, omega, period)
        X_of = lambda k: S[k] - shift  # noqa: E731
        R = None
    else:
        R = form.resolvent(omega, period)
        X_of = lambda k: form.response(R[k : k + 1])[0] - shift  # noqa: E731
    bound = np.full(F, np.nan)
    scale: dict[int, np.ndarray] = {}  # log d at the frequencies with a known σ
    sigma: dict[int, float] = {}  # σ̄(D X D⁻¹) there, with that scaling

    def optimise(k, log_d0):
        bound[k], scale[k] = mu_upper_bound(X_of(k), blocks, log_d0)
        sigma[k] = bound[k]

    def scales(log_d):
        return np.repeat(np.exp(log_d), N)

    def scaled(k, log_d):  # D X_k D⁻¹
        d = scales(log_d)
        return d[:, None] * X_of(k) / d[None, :]

    if R is None:
        order = range(F)
    elif lower is not None:
        order = [int(np.argmax(lower))]
    else:
        order = list(range(0, F, stride)) + [F - 1]
    log_d = None
    for k in order:
        if np.isnan(bound[k]):
            optimise(k, log_d)
            log_d = scale[k]
    best = float(np.nanmax(bound))
    if R is not None:
        weights: dict[int, np.ndarray] = {}
        frozen: dict[int, np.ndarray] = {}  # D_p X_p D_p⁻¹ of the references used
        p = order[0]
        for k in range(F):
            if k in sigma:
                p = k
                continue
            if p > k:  # before the first reference: start one here, with its scaling
                sigma[k] = _top_singular(scaled(k, scale[p]))[0]
                scale[k] = scale[p]
                if sigma[k] >= best * _SKIP:
                    optimise(k, scale[p])
                    best = max(best, float(bound[k]))
                p = k
                continue
            if p not in weights:
                d = scales(scale[p])
                weights[p] = _rank_one_weights(form, np.diag(d), np.diag(1.0 / d))
            if sigma[p] + float(np.abs(R[k] - R[p]) @ weights[p]) < best * _SKIP:
                continue
            Xk = scaled(k, scale[p])
            if p not in frozen:
                frozen[p] = scaled(p, scale[p])
            if sigma[p] + np.linalg.norm(Xk - frozen[p]) < best * _SKIP:  # ‖·‖₂ ≤ ‖·‖_F
                continue
            s = _top_singular(Xk)[0]
            if s < best * _SKIP:  # a new reference point, with p's scaling
                sigma[k], scale[k] = s, scale[p]
                weights[k] = weights[p]
            else:
                optimise(k, scale[p])
                best = max(best, float(bound[k]))
            p = k
    k_max = int(np.nanargmax(bound))
    d_max = scale[k_max]
    # and at the lightly damped modes' resonances, which can fall between grid points: each
    # optimised unless σ̄ at the best grid point's scaling (≥ the bound) is below the largest
    extra = _resonances(A, form, period)
    extra_bound = np.full(len(extra), np.nan)
    for i, X in enumerate(sensitivity_response(A, B, C, D, extra, period, form) - shift):
        d = scales(d_max)
        if _top_singular(d[:, None] * X / d[None, :])[0] >= best * _SKIP:
            extra_bound[i], log_d = mu_upper_bound(X, blocks, d_max)
            if extra_bound[i] > best:
                best, d_max = float(extra_bound[i]), log_d

    def at(w):
        S = sensitivity_response(A, B, C, D, [w], period, form)[0]
        return mu_upper_bound(S - shift, blocks, d_max)[0]

    mu_max, w_max = _refined_peak(at, *_merged(omega, bound, extra, extra_bound))
    return 1.0 / mu_max, 1.0 / bound, w_max


def disk_gain_phase(alpha) -> tuple[float, float]:
    """The gain margin [dB] and phase margin [deg] of a balanced disk of size ``alpha``
    (skew 0, python-control's convention): gains ``(1 ± α/2) / (1 ∓ α/2)``; ``inf`` and 90°
    for α ≥ 2."""
    if alpha >= 2.0:
        return math.inf, 90.0
    g_max = (1 + 0.5 * alpha) / (1 - 0.5 * alpha)
    g_min = 1.0 / g_max
    cos_pm = (1 + g_min * g_max) / (g_min + g_max)
    return 20.0 * math.log10(g_max), math.degrees(math.acos(min(cos_pm, 1.0)))


def broken_loop(A, B, C, D):
    """The loop broken at the lifted plant input, ``G = I − S⁻¹`` (input: the wrench the
    plant receives; output: the wrench the controllers want), from the realisation of S:
    ``(A − B D⁻¹ C, B D⁻¹, D⁻¹ C, I − D⁻¹)``. Closing it with the identity gives A back."""
    Di = np.linalg.inv(D)
    return A - B @ Di @ C, B @ Di, Di @ C, np.eye(D.shape[0]) - Di


def closed_radius(G, f=1.0, delay: int = 0) -> float:
    """Spectral radius of the hyperperiod matrix of ``G`` (:func:`broken_loop`) closed
    through the channel operator ``u = f · y`` (``f`` real or complex) delayed by ``delay``
    samples of the lifted signal (updates; the mixer receives the wanted wrench of
    ``delay`` updates before, scaled by f)."""
    Ag, Bg, Cg, Dg = G
    n, N = Ag.shape[0], Dg.shape[0]
    d = int(delay)
    # v = [b; y] of length d + N (b: the last d wanted samples); u = f v[:N], b' = v[N:]
    P = np.zeros((N, N))  # u's dependence on this period's y
    E = np.zeros((N, d))  # ... and on the buffer
    for i in range(N):
        if i < d:
            E[i, i] = 1.0
        else:
            P[i, i - d] = 1.0
    K = np.linalg.inv(np.eye(N) - f * P @ Dg)  # P Dg is strictly lower triangular
    Ux = f * K @ P @ Cg  # u = Ux x + Ub b
    Ub = f * K @ E
    Y = (Cg + Dg @ Ux, Dg @ Ub)  # y = Yx x + Yb b
    top = np.hstack([Ag + Bg @ Ux, Bg @ Ub])
    if d == 0:
        M = top
    else:
        V = np.vstack([np.hstack([np.zeros((d, n)), np.eye(d)]), np.hstack(Y)])  # v = V [x; b]
        M = np.vstack([top, V[N:]])
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def gain_margins(G, far: float = 1e3, steps: int = 30) -> tuple[float, float]:
    """(lower, upper) real factors on the channel between which the loop stays stable
    (bisection on log f from the nominal f = 1; ``1/far`` or ``far`` where none is found)."""
    out = []
    for end in (1.0 / far, far):
        if closed_radius(G, end) < 1.0:
            out.append(end)
            continue
        lo, hi = 0.0, math.log(end)
        for _ in range(steps):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if closed_radius(G, math.exp(mid)) < 1.0 else (lo, mid)
        out.append(math.exp(lo))
    return out[0], out[1]


def phase_margin(G, resolution_deg: float = 1.0, steps: int = 20) -> float:
    """The smallest phase φ [deg] with the channel multiplied by exp(iφ) that makes the loop
    unstable (a scan in ``resolution_deg`` then bisection; the conjugate −φ gives the
    conjugate spectrum). ``inf`` when no φ ≤ 180° does."""
    grid = np.arange(resolution_deg, 180.0 + 1e-9, resolution_deg)
    prev = 0.0
    for phi in grid:
        if closed_radius(G, np.exp(1j * math.radians(phi))) >= 1.0:
            lo, hi = prev, phi
            for _ in range(steps):
                mid = 0.5 * (lo + hi)
                unstable = closed_radius(G, np.exp(1j * math.radians(mid))) >= 1.0
                lo, hi = (lo, mid) if unstable else (mid, hi)
            return lo
        prev = phi
    return math.inf


def delay_margin(G, update_s: float, max_s: float = 1.0) -> float:
    """The largest extra delay [s] of the channel, in whole updates of ``update_s`` [s],
    that keeps the loop stable, up to ``max_s`` (returned when every delay up to it is
    stable). Doubling then bisection on the delay: it assumes the stable delays form one
    interval from zero, as they do for a loop whose phase falls with frequency."""
    d_max = max(1, int(round(max_s / update_s)))
    good, d = 0, 1
    while d <= d_max and closed_radius(G, 1.0, d) < 1.0:
        good, d = d, 2 * d
    if d > d_max:
        if closed_radius(G, 1.0, d_max) < 1.0:
            return d_max * update_s
        d = d_max
    lo, hi = good, d  # stable at lo, unstable at hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if closed_radius(G, 1.0, mid) < 1.0 else (lo, mid)
    return lo * update_s
