"""A trajectory the vehicle can fly through a mission's waypoints (issue 30 §2, issue 29
§3; docs/missions.md): each leg time-optimal under speed, acceleration and jerk limits
(ruckig), as a reference ``(p, v, a)(t)`` the rollout follows.

Two turn styles, one generator:

- ``"stop"`` (stop-and-turn, as sprayers fly row ends in their slow mode): each leg from
  waypoint ``i`` to ``i + 1`` is a straight line flown from rest to rest; its arc length
  follows ruckig's jerk-limited, time-optimal profile (seven phases of constant jerk)
  within ``speed`` [m/s], ``accel`` [m/s²] and ``jerk`` [m/s³].
- ``"radius"`` (a turn at the speed its radius allows): where a sprayed row ends in an
  unsprayed crossing to the next sprayed row, the vehicle keeps flying. It leaves the row
  and enters the next one along their directions at the turn speed
  ``v_turn = min(speed, √(accel · r))`` of a semicircle of radius ``r`` = half the
  crossing (the spacing): the speed at which such a turn asks exactly ``accel``. The row
  is one ruckig profile from ``v_turn`` (or rest) to ``v_turn`` (or rest) along its line,
  with the full limits; the turn is one ruckig profile of the three axes from the row's
  end state to the next row's start state, each axis within ``accel / √n`` and
  ``jerk / √n`` (``n`` the axes that move), so that the acceleration's norm stays within
  ``accel``. The other legs (to the first row, home) fly rest to rest.

Either way position, velocity and acceleration are continuous everywhere and the
acceleration never exceeds ``accel``: level flight asks a tilt of at most
``atan(accel / g)``. Give ``accel = g tan(θ)`` for a tilt limit θ. The speed limit holds on
each axis of a turn: its norm is bounded by construction only on the straight legs, and
the tests check it on the sprayer's missions, where it stays within ``speed``.

``speed`` is one limit for every leg, or one per leg (a plan's ``DO_CHANGE_SPEED``): each
leg is flown within its own, and a radius turn's speed is within the two rows' and the
crossing's.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from ..io import as_number

__all__ = [
    "PiecewiseJerk",
    "TURNS",
    "advance",
    "arrivals",
    "fly",
    "spray_pieces",
    "stop_and_turn",
    "turn_velocities",
]

#: The turn styles of :func:`fly`.
TURNS = ("stop", "radius")


def advance(p, v, a, j, tau):
    """Position, velocity and acceleration ``tau`` [s] into a piece of constant jerk ``j``
    that starts at ``(p, v, a)``: NumPy or JAX arrays, broadcast together."""
    return (
        p + tau * (v + tau * (a / 2.0 + tau * j / 6.0)),
        v + tau * (a + tau * j / 2.0),
        a + tau * j,
    )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class PiecewiseJerk:
    """A reference of constant-jerk pieces: piece ``i`` starts at time ``t0[i]`` [s] (N,)
    with position ``p0[i]`` [m], velocity ``v0[i]`` [m/s], acceleration ``a0[i]`` [m/s²] and
    jerk ``j[i]`` [m/s³], each (N, 3); the last piece holds. Pieces past the end (a padding
    to a fixed ``N``, so that missions of one capacity share a compiled program) start at
    ``+inf``. Called as ``ref(t) -> (p, v, a)``, each (3,), like the references of SPEC §5."""

    t0: Array
    p0: Array
    v0: Array
    a0: Array
    j: Array

    def __call__(self, t: ArrayLike) -> tuple[Array, Array, Array]:
        t = jnp.asarray(t)
        t0, p0, v0, a0, j = (jnp.asarray(x) for x in (self.t0, self.p0, self.v0, self.a0, self.j))
        i = jnp.clip(jnp.searchsorted(t0, t, side="right") - 1, 0, t0.shape[0] - 1)
        tau = jnp.maximum(t - t0[i], 0.0)
        return advance(p0[i], v0[i], a0[i], j[i], tau)

    @property
    def duration(self) -> float:
        """The time [s] at which the last piece (the hold at the last waypoint) starts."""
        t0 = np.asarray(self.t0)
        return float(t0[np.isfinite(t0)][-1])


def _ruckig(start, stop, v_start, v_stop, speed, accel, jerk):
    """ruckig's time-optimal profile of the axes (D,) from ``(start, v_start)`` to ``(stop,
    v_stop)``, at rest in acceleration at both ends, within the per-axis limits: the
    constant-jerk pieces ``(durations (N,), p0, v0, a0, j (N, D))``."""
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    dofs = len(start)
    inp = InputParameter(dofs)
    inp.current_position, inp.current_velocity = list(start), list(v_start)
    inp.current_acceleration = [0.0] * dofs
    inp.target_position, inp.target_velocity = list(stop), list(v_stop)
    inp.target_acceleration = [0.0] * dofs
    inp.max_velocity, inp.max_acceleration = [speed] * dofs, [accel] * dofs
    inp.max_jerk = [jerk] * dofs
    traj = Trajectory(dofs)
    result = Ruckig(dofs).calculate(inp, traj)
    if result != Result.Working:
        raise ValueError(f"no trajectory from {list(start)} to {list(stop)}: ruckig says {result}")
    if dofs == 1:  # one axis: its seven phases as they are
        prof = traj.profiles[0][0]
        keep = [n for n in range(7) if prof.t[n] > 0.0]
        return (
            [prof.t[n] for n in keep],
            *(
                [np.asarray([arr[n]], float) for n in keep]
                for arr in (prof.p, prof.v, prof.a, prof.j)
            ),
        )
    # the phases of every axis (each 7 of constant jerk), merged: between two consecutive
    # boundaries every axis's jerk is constant
    ends = [np.concatenate([[0.0], np.cumsum(p.t)]) for p in traj.profiles[0]]
    marks = np.unique(np.concatenate(ends + [[traj.duration]]))
    marks = marks[marks <= traj.duration]
    durations, p0, v0, a0, jj = [], [], [], [], []
    for lo, hi in zip(marks[:-1], marks[1:], strict=True):
        if hi - lo <= 1e-12:
            continue
        state = []  # each axis's (p, v, a, j) at lo, from the phase that holds (lo, hi)
        for prof, e in zip(traj.profiles[0], ends, strict=True):
            n = min(int(np.searchsorted(e, 0.5 * (lo + hi), side="right")) - 1, 6)
            tau = lo - e[n]
            p, v, a, j = prof.p[n], prof.v[n], prof.a[n], prof.j[n]
            if tau > 0.0:  # a boundary of another axis: this axis's phase evaluated there
                p, v, a = advance(p, v, a, j, tau)
            state.append((p, v, a, j))
        p, v, a, j = (np.asarray(x, float) for x in zip(*state, strict=True))
        durations.append(hi - lo)
        p0.append(p)
        v0.append(v)
        a0.append(a)
        jj.append(j)
    return durations, p0, v0, a0, jj


def _check(pts, speed, accel, jerk) -> tuple[np.ndarray, np.ndarray]:
    """The waypoints (W, 3) and each leg's speed limit (W - 1,) [m/s], or ``ValueError``
    naming what is not valid."""
    pts = np.asarray(pts, float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise ValueError(f"waypoints must be (W >= 2, 3), got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("waypoints must be finite")
    for name, v in (("accel", accel), ("jerk", jerk)):
        if as_number(v, name) <= 0.0:
            raise ValueError(f"{name} must be > 0, got {v}")
    return pts, _leg_speeds(pts, speed)


def _leg_speeds(pts, speed) -> np.ndarray:
    """``speed`` [m/s] as one limit per leg (W - 1,): a number for every leg, or one per
    leg (a plan's ``DO_CHANGE_SPEED``)."""
    if np.ndim(speed) == 0:
        if as_number(speed, "speed") <= 0.0:
            raise ValueError(f"speed must be > 0, got {speed}")
        return np.full(len(pts) - 1, float(speed))
    legs = np.asarray(speed, float)
    if legs.shape != (len(pts) - 1,):
        raise ValueError(f"speed needs a number or one per leg ({len(pts) - 1},), got {legs.shape}")
    if not np.all(np.isfinite(legs) & (legs > 0.0)):
        raise ValueError(f"speed must be > 0 on every leg, got {legs.tolist()}")
    return legs


def _flags(pts, spray) -> np.ndarray:
    on = np.asarray(spray, bool)
    if on.shape != (len(pts) - 1,):
        raise ValueError(f"spray needs one flag per leg ({len(pts) - 1},), got {on.shape}")
    return on


def turn_velocities(waypoints, spray, speed, accel: float) -> np.ndarray:
    """The velocity [m/s] (W, 3) at each waypoint under the ``"radius"`` turn style (module
    docstring): along the row at ``min(speed, √(accel · r))``, ``r`` half the crossing,
    where a sprayed row meets an unsprayed crossing to another sprayed row; zero elsewhere
    (the first and last waypoints, a row that starts or ends the spraying). ``speed``: a
    number, or one per leg (W - 1,), where the turn speed is within the two rows' and the
    crossing's."""
    pts = np.asarray(waypoints, float)
    on = _flags(pts, spray)
    legs = _leg_speeds(pts, speed)
    out = np.zeros_like(pts)
    for k in range(1, len(pts) - 2):  # leg k crosses from the end of row k-1 to row k+1
        if on[k] or not (on[k - 1] and on[k + 1]):
            continue
        rows = [pts[k] - pts[k - 1], pts[k + 2] - pts[k + 1]]
        r = 0.5 * float(np.linalg.norm(pts[k + 1] - pts[k]))
        if r == 0.0 or min(np.linalg.norm(d) for d in rows) == 0.0:
            continue
        v_turn = min(float(np.min(legs[k - 1 : k + 2])), math.sqrt(float(accel) * r))
        out[k] = v_turn * rows[0] / np.linalg.norm(rows[0])
        out[k + 1] = v_turn * rows[1] / np.linalg.norm(rows[1])
    return out


def _pieces(pts: np.ndarray, speed, accel: float, jerk: float, through=None, dwell=None):
    """The constant-jerk pieces through ``pts``, leg k within ``speed[k]`` (W - 1,) [m/s],
    with the waypoint velocities ``through``
    (W, 3) (default: at rest at each, stop-and-turn) and a hold of ``dwell`` (W,) [s] at
    each (default none): lists of ``t0``, ``p0``, ``v0``, ``a0``, ``j`` and the leg (index
    of the waypoint it leaves, a hold the leg's that arrives there; -1: the final hold) of
    each piece; and the time [s] each waypoint is reached (W,)."""
    through = np.zeros_like(pts) if through is None else np.asarray(through, float)
    t0, p0, v0, a0, jj, legs = [], [], [], [], [], []
    clock, arrive = 0.0, [0.0]
    for k in range(len(pts) - 1):
        delta = pts[k + 1] - pts[k]
        length = float(np.linalg.norm(delta))
        if length > 0.0:  # the same waypoint twice: no leg to fly (its hold still kept)
            clock = _leg(pts, speed, accel, jerk, through, k, clock, (t0, p0, v0, a0, jj, legs))
        arrive.append(clock)
        if dwell is not None and dwell[k + 1] > 0.0 and k + 1 < len(pts) - 1:
            t0.append(clock)  # at rest at waypoint k + 1 for its dwell
            p0.append(pts[k + 1])
            for arr in (v0, a0, jj):
                arr.append(np.zeros(3))
            legs.append(k)
            clock += float(dwell[k + 1])
    t0.append(clock)  # the hold at the last waypoint
    p0.append(pts[-1])
    for arr in (v0, a0, jj):
        arr.append(np.zeros(3))
    legs.append(-1)
    return t0, p0, v0, a0, jj, legs, arrive


def _leg(pts, speed, accel: float, jerk: float, through, k: int, clock: float, out) -> float:
    """The pieces of leg ``k`` (waypoint k to k + 1, of non-zero length) appended to ``out``
    (the lists ``t0, p0, v0, a0, j, legs`` of :func:`_pieces`) from ``clock`` [s]; returns
    the clock at its end."""
    t0, p0, v0, a0, jj, legs = out
    delta = pts[k + 1] - pts[k]
    length = float(np.linalg.norm(delta))
    u = delta / length
    va, vb = through[k], through[k + 1]
    along = [float(va @ u), float(vb @ u)]
    if all(np.allclose(v, s * u, atol=1e-9) for v, s in zip((va, vb), along, strict=True)):
        # along the line (a row, or rest to rest): one axis, the full limits
        durs, pos, vel, acc, jer = _ruckig(
            [0.0], [length], along[:1], along[1:], speed[k], accel, jerk
        )
        pos = [pts[k] + x[0] * u for x in pos]
        vel, acc, jer = ([x[0] * u for x in arr] for arr in (vel, acc, jer))
    else:  # a turn: every moving axis within limit / sqrt(n), the norm within the limit
        moving = (np.abs(delta) > 0) | (np.abs(va) > 0) | (np.abs(vb) > 0)
        shrink = 1.0 / math.sqrt(max(1, int(moving.sum())))
        durs, pos, vel, acc, jer = _ruckig(
            pts[k], pts[k + 1], va, vb, speed[k], accel * shrink, jerk * shrink
        )
    for n, dur in enumerate(durs):
        t0.append(clock)
        p0.append(pos[n])
        v0.append(vel[n])
        a0.append(acc[n])
        jj.append(jer[n])
        legs.append(k)
        clock += dur
    return clock


def _dwell(pts, dwell, through):
    if dwell is None:
        return None
    d = np.asarray(dwell, float)
    if d.shape != (len(pts),):
        raise ValueError(f"dwell needs one time per waypoint ({len(pts)},), got {d.shape}")
    if not np.all(np.isfinite(d) & (d >= 0.0)):
        raise ValueError("dwell must be finite and >= 0 s")
    if through is not None and np.any((d > 0.0) & np.any(through != 0.0, axis=1)):
        raise ValueError("dwell at a waypoint the radius turns fly through")
    return d


def _through(pts, spray, speed, accel, turn):
    if turn not in TURNS:
        raise ValueError(f"turn must be one of {list(TURNS)}, got {turn!r}")
    if turn == "stop":
        return None
    if spray is None:
        raise ValueError("turn = 'radius' needs the spray flags: the rows are the sprayed legs")
    return turn_velocities(pts, spray, speed, accel)


def fly(
    waypoints,
    speed,
    accel: float,
    jerk: float,
    capacity: int | None = None,
    *,
    spray=None,
    turn: str = "stop",
    dwell=None,
) -> PiecewiseJerk:
    """The trajectory through ``waypoints`` (W, 3) [m] within ``speed`` [m/s] (a number,
    or one per leg (W - 1,): leg k, to waypoint k + 1, within ``speed[k]``), ``accel``
    [m/s²] and ``jerk`` [m/s³], starting at rest at the first at t = 0, with the turn style
    ``turn`` (:data:`TURNS`, module docstring; ``"radius"`` needs ``spray`` (W - 1,), the
    legs flown with the spray on: the rows); ``dwell`` (W,) [s]: a hold at rest at each
    waypoint (a refill at home). ``capacity``: pad to this many pieces (``ValueError`` if
    too few). **Raises:** ``ValueError`` naming the limit or the waypoint that is not
    valid."""
    pts, legs = _check(waypoints, speed, accel, jerk)
    through = _through(pts, spray, legs, accel, turn)
    hold = _dwell(pts, dwell, through)
    t0, p0, v0, a0, jj, _, _ = _pieces(pts, legs, accel, jerk, through, hold)
    n = len(t0)
    if capacity is not None:
        if capacity < n:
            raise ValueError(f"capacity {capacity} is below the {n} pieces this mission needs")
        pad = capacity - n
        t0 += [np.inf] * pad
        p0 += [pts[-1]] * pad
        for arr in (v0, a0, jj):
            arr += [np.zeros(3)] * pad
    # NumPy float64 leaves: the host's planning (the tank, the refills, the rows flown) keeps
    # the times exact over hours of flight; a jitted rollout takes them in its own precision
    return PiecewiseJerk(*(np.asarray(x, float) for x in (t0, p0, v0, a0, jj)))


def arrivals(waypoints, speed, accel: float, jerk: float, *, spray=None, turn: str = "stop",
             dwell=None) -> np.ndarray:  # fmt: skip
    """When :func:`fly` (same arguments) reaches each waypoint: (W,) [s], the first at 0;
    a waypoint's hold starts then."""
    pts, legs = _check(waypoints, speed, accel, jerk)
    through = _through(pts, spray, legs, accel, turn)
    return np.asarray(_pieces(pts, legs, accel, jerk, through, _dwell(pts, dwell, through))[6])


def stop_and_turn(
    waypoints, speed, accel: float, jerk: float, capacity: int | None = None
) -> PiecewiseJerk:
    """:func:`fly` with ``turn = "stop"``: at rest at every waypoint."""
    return fly(waypoints, speed, accel, jerk, capacity)


def spray_pieces(
    waypoints,
    spray,
    speed,
    accel: float,
    jerk: float,
    capacity: int | None = None,
    *,
    turn: str = "stop",
    dwell=None,
) -> np.ndarray:
    """Which pieces of :func:`fly` (same arguments) fly with the spray on: ``spray`` (W -
    1,) bool, leg ``k`` (to waypoint ``k + 1``) sprayed or not, as a plan's
    :attr:`~agriuav_jax.mission.plan.Waypoint.spray` gives it for the waypoint it flies to.
    **Returns:** (N,) bool, False for the final hold and the padding."""
    pts, speeds = _check(waypoints, speed, accel, jerk)
    on = _flags(pts, spray)
    through = _through(pts, on, speeds, accel, turn)
    hold = _dwell(pts, dwell, through)
    legs = np.asarray(_pieces(pts, speeds, accel, jerk, through, hold)[5])
    flags = np.where(legs >= 0, on[np.maximum(legs, 0)], False)
    if capacity is not None:
        flags = np.concatenate([flags, np.zeros(max(0, capacity - len(flags)), bool)])
    return flags
