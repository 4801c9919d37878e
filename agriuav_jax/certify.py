"""A certificate of the whole closed loop over a mass range: decay rates, a common Lyapunov
matrix and stability margins at the plant input.

For each of N masses spanning the range (both ends included), :mod:`agriuav_jax.linearize`
gives the exact discrete-time closed loop of the simulator over one hyperperiod T_h at its
hover trim. From its transition matrix A(m):

- **decay**: spectral radius ρ, decay rate ``−ln ρ / T_h`` [1/s], the slowest mode's
  frequency [Hz] and the states that dominate it;
- **robust quadratic stability**: a common Lyapunov matrix P ≻ 0 with
  ``A(m)ᵀ P A(m) ⪯ γ² P``, γ = exp(−η T_h), for the two end-point models (an LMI, cvxpy +
  Clarabel), then checked at every mass of the grid;
- **margins with the loop broken at the plant input** (the wrench channels U1, τx, τy, τz):
  classical gain margins per channel, exact for the periodic multi-rate loop (the largest
  and smallest factor on the channel's deviation from its trim value that keep ρ < 1, by
  bisection on the eigenvalues).
  Where every loop runs at every step (a time-invariant loop at dt), also the disk margins
  (python-control ``disk_margins``), loop-at-a-time and multi-loop, the phase margins and
  the delay margins per channel.

``certified`` is true when every requirement holds (:class:`Requirements`).
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import jax.numpy as jnp
import numpy as np

from . import linearize as lin
from .conditions import IDEAL, Conditions, conditions_to_dict
from .controllers import Gains
from .dynamics import mixer_matrix
from .params import UAVParams

__all__ = ["Requirements", "certify", "OMEGA"]

#: Frequency grid of the disk margins [rad/s] (up to the Nyquist frequency of 1 ms).
OMEGA = np.logspace(-2, math.log10(math.pi / 1e-3) - 1e-3, 400)


@dataclasses.dataclass(frozen=True)
class Requirements:
    """What ``certified`` requires (issue 9 defaults).

    - ``min_decay_rate`` [1/s]: at every mass (0.1: e-folding ≤ 10 s).
    - ``min_gain_margin_db`` [dB]: loop-at-a-time disk gain margin at every mass (6 dB:
      disk α ≥ 0.667, ±36.9°); the classical gain margins stand in where the loop is
      multi-rate (no time-invariant loop transfer at dt).
    - ``lyapunov``: require a common Lyapunov matrix for the end points, holding on the grid.
    """

    min_decay_rate: float = 0.1
    min_gain_margin_db: float = 6.0
    lyapunov: bool = True


def _gain_margins(loop, z, mass, gains, u_trim, channel, stable) -> tuple[float, float]:
    """(lower, upper) factors on ``channel``'s deviation from the trim wrench between which
    ρ < 1 (bisection on log k; the trim does not move)."""

    def rho(k):
        return lin.channel_radius(loop, z, mass, gains, u_trim, channel, k)

    if not stable:
        return float("nan"), float("nan")
    out = []
    for far in (1e-3, 1e3):
        if rho(far) < 1.0:
            out.append(far)
            continue
        lo, hi = 0.0, math.log(far)  # log k: stable at 0, unstable at log(far)
        for _ in range(9):  # log k to ±0.014: ±0.12 dB
            mid = 0.5 * (lo + hi)
            if rho(math.exp(mid)) < 1.0:
                lo = mid
            else:
                hi = mid
        out.append(math.exp(lo))
    return out[0], out[1]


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


def _disk_margins(loop, z, mass, gains, params, dt):
    import control as ct

    per_loop = []
    for j in range(4):
        A, B, C = _loop_transfer(loop, z, mass, gains, params, [j])
        L = ct.ss(A, B, -C, np.zeros((1, 1)), dt)  # negative feedback: u_p = -L(-u)
        dm, dgm, dpm = ct.disk_margins(L, OMEGA)
        with warnings.catch_warnings():  # python-control notes its fallback to 'frd'
            warnings.simplefilter("ignore", UserWarning)
            gm, pm, _, wpc, wgc, _ = ct.stability_margins(L)
        delay = math.radians(pm) / wgc if np.isfinite(pm) and np.isfinite(wgc) and wgc > 0 else None
        _, dgm_w, _ = ct.disk_margins(L, OMEGA, returnall=True)
        per_loop.append(
            {
                "disk_margin": float(dm),
                "disk_gain_margin_db": float(dgm),
                "disk_phase_margin_deg": float(dpm),
                "classical_gain_margin_db": float(20 * np.log10(gm)) if np.isfinite(gm) else None,
                "phase_margin_deg": float(pm) if np.isfinite(pm) else None,
                "delay_margin_s": delay,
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


#: Windows [s] tried, shortest first, for the common Lyapunov matrix (whole hyperperiods).
LYAPUNOV_WINDOWS = (1.0, 2.0, 5.0, 10.0)


def _lmi_value(A, P, gamma) -> float:
    """Largest eigenvalue of ``Aᵀ P A − γ² P`` relative to P's scale (negative: it holds)."""
    M = A.T @ P @ A - gamma**2 * P
    return float(np.max(np.linalg.eigvalsh(0.5 * (M + M.T)))) / float(np.max(np.linalg.eigvalsh(P)))


