"""Closed-loop constraints that tuning keeps at every accepted step (a guard).

A gain set is feasible when, at every mass of a grid over ``mass_range`` (both ends), the
closed loop linearised at its hover trim (:mod:`agriuav_jax.analysis.linearize`, the tuner's
conditions) decays at least at ``min_decay_rate`` [1/s] and every wrench channel keeps a
loop-at-a-time disk gain margin of ``min_gain_margin_db`` at the plant input (balanced
disk, lifted over the hyperperiod for multi-rate loops: :mod:`agriuav_jax.analysis.margins`; it
implies the classical gain margins of as many dB and a phase margin). The gradient tuner
rejects a step whose gains are infeasible (as it rejects a diverging one), the
derivative-free baselines give infeasible candidates the rejected loss, so every accepted
step is feasible; the final gains are then certified by
:func:`agriuav_jax.analysis.certificate.certify`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from threadpoolctl import threadpool_limits

from ..analysis import linearize as lin
from ..analysis import margins
from ..field.conditions import IDEAL, Conditions
from ..flight.laws import Gains
from ..model.params import UAVParams

__all__ = [
    "Constraints",
    "Slack",
    "LYAPUNOV",
    "required_alpha",
    "slacks",
    "check",
    "slack_value_and_grad",
    "feasible_step",
    "restore",
    "improves",
]


@dataclasses.dataclass(frozen=True)
class Constraints:
    """What feasible means (``0`` switches a requirement off). Units: 1/s, dB, kg.
    ``lyapunov``: also require the certificate's common Lyapunov matrix over the grid
    (:func:`agriuav_jax.analysis.lyapunov.common_lyapunov`, decaying at ``min_decay_rate``): a
    yes/no requirement without a gradient, which a step can only be halved away from.
    ``params``: the airframe whose loop is linearised (default the paper's)."""

    min_decay_rate: float = 0.0
    min_gain_margin_db: float = 0.0
    mass_range: tuple[float, float] = (1.121, 3.0)
    n_masses: int = 5
    conditions: Conditions = IDEAL
    lyapunov: bool = False
    params: UAVParams = UAVParams()
    min_payload_damping: float = 0.5

    def __post_init__(self):
        lo, hi = self.mass_range
        if not (0.0 < lo < hi and math.isfinite(hi)):
            raise ValueError(
                f"constraints.mass_range must satisfy 0 < lo < hi, got {self.mass_range}"
            )
        if not (isinstance(self.n_masses, int) and self.n_masses >= 2):
            raise ValueError(f"constraints.n_masses must be an integer >= 2, got {self.n_masses}")
        if self.min_decay_rate < 0.0 or self.min_gain_margin_db < 0.0:
            raise ValueError("constraints: min_decay_rate and min_gain_margin_db must be >= 0")
        if not (math.isfinite(self.min_payload_damping) and self.min_payload_damping >= 0.0):
            raise ValueError(
                f"constraints.min_payload_damping must be >= 0, got {self.min_payload_damping}"
            )

    @classmethod
    def from_recipe(
        cls,
        recipe: dict,
        conditions: Conditions = IDEAL,
        params: UAVParams = UAVParams(),
        mass_range: tuple[float, float] | None = None,
    ) -> Constraints:
        """The validated recipe's ``[constraints]`` under ``conditions`` for the airframe
        ``params``; an empty ``mass_range`` in the recipe takes ``mass_range`` (the
        vehicle's [airframe, maximum take-off mass]; default the Monte-Carlo families'
        declared range, the paper's [m̂, 3] kg)."""
        from ..model.families import FamilyConfig

        rc = recipe["constraints"]
        return cls(
            min_decay_rate=rc["min_decay_rate"],
            min_gain_margin_db=rc["min_gain_margin_db"],
            mass_range=tuple(rc["mass_range"]) or mass_range or FamilyConfig().mass_range,
            n_masses=rc["n_masses"],
            conditions=conditions,
            lyapunov=rc["lyapunov"],
            params=params,
            min_payload_damping=rc["min_payload_damping"],
        )

    @property
    def active(self) -> bool:
        return self.min_decay_rate > 0.0 or self.min_gain_margin_db > 0.0 or self.lyapunov

    def certificate(self, gains) -> dict:
        """The full check of ``gains`` against these constraints: the closed-loop certificate
        (:func:`agriuav_jax.analysis.certificate.certify`) on the grid of ``n_masses`` over
        ``mass_range`` [kg] under ``conditions``, with these requirements. **Returns:** the
        record a tuned gains file keeps as ``closed_loop_certificate``: ``certified``,
        ``requirements`` (each one's value and pass), ``masses`` [kg] and ``decay_rate``
        [1/s] per mass."""
        from ..analysis.certificate import Requirements, certify

        cert = certify(
            gains,
            params=self.params,
            conditions=self.conditions,
            mass_range=self.mass_range,
            n_masses=self.n_masses,
            requirements=Requirements(
                min_decay_rate=self.min_decay_rate,
                min_gain_margin_db=self.min_gain_margin_db,
                lyapunov=self.lyapunov,
                min_payload_damping=self.min_payload_damping,
            ),
        )
        return {k: cert[k] for k in ("certified", "requirements", "masses", "decay_rate")}


class Slack(NamedTuple):
    """One requirement at one mass: ``channel`` None is the decay requirement (slack
    ``decay − min_decay_rate`` [1/s]), :data:`LYAPUNOV` the common Lyapunov matrix over the
    grid (+1 found and holding, −1 not; ``mass`` NaN; no gradient), :data:`PAYLOAD` a
    payload mode's (slack ``decay / own − min_payload_damping``, dimensionless, with
    ``own`` the part's own decay on a held vehicle [1/s]; where that is 0, a slung load's
    cable, the decay itself: stability), else the disk margin of that wrench channel (slack
    ``α / α_required − 1``, dimensionless; α smallest at the lifted frequency ``omega``
    [rad/s]). ``mode``: the eigenvalue of the hyperperiod matrix the slack follows, where
    the loop has a payload part that moves (the decay requirement then is the other
    modes': docs/certificate.md, "Payload modes"). Units: kg."""

    mass: float
    channel: int | None
    value: float
    omega: float | None = None
    mode: complex | None = None
    own: float | None = None


#: The ``channel`` of the Lyapunov requirement's :class:`Slack`.
LYAPUNOV = -1
#: The ``channel`` of a payload mode's :class:`Slack`.
PAYLOAD = -2


def _smooth(s: Slack) -> bool:
    """Whether the slack has a gradient (the decay, a payload mode, a disk margin)."""
    return s.channel is None or s.channel == PAYLOAD or s.omega is not None


def required_alpha(gain_margin_db: float) -> float:
    """The balanced disk size α whose gain range is ±``gain_margin_db`` [dB]:
    ``2 (g − 1) / (g + 1)``, g = 10^(dB/20) (6 dB: α = 0.666)."""
    g = 10.0 ** (gain_margin_db / 20.0)
    return 2.0 * (g - 1.0) / (g + 1.0)


def slacks(c: Constraints, gains: Gains) -> list[Slack]:
    """Every requirement's slack at every grid mass: feasible when all are ≥ 0
    (:func:`check`); decay slacks in 1/s, disk-margin slacks relative."""
    loop = lin.closed_loop(conditions=c.conditions, params=c.params, gains=gains)
    alpha_req = required_alpha(c.min_gain_margin_db)

    def disks(m, lifted) -> list[Slack]:  # NumPy, on one BLAS thread: run side by side
        A, B, C, D = lifted
        N = B.shape[1] // 4
        out = []
        for j in range(4):
            sl = slice(j * N, (j + 1) * N)
            alpha, _, w = margins.disk_margin(
                A, B[:, sl], C[sl], D[sl, sl], loop.period, curve=False
            )
            out.append(Slack(m, j, alpha / alpha_req - 1.0, w))
        return out

    per_mass, As, jobs = [], [], {}
    pool = ThreadPoolExecutor(margins.threads_for(c.n_masses))
    # each mass's margins start as soon as its linearisation is there (JAX, in this thread)
    with threadpool_limits(1, "blas"), pool:
        for m in np.linspace(*c.mass_range, c.n_masses):
            m = float(m)
            z, _ = lin.trim(loop, m, gains)
            As.append(np.asarray(lin.jacobian(loop, z, m, gains)))
            rho = float(np.max(np.abs(np.linalg.eigvals(As[-1]))))
            rows = (
                _payload_slacks(c, As[-1], loop, m)
                if c.params.payload is not None
                else [Slack(m, None, -math.log(rho) / loop.period - c.min_decay_rate)]
            )
            if c.min_gain_margin_db > 0.0:
                if rho >= 1.0:  # no margin to speak of: the loop is unstable
                    rows += [Slack(m, j, -1.0) for j in range(4)]
                else:
                    lifted = lin.lifted_sensitivity(loop, z, m, gains)
                    jobs[len(per_mass)] = pool.submit(disks, m, lifted)
            per_mass.append(rows)
        for i, job in jobs.items():
            per_mass[i] += job.result()
    out = [x for rows in per_mass for x in rows]
    if c.lyapunov:
        from ..analysis.lyapunov import common_lyapunov

        stable = all(x.value + c.min_decay_rate > 0.0 for x in out if x.channel is None)
        holds = stable and bool(common_lyapunov(As, loop.period, c.min_decay_rate)["holds_on_grid"])
        out.append(Slack(math.nan, LYAPUNOV, 1.0 if holds else -1.0))
    return out


def _payload_slacks(c: Constraints, A, loop, m: float) -> list[Slack]:
    """The decay slack of the modes but the payload's and one slack per payload mode at the
    mass ``m`` [kg] (:class:`Slack`), from the hyperperiod matrix ``A``."""
    from ..analysis.certificate import mode_decay, split_payload_modes

    modes, rigid = split_payload_modes(A, loop.names, loop.period, c.params, m)
    out = []
    if rigid is not None:
        decay = mode_decay(rigid, loop.period)
        out.append(Slack(m, None, decay - c.min_decay_rate, mode=rigid))
    for _, _, mu, own in modes:
        value = _payload_value(c, mode_decay(mu, loop.period), own)
        out.append(Slack(m, PAYLOAD, value, mode=mu, own=own))
    return out


def _payload_value(c: Constraints, decay, own: float):
    """A payload mode's slack from its decay [1/s] and the part's own ``own`` [1/s]
    (:class:`Slack`): ``decay / own − min_payload_damping``, or the decay where own is 0."""
    return decay / own - c.min_payload_damping if own > 0.0 else decay


#: Slack values closer than this are a tie in :func:`improves` (a plateau).
_TIE = 1e-12


def improves(new: list[Slack], old: list[Slack]) -> bool:
    """Whether phase 1 should take a step from slacks ``old`` to ``new``: their values sorted
    ascending compare lexicographically, ties within :data:`_TIE`. So the step is taken when
    the smallest slack grows, and also when it stays on a plateau while the next ones grow.
    Such a plateau is the disk margins of a loop a payload mode makes unstable: each sits at
    −1 whatever the step, until the mode is stable again. On it, comparing the smallest alone
    rejected every step that damped the mode (lqr on the sloshing sprayer, issue 29 §4)."""
    a, b = sorted(x.value for x in new), sorted(x.value for x in old)
    for x, y in zip(a, b, strict=False):  # a payload mode may join or leave the split
        if abs(x - y) > _TIE:
            return x > y
    return False


def _feasible(s: list[Slack]) -> bool:
    return all(x.value >= 0.0 for x in s)


def check(c: Constraints, gains: Gains) -> tuple[bool, dict]:
    """Whether ``gains`` are feasible, with the worst decay rate [1/s] over the grid (of the
    modes but the payload's, where the loop has a payload part that moves), the smallest
    disk margin α over masses and channels, whether the common Lyapunov matrix holds and
    the smallest ratio of a payload mode's decay to the part's own (each None when not
    required or not there)."""
    s = slacks(c, gains)
    worst = min(x.value for x in s if x.channel is None) + c.min_decay_rate
    disks = [x.value for x in s if x.channel is not None and x.channel not in (LYAPUNOV, PAYLOAD)]
    alpha = (min(disks) + 1.0) * required_alpha(c.min_gain_margin_db) if disks else None
    lyap = [x.value > 0 for x in s if x.channel == LYAPUNOV]
    ratios = [x.value + c.min_payload_damping for x in s if x.channel == PAYLOAD and x.own]
    return _feasible(s), {
        "decay_rate_min": worst,
        "disk_margin_min": alpha,
        "lyapunov": lyap[0] if lyap else None,
        "payload_damping_min": min(ratios) if ratios else None,
    }


def slack_value_and_grad(c: Constraints, param, seed_gains: Gains, theta, s: Slack):
    """The slack ``s`` at θ and its exact gradient with respect to θ (forward mode):
    :func:`agriuav_jax.analysis.linearize.decay_rate` for the decay, and for a margin
    :func:`agriuav_jax.analysis.linearize.disk_margin_at` at the slack's worst frequency (the
    gradient of the margin itself there)."""
    loop = lin.closed_loop(conditions=c.conditions, params=c.params, gains=seed_gains)
    alpha_req = required_alpha(c.min_gain_margin_db)

    def f(th):
        g = param.gains(seed_gains, th)
        if s.mode is not None:  # one mode of a loop with a payload part
            decay = lin.mode_decay_rate(g, s.mass, loop, s.mode)
            if s.channel == PAYLOAD:
                return _payload_value(c, decay, s.own)
            return decay - c.min_decay_rate
        if s.channel is None:
            return lin.decay_rate(g, s.mass, loop) - c.min_decay_rate
        return lin.disk_margin_at(g, s.mass, loop, s.channel, s.omega) / alpha_req - 1.0

    return float(f(theta)), np.asarray(jax.jacfwd(f)(jnp.asarray(theta, jnp.float64)))


def feasible_step(
    c: Constraints, param, seed_gains: Gains, theta, candidate, *, active: int = 3, tries: int = 4
) -> tuple[np.ndarray, bool]:
    """The step from the feasible ``theta`` towards ``candidate``, kept feasible.

    If ``candidate`` is feasible it is returned. Else the step ``u = candidate − θ`` is
    projected onto the half-spaces ``∇s · u ≥ 0`` of the (up to ``active``) slacks it
    violates, their exact gradients taken at θ (:func:`slack_value_and_grad`): the step
    slides along the constraint boundary instead of crossing it. The projected step is
    tried at full length, then halved, up to ``tries`` times; if none is feasible θ stays.

    **Returns:** ``(theta', projected)``: a feasible θ (``theta`` itself at worst) and
    whether the step was projected.
    """
    theta = np.asarray(theta, float)
    cand = np.asarray(candidate, float)
    s = slacks(c, param.gains(seed_gains, jnp.asarray(cand)))
    if _feasible(s):
        return cand, False
    bad = sorted(
        (x for x in s if x.value < 0 and _smooth(x)),
        key=lambda x: x.value,
    )[:active]
    grads = [slack_value_and_grad(c, param, seed_gains, theta, x)[1] for x in bad]
    u = cand - theta
    for _ in range(3):  # a few passes of successive projections onto the half-spaces
        for g in grads:
            gg = float(g @ g)
            if gg > 0 and float(g @ u) < 0:
                u = u - (float(g @ u) / gg) * g
    for k in range(tries):
        trial = np.asarray(param.clip(jnp.asarray(theta + 0.5**k * u)))
        if _feasible(slacks(c, param.gains(seed_gains, jnp.asarray(trial)))):
            return trial, True
    return theta, True


def restore(
    c: Constraints,
    param,
    seed_gains: Gains,
    theta0=None,
    *,
    target: float = 0.01,
    step: float = 0.1,
    max_iter: int = 60,
    active: int = 3,
    progress: Callable[[dict], None] | None = None,
) -> tuple[np.ndarray, list[dict]]:
    """Phase 1: climb from ``theta0`` (default the seed, θ = 0) into the feasible set.

    Maximises the smallest slack (:func:`slacks`) by projected gradient ascent within the
    parametrisation's bounds: each iteration differentiates the ``active`` smallest slacks
    (:func:`slack_value_and_grad`), steps by ``step`` (in θ, the log of the gains) along the
    normalised gradient of their soft minimum, and keeps the step only if the slacks improve
    (:func:`improves`: the smallest grows, or stays on a plateau while the next grow; else
    the step halves). Ends when every slack is at least ``target`` (1/s for the
    decay, relative for the disk margins: a
    buffer, so the guarded tuning that follows does not start on the boundary).

    **Returns:** ``(theta, rows)``: the last accepted θ (feasible when the last row says
    so) and one row per iteration (``min_slack``, ``feasible``, ``step``).
    """
    theta = np.zeros(param.size) if theta0 is None else np.asarray(theta0, float)
    s = slacks(c, param.gains(seed_gains, jnp.asarray(theta)))
    low = min(x.value for x in s)
    rows = [{"iter": 0, "min_slack": low, "feasible": _feasible(s), "step": step}]
    for it in range(1, max_iter + 1):
        if low >= target:
            break
        smooth = [x for x in s if _smooth(x)]  # differentiable
        worst = sorted(smooth, key=lambda x: x.value)[:active]
        vg = [slack_value_and_grad(c, param, seed_gains, theta, x) for x in worst]
        v = np.array([a for a, _ in vg])
        w = np.exp(-(v - v.min()) / max(1e-3, 0.5 * abs(v.min())))
        d = sum(wi * g for wi, (_, g) in zip(w / w.sum(), vg, strict=True))
        norm = float(np.linalg.norm(d))
        if not norm > 0.0:
            break
        while step > 1e-4:
            cand = np.asarray(param.clip(jnp.asarray(theta + step * d / norm)))
            s_new = slacks(c, param.gains(seed_gains, jnp.asarray(cand)))
            if improves(s_new, s):
                theta, s, low = cand, s_new, min(x.value for x in s_new)
                step = min(0.3, 1.5 * step)
                break
            step *= 0.5
        rows.append({"iter": it, "min_slack": low, "feasible": _feasible(s), "step": step})
        if progress is not None:
            progress(rows[-1])
        if step <= 1e-4:
            break
    return theta, rows
