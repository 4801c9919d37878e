"""A certificate of the whole closed loop over a mass range: decay rates, a common Lyapunov
matrix and stability margins at the plant input.

For each of N masses spanning the range (both ends included), :mod:`agriuav_jax.analysis.linearize`
gives the exact discrete-time closed loop of the simulator over one hyperperiod T_h at its
hover trim. From its transition matrix A(m):

- **decay**: spectral radius ρ, decay rate ``−ln ρ / T_h`` [1/s], the slowest mode's
  frequency [Hz] and the states that dominate it;
- **robust quadratic stability**: a common Lyapunov matrix P ≻ 0 with
  ``(A(m)^N)ᵀ P A(m)^N ⪯ γ² P`` over a window, checked at every mass of the grid
  (:mod:`agriuav_jax.analysis.lyapunov`); for a loop with payload modes whose mass falls at
  a bounded rate (a draining tank), a matrix that follows the mass with a rate per block
  of modes, checked on the grid and at its midpoints
  (:mod:`agriuav_jax.analysis.block_lyapunov`);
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

With a payload part that moves (a sloshing tank, a slung load: ``UAVParams.payload``) the
loop has **payload modes**: the eigenvalues whose participation factors (right times left
eigenvector, per state) lie more than half on the part's states (and on a controller's
estimate of them, ``ctrl.payload_hat``: :func:`split_payload_modes`). A bare-walled tank's
slosh decays at its own ζω ≈ 0.01 /s, physics that no gain reaches, so the decay
requirement applies to the other modes, and the payload modes have their own: stable, and
decaying at least ``min_payload_damping`` of what the part damps itself on a vehicle held
still (its ``2 ζ ω / 2`` along that axis; SP-106's for a tank, none for a slung load's
cable, so stable is all a pendulum is asked). A loop that feeds the slosh back in phase
with its velocity lowers that decay, and fails (issue 29 §4; docs/certificate.md).

Every mass must have a hover trim: a fixed point of the hyperperiod map, found by Newton's
method to a residual ``max |Φ(z) − z|`` at most :data:`TRIM_TOLERANCE` × max(1, |z|∞). Where
the loop cannot hover (its thrust or a clamp of its controller cannot carry the mass), the
linearisation there is of no fixed point and means nothing, and the requirement ``trim``
fails, naming the masses.

``certified`` is true when every requirement holds (:class:`Requirements`).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math

import jax.numpy as jnp
import numpy as np
from threadpoolctl import threadpool_limits

from ..field.conditions import IDEAL, Conditions, conditions_to_dict
from ..flight.laws import Gains
from ..model.dynamics import mixer_matrix
from ..model.params import UAVParams
from . import linearize as lin
from . import margins
from .block_lyapunov import BlockRates, block_rate_lyapunov, participation
from .lyapunov import LYAPUNOV_WINDOWS, common_lyapunov

__all__ = [
    "Requirements",
    "certify",
    "certify_work",
    "lyapunov_rate",
    "mode_decay",
    "payload_modes",
    "split_payload_modes",
    "payload_rows",
    "OMEGA",
]

#: The largest trim residual, relative to max(1, |z|∞), of a mass that has a hover trim.
TRIM_TOLERANCE = 1e-8

#: Frequency grid of the disk margins [rad/s] (up to the Nyquist frequency of 1 ms).
OMEGA = np.logspace(-2, math.log10(math.pi / 1e-3) - 1e-3, 400)


@dataclasses.dataclass(frozen=True)
class Requirements:
    """What ``certified`` requires (issue 9 defaults).

    - ``min_decay_rate`` [1/s]: at every mass (0.1: e-folding ≤ 10 s).
    - ``min_gain_margin_db`` [dB]: loop-at-a-time disk gain margin at every mass (6 dB:
      disk α ≥ 0.667, ±36.9°), lifted over the hyperperiod where the loop is multi-rate.
    - ``lyapunov``: require a common Lyapunov matrix for the end points, holding on the grid.
    - ``min_payload_damping`` [-]: with a payload part that moves, each payload mode's decay
      rate at least this fraction of the part's own damping on a held vehicle (0.5: half of
      it), and the mode stable; the ``min_decay_rate`` then applies to the other modes.
    - ``drain_rate`` [kg/s]: the fastest the mass falls (a draining tank). Where no common
      Lyapunov matrix exists, one that depends on the mass, P(m) = P₀ + m P₁, with the mass
      falling at most this fast, proves the loop (issue 52 §2,
      :func:`~agriuav_jax.analysis.lyapunov.parameter_dependent_p`). ``None``: arbitrary
      changes of the mass, a common matrix only.
    """

    min_decay_rate: float = 0.1
    min_gain_margin_db: float = 6.0
    lyapunov: bool = True
    min_payload_damping: float = 0.5
    drain_rate: float | None = None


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


def _python_control_disk(loop, z, mass, gains, params, dt, extra=()):
    """Loop-at-a-time and multi-loop disk margins of a single-rate loop (python-control), on
    ``OMEGA`` and the ``extra`` frequencies [rad/s] (the lightly damped modes' resonances,
    :func:`agriuav_jax.analysis.margins.mode_frequencies`); the curves on ``OMEGA``."""
    import control as ct

    grid = np.union1d(OMEGA, np.asarray(extra, float))
    on_omega = np.searchsorted(grid, OMEGA)
    per_loop = []
    for j in range(4):
        A, B, C = _loop_transfer(loop, z, mass, gains, params, [j])
        L = ct.ss(A, B, -C, np.zeros((1, 1)), dt)  # negative feedback: u_p = -L(-u)
        dm_w, dgm_w, dpm_w = ct.disk_margins(L, grid, returnall=True)
        per_loop.append(
            {
                "disk_margin": float(np.min(dm_w)),
                "disk_gain_margin_db": float(np.min(dgm_w)),
                "disk_phase_margin_deg": float(np.min(dpm_w)),
                "disk_gain_margin_db_vs_omega": np.asarray(dgm_w, float)[on_omega].tolist(),
            }
        )
    multi = None
    try:
        A, B, C = _loop_transfer(loop, z, mass, gains, params, [0, 1, 2, 3])
        L = ct.ss(A, B, -C, np.zeros((4, 4)), dt)
        dm, dgm, dpm = ct.disk_margins(L, grid)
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
        extra = margins.mode_frequencies(np.linalg.eigvals(A), loop.period)
        per_loop, multi = _python_control_disk(loop, z, mass, gains, params, dt, extra)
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
        if requirements.lyapunov and params.payload is not None and requirements.drain_rate:
            lyap = _block_lyapunov(loop, rows, As, masses, gains, requirements, progress)
        elif requirements.lyapunov:
            rate, basis = lyapunov_rate(rows, requirements)
            lyap = common_lyapunov(As, loop.period, rate, progress, masses=masses,
                                   drain=requirements.drain_rate)  # fmt: skip
            if basis != "min_decay_rate":  # the paper's airframe: its report as it was
                lyap["rate_basis"] = basis
        else:  # not asked for: no LMI solved
            lyap = {
                "status": "not asked",
                "decay_rate": requirements.min_decay_rate,
                "window_s": None,
                "holds_on_grid": None,
            }
    return _report(rows, lyap, loop, conditions, requirements, omega)


def lyapunov_rate(rows, requirements: Requirements) -> tuple[float, str]:
    """The decay rate [1/s] the common Lyapunov matrix is asked (issue 52 §1;
    docs/certificate.md, "The Lyapunov requirement"), and why: ``min_decay_rate`` for a
    loop without payload modes (the paper's airframe: as before), else the smaller of it
    and ``min_payload_damping`` × the slowest own decay of a payload mode over the masses
    (0 where a mode has no damping of its own, a slung load's pendulum: stable is all it is
    asked). What the decay requirements ask of each frozen loop, the matrix proves of the
    loop that moves between the masses, at the slowest of those rates."""
    owns = [m["own_decay_rate"] for r in rows for m in r.get("payload_modes", ())]
    if not owns:
        return requirements.min_decay_rate, "min_decay_rate"
    slosh = requirements.min_payload_damping * max(0.0, min(owns))
    if slosh >= requirements.min_decay_rate:
        return requirements.min_decay_rate, "min_decay_rate"
    return slosh, (
        f"min_payload_damping {requirements.min_payload_damping:g} × the slowest payload "
        f"mode's own decay {min(owns):.4g} /s"
    )


def _block_lyapunov(loop, rows, As, masses, gains, requirements, progress) -> dict:
    """The Lyapunov matrix of a loop with payload modes and a bounded drain rate: a rate per
    mode block, P following the mass (:mod:`agriuav_jax.analysis.block_lyapunov`), the rigid
    modes asked ``min_decay_rate`` and each mass's payload modes ``min_payload_damping`` ×
    the slowest own decay there; checked between the grid masses on the loop linearised at
    the midpoints."""
    tick = progress or (lambda label: None)
    payload = payload_rows(loop.names)
    fraction = requirements.min_payload_damping
    rates = BlockRates(
        rigid=requirements.min_decay_rate,
        payload=tuple(
            fraction * max(0.0, min((m["own_decay_rate"] for m in r["payload_modes"]), default=0.0))
            for r in rows
        ),
        drain=float(requirements.drain_rate),
    )

    def between(mids):
        found = []
        for m in mids:
            z, _ = lin.trim(loop, float(m), gains)
            found.append(np.asarray(lin.jacobian(loop, z, float(m), gains)))
            tick(f"trim {m:.4g} kg (between the grid masses)")
        return found

    return block_rate_lyapunov(
        As, masses, loop.period, payload, rates, between=between, progress=progress
    )


def certify_work(n_masses: int, requirements: Requirements = Requirements()) -> int:
    """The most ``progress`` calls :func:`certify` makes: ``2 n_masses`` (a trim and the
    margins per mass) plus two per Lyapunov window when the matrix is asked for (its
    Lyapunov equations, then its SDP where they fail); with a drain rate, one more per
    window (the matrix that follows the mass) and a trim per midpoint of the grid and the
    check between (a loop with payload modes)."""
    windows = len(LYAPUNOV_WINDOWS) if requirements.lyapunov else 0
    drain = windows + n_masses if requirements.lyapunov and requirements.drain_rate else 0
    return 2 * n_masses + 2 * windows + drain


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
            "trim_found": float(res) <= TRIM_TOLERANCE * max(1.0, float(np.max(np.abs(z)))),
            "spectral_radius": rho,
            "decay_rate": -math.log(rho) / loop.period,
            "slowest_mode_hz": abs(float(np.angle(lam[i]))) / (2 * math.pi * loop.period),
            "slowest_mode_states": dominant,
            "gain_margins_db": {ch: [None, None] for ch in lin.CHANNELS},
        }
        if params.payload is not None:
            row.update(payload_modes(A, loop.names, loop.period, params, float(m)))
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


def payload_rows(names) -> np.ndarray:
    """The rows of a loop's state ``names`` that are the payload's: the parts' own states
    and a controller's estimate of them (``ctrl.payload_hat[i]``, :func:`split_payload_modes`)."""
    rows = [k for k, n in enumerate(names) if n.startswith(("payload", "ctrl.payload_hat["))]
    return np.array(rows, dtype=int)


def split_payload_modes(A, names, period: float, params: UAVParams, mass: float):
    """The eigenvalues of the hyperperiod matrix ``A`` (n, n) of a loop with states ``names``
    at ``mass`` [kg], told apart (module docstring): each whose participation factors lie
    more than half on payload states is a payload mode, given to the part and axis with
    the largest share (one of each complex pair). A controller's estimate of the payload's
    states (its state field ``payload_hat``, (4P,) in the plant's order: ``lqr`` with a
    slosh design) counts with them: the estimate's error (a motion of the liquid the
    controller has not seen yet) participates in the estimate alone, and is the liquid's.
    **Returns:** ``(modes, rigid)``: ``modes`` a list of ``(part, axis, eigenvalue, own)``
    with the part's own decay on a held vehicle there ``own`` = ``damping_per_mass / 2`` =
    ζω [1/s], and ``rigid`` the other modes' eigenvalue of largest modulus (``None``
    without any)."""
    from ..model.payload.coupling import PART_STATES, each_moving, split_parts

    parts = split_parts(params.payload)
    lam, _, _, share = participation(A)  # share (n states, n modes): participation factors
    slots = {}  # (part, axis) -> state rows (displacement and velocity)
    for k, name in enumerate(names):
        if name.startswith("payload"):
            head, _, state = name.partition(".")
            part = int(head[len("payload[") : -1]) if "[" in head else 0
            slots.setdefault((part, state[-1]), []).append(k)
        elif name.startswith("ctrl.payload_hat["):  # a controller's estimate of them
            i = int(name[len("ctrl.payload_hat[") : -1])
            part, state = divmod(i, len(PART_STATES))
            slots.setdefault((part, PART_STATES[state][-1]), []).append(k)
    zero = tuple(jnp.zeros(4) for _ in parts)
    own = [np.asarray(mv[2], float) / 2.0 for mv in each_moving(parts, params, mass, zero)]
    modes, rigid = [], None
    for j, mu in enumerate(lam):
        by_slot = {key: float(share[rows, j].sum()) for key, rows in slots.items()}
        if sum(by_slot.values()) <= 0.5:
            if rigid is None or abs(mu) > abs(rigid):
                rigid = complex(mu)
        elif mu.imag >= 0:  # a complex pair: one entry
            part, axis = max(by_slot, key=by_slot.get)
            modes.append((part, axis, complex(mu), float(own[part]["xy".index(axis)])))
    return modes, rigid


def mode_decay(mu, period: float) -> float:
    """``−ln |μ| / T_h`` [1/s] of an eigenvalue ``μ`` of the hyperperiod matrix over
    ``period`` [s] (inf at 0: a held state)."""
    return math.inf if mu == 0 else -math.log(abs(mu)) / period


def payload_modes(A, names, period: float, params: UAVParams, mass: float) -> dict:
    """The payload modes of the hyperperiod matrix ``A`` (n, n) at ``mass`` [kg]
    (:func:`split_payload_modes`), as the report gives them. **Returns:**
    ``{"payload_modes": [{part, axis, decay_rate, own_decay_rate, frequency_hz}, ...],
    "decay_rate_rigid"}``, the latter the slowest decay of the other modes [1/s] (``inf``
    without any)."""
    modes, rigid = split_payload_modes(A, names, period, params, mass)
    return {
        "payload_modes": [
            {
                "part": part,
                "axis": axis,
                "decay_rate": mode_decay(mu, period),
                "own_decay_rate": own,
                "frequency_hz": abs(float(np.angle(mu))) / (2 * math.pi * period),
            }
            for part, axis, mu, own in modes
        ],
        "decay_rate_rigid": math.inf if rigid is None else mode_decay(rigid, period),
    }


def _payload_requirement(rows, fraction: float) -> dict:
    """The payload modes' requirement over the masses (:class:`Requirements`): the smallest
    ratio of a mode's decay to its part's own, every mode stable."""
    worst, stable = math.inf, True
    for r in rows:
        for mode in r["payload_modes"]:
            stable = stable and mode["decay_rate"] > 0.0
            if mode["own_decay_rate"] > 0.0:
                worst = min(worst, mode["decay_rate"] / mode["own_decay_rate"])
    value = None if worst == math.inf else worst
    return {
        "required": fraction,
        "kind": "each payload mode stable, its decay over the part's own on a held vehicle",
        "value": value,
        "stable": stable,
        "pass": stable and (value is None or value >= fraction),
    }


def _block_requirement(lyap) -> dict:
    """The ``lyapunov`` requirement's row for a matrix with rates per block: found over which
    window, at which rates, and whether it holds on the grid and between its masses."""
    pay = lyap["rates"]["payload"]
    at = (
        f"rates per block (rigid modes {lyap['rates']['rigid']:g} /s, payload modes "
        f"{min(pay):.4g}-{max(pay):.4g} /s), P(m) interpolated in modal blocks for a drain "
        f"of at most {lyap['drain_kg_s']:.4g} kg/s"
    )
    if lyap["window_s"] is None:
        why = ", ".join(f"{t['window_s']:g} s: {t['status']}" for t in lyap.get("tries", ()))
        text = f"none found at {at} ({why or lyap['status']})"
    else:
        text = f"found at {at} over {lyap['window_s']:g} s windows, holds on the grid"
        if lyap["holds_between"] is False:
            worst = max(lyap["between"], key=lambda b: b["value"])
            text += (
                f", fails between its masses (worst at {worst['mass']:.4g} kg: "
                f"{worst['value']:.3g} of P's scale)"
            )
        elif lyap["holds_between"]:
            text += " and between its masses"
    holds = bool(lyap["holds_on_grid"]) and lyap["holds_between"] is not False
    return {"required": True, "value": text, "pass": holds}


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
    moving = "payload_modes" in rows[0]
    # with a payload part, the decay requirement is the other modes' (module docstring)
    required_decay = min(r["decay_rate_rigid"] if moving else r["decay_rate"] for r in rows)
    untrimmed = [r["mass"] for r in rows if not r["trim_found"]]
    req = {
        "trim": {
            "required": f"a hover fixed point at every mass (residual <= {TRIM_TOLERANCE:g} "
            "max(1, |z|))",
            "value": max(r["trim_residual"] for r in rows),
            "masses_without": untrimmed,
            "pass": not untrimmed,
        },
        "decay_rate": {
            "required": requirements.min_decay_rate,
            "value": required_decay,
            "pass": required_decay >= requirements.min_decay_rate,
        },
        "gain_margin_db": {
            "required": requirements.min_gain_margin_db,
            "kind": "disk, loop-at-a-time"
            + ("" if loop.steps == 1 else ", lifted over the hyperperiod (multi-rate loop)"),
            "frequencies": margins.FREQUENCIES,
            "value": None if None in margin else min(margin),
            "pass": None not in margin and min(margin) >= requirements.min_gain_margin_db,
        },
    }
    if moving:
        req["decay_rate"]["modes"] = "all but the payload's (payload_damping)"
        req["payload_damping"] = _payload_requirement(rows, requirements.min_payload_damping)
    if requirements.lyapunov and lyap.get("kind") == "rates per block":
        req["lyapunov"] = _block_requirement(lyap)
    elif requirements.lyapunov:
        basis = lyap.get("rate_basis")
        at = "" if basis is None else f" at {lyap['decay_rate']:.4g} /s ({basis})"
        if lyap.get("kind") == "parameter-dependent":
            at += f", P(m) = P0 + m P1 for a drain of at most {lyap['drain_kg_s']:.4g} kg/s"
        if lyap["window_s"] is None:
            text = f"none found for the end points{at} ({status})"
        else:
            grid = "holds" if holds else "fails"
            text = (
                f"found for the end points{at} over {lyap['window_s']:g} s windows, {grid} on "
                "the grid"
                if not status.startswith("lyapunov equation")
                else f"found{at} over {lyap['window_s']:g} s windows ({status}), holds on the grid"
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