def _lyapunov(As: list[np.ndarray], gamma: float) -> tuple[str, np.ndarray | None, np.ndarray]:
    """A common P ≻ 0 with Aᵀ P A ⪯ γ² P for every A in ``As``, on the states that influence
    the future. **Returns:** ``(status, P, keep)``: P on the states ``keep`` (None when the
    LMI has no solution).

    Held values that the next step overwrites have zero columns: they influence nothing, the
    other states evolve on their own (``x_k' = A_kk x_k``) and the held ones follow as a
    function of them, so a Lyapunov function of the kept block proves the whole loop stable.
    The LMI is solved in balanced coordinates."""
    import cvxpy as cp
    import scipy.linalg

    keep = np.flatnonzero(sum(np.abs(A).sum(axis=0) for A in As) > 1e-12)
    Bs = [A[np.ix_(keep, keep)] for A in As]
    _, (scale, _) = scipy.linalg.matrix_balance(Bs[0], permute=False, separate=True)
    T, Ti = np.diag(scale), np.diag(1.0 / scale)
    Cs = [Ti @ B @ T for B in Bs]
    n = keep.size
    P = cp.Variable((n, n), symmetric=True)
    cons = [P >> np.eye(n)]
    for A in Cs:
        M = A.T @ P @ A - gamma**2 * P
        cons.append(0.5 * (M + M.T) << -1e-8 * np.eye(n))
    prob = cp.Problem(cp.Minimize(cp.trace(P)), cons)
    try:
        prob.solve(solver=cp.CLARABEL)
    except cp.SolverError:
        return "solver_error", None, keep
    if prob.status not in ("optimal", "optimal_inaccurate") or P.value is None:
        return str(prob.status), None, keep
    return str(prob.status), Ti.T @ P.value @ Ti, keep  # back to the original coordinates


def _holds(A: np.ndarray, P: np.ndarray, keep: np.ndarray, gamma: float) -> bool:
    """Whether the kept-states P proves A: A's other columns are zero, and the LMI holds on
    the kept block."""
    rest = np.setdiff1d(np.arange(A.shape[0]), keep)
    if rest.size and np.max(np.abs(A[:, rest])) > 1e-12:
        return False
    return _lmi_value(A[np.ix_(keep, keep)], P, gamma) < 0.0


def certify(
    gains: Gains,
    *,
    conditions: Conditions = IDEAL,
    mass_range: tuple[float, float] = (1.121, 3.0),
    n_masses: int = 9,
    params: UAVParams = UAVParams(),
    requirements: Requirements = Requirements(),
    dt: float = 1e-3,
) -> dict:
    """Certify the closed loop of ``gains`` under ``conditions`` hovering at every mass of
    ``mass_range`` [kg] (``n_masses`` ≥ 2 points, both ends included).

    **Returns:** the report (``docs/tuning.md`` "certify"): ``certified``, ``masses``,
    ``spectral_radius``, ``decay_rate`` [1/s], ``slowest_mode`` (frequency [Hz], dominant
    states), ``gain_margins_db`` (per mass and channel, lower and upper), disk margins
    (``disk_gain_margin_db``, ``disk_phase_margin_deg``: per mass the smallest over the
    loops; ``None`` for multi-rate loops), ``delay_margin_s``, ``lyapunov`` and
    ``requirements`` with each one's value and pass/fail.

    **Raises:** ``ValueError`` for a bad range or grid.
    """
    lo, hi = mass_range
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi):
        raise ValueError(f"mass_range must satisfy 0 < lo < hi [kg], got {mass_range}")
    if not (isinstance(n_masses, int) and n_masses >= 2):
        raise ValueError(f"n_masses must be an integer >= 2, got {n_masses!r}")
    loop = lin.closed_loop(conditions=conditions, params=params, dt=dt)
    single_rate = loop.steps == 1
    masses = np.linspace(lo, hi, n_masses)
    rows, As = [], []
    for m in masses:
        z, res = lin.trim(loop, float(m), gains)
        A = np.asarray(lin.jacobian(loop, z, float(m), gains))
        As.append(A)
        lam, vec = np.linalg.eig(A)
        i = int(np.argmax(np.abs(lam)))
        rho = float(np.abs(lam[i]))
        v = np.abs(vec[:, i])
        dominant = [loop.names[k] for k in np.argsort(-v)[:3]]
        stable = rho < 1.0
        u_trim = lin.trim_wrench(loop, z, float(m), gains, params)
        gm = [_gain_margins(loop, z, float(m), gains, u_trim, j, stable) for j in range(4)]
        row = {
            "mass": float(m),
            "trim_residual": float(res),
            "spectral_radius": rho,
            "decay_rate": -math.log(rho) / loop.period,
            "slowest_mode_hz": abs(float(np.angle(lam[i]))) / (2 * math.pi * loop.period),
            "slowest_mode_states": dominant,
            "gain_margins_db": {
                ch: [20 * math.log10(a) if a == a else None, 20 * math.log10(b) if b == b else None]
                for ch, (a, b) in zip(lin.CHANNELS, gm, strict=True)
            },
        }
        if single_rate and stable:
            per_loop, multi = _disk_margins(loop, z, float(m), gains, params, dt)
            row["disk_margins"] = {"loops": dict(zip(lin.CHANNELS, per_loop, strict=True))}
            row["disk_margins"]["multi_loop"] = multi
        rows.append(row)

    # A common quadratic Lyapunov function of the per-step models does not exist even for the
    # LMI seed gains (their two end-point models differ too much; tested). Over a window of
    # W seconds it does: P with (A^N)ᵀ P A^N ⪯ e^{-2 η W} P for the end points, N = W / T_h,
    # so every W seconds the state's P-norm shrinks by e^{-η W} whichever mass (of the end
    # points; then checked at every grid mass). The shortest window that works is reported.
    lyap = {
        "status": "infeasible",
        "decay_rate": requirements.min_decay_rate,
        "window_s": None,
        "holds_on_grid": None,
    }
    for window in LYAPUNOV_WINDOWS:
        n_win = max(1, round(window / loop.period))
        gamma = math.exp(-requirements.min_decay_rate * n_win * loop.period)
        Aw = [np.linalg.matrix_power(A, n_win) for A in As]
        status, P, keep = _lyapunov([Aw[0], Aw[-1]], gamma)
        if P is None:
            continue
        holds = all(_holds(A, P, keep, gamma) for A in Aw)
        lyap = {
            "status": status,
            "decay_rate": requirements.min_decay_rate,
            "window_s": n_win * loop.period,
            "holds_on_grid": bool(holds),
        }
        if holds:
            break
    status = lyap["status"]
    holds = lyap["holds_on_grid"]

    def smallest_margin(r):
        if "disk_margins" in r:
            return min(x["disk_gain_margin_db"] for x in r["disk_margins"]["loops"].values())
        values = [
            min(abs(v) for v in pair if v is not None)
            for pair in r["gain_margins_db"].values()
            if None not in pair
        ]
        return min(values) if values else None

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
            "kind": "disk, loop-at-a-time" if single_rate else "classical (multi-rate loop)",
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
        "delay_margin_s": [
            None
            if d is None
            else min(
                (x["delay_margin_s"] for x in d["loops"].values() if x["delay_margin_s"]),
                default=None,
            )
            for d in disk
        ],
        "lyapunov": lyap,
        "requirements": req,
        "per_mass": rows,
        "omega_rad_s": OMEGA.tolist() if single_rate else None,
    }
