"""A field's plan as continuous parameters the sortie is differentiable in (issue 50 §1;
docs/plan-optimisation.md).

The route is planned once (:func:`~agriuav_jax.mission.spraying.plan_field`: rows,
stop-and-turn ruckig trajectory, tank) for the nominal spacing and height. The parameters
then move it, as traceable JAX functions, without planning it again:

- ``offsets`` (K,) [m]: row ``k`` shifted across the track by ``offsets[k]`` (along the
  unit vector ``across`` from the first row towards the second): drift compensation, a
  row placed upwind of where its swath should land;
- ``spacing`` [m]: the change of the row spacing, row ``k`` of ``K`` moved
  ``(k − (K − 1)/2) · spacing`` across (the rows fan out from the middle one, so the route
  stays centred on the field); the pump meters for the new swath, so the liquid per metre
  of track scales with it (:func:`scaled_masses`);
- ``height`` [m]: the change of the spraying height, everywhere.

On a row the shift is that row's; on the crossing from row ``k`` to row ``k + 1`` it
blends from one to the other along a quintic ``S(u) = 10u³ − 15u⁴ + 6u⁵`` of the
crossing's time, so the reference stays at rest at both ends (``S' = S'' = 0``) and its
velocity and acceleration are the route's plus the blend's exact derivatives. The number
of rows is the plan's: a discrete choice left to an outer search (docs/decisions.md).
The headland laps (``FieldMission.headland_passes``), flown before the rows, are moved by
the height and by their own parameter:

- ``laps`` (L,) [m]: lap leg ``l`` (of every lap's legs, in flying order) shifted by
  ``laps[l]`` along its left normal. Each corner moves where its two legs' shifted lines
  meet (``n_a · x = δ_a``, ``n_b · x = δ_b``; a ring's first and last point are one
  corner), and each leg blends from its start's move to its end's along the same quintic
  of its time (a lap is flown stop-and-turn, at rest at every corner), so a leg moved
  alone stays straight and parallel to itself. ``None`` (or no laps): the laps as planned.

The transit from the laps into the first row blends from the last lap corner's move into
the first row's shift. A blend of a displacement ``Δ`` over a leg of ``T`` seconds adds at
most ``(10/√3) |Δ| / T²`` to the reference's acceleration (``max |S''| = 10/√3`` at
``u = (3 − √3)/6``): :func:`blend_peaks`, which the optimiser keeps within the share of the
trajectory's acceleration limit the route leaves free (``PlanBounds.accel_reserve``), so
the moved route asks no more tilt than the trajectory allows. The spray's extent along
each row is the last parameter:

- ``ends`` (K, 2) [m]: row ``k``'s spray turns on ``ends[k, 0]`` past its start and off
  ``ends[k, 1]`` before its end (each ≥ 0, together at most the row's length: a row may be
  left unsprayed; clipped there). The route is flown as planned; the pump is off on the
  cut lengths, so the mass history releases ``c_k (ends[k, 0] + ends[k, 1])`` less on row
  ``k`` (``c_k`` [kg/m] the row's planned release per metre; the flow follows the ground
  speed: :mod:`~agriuav_jax.mission.tank`). At a knot of the mass history on row ``k``,
  ``D`` [m] along it, the row has released ``c_k (clip(D, b, L − e) − b)`` instead of
  ``c_k D``: piecewise linear in the cuts, so the loss has their gradient. The cuts can
  only shorten the sprayed line: the row's ends are the route's waypoints, where the
  vehicle is at rest. ``None``: the spray on along the whole row.

:func:`shifted` gives the reference, :func:`scaled_masses` the mass history, both
``(params) →`` traceable, so ``jax.grad`` of a sortie's loss reaches the parameters
through the rollout and the deposit (:func:`~agriuav_jax.mission.spraying.fly_draw` with
``reference``).
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .trajectory import arrivals

__all__ = [
    "PlanParams",
    "Lanes",
    "lanes_of",
    "shifted",
    "scaled_masses",
    "nominal",
    "row_shifts",
    "moved_route",
    "lap_moves",
    "row_cuts",
    "kept_by_cuts",
    "blend_peaks",
    "BLEND_PEAK",
]

#: The largest ``|S''(u)|`` of the quintic blend, at ``u = (3 − √3)/6``: ``10/√3``.
BLEND_PEAK = 10.0 / 3.0**0.5


class PlanParams(NamedTuple):
    """The plan's continuous parameters (module docstring), a pytree: ``offsets`` (K,) [m],
    ``spacing`` [m], ``height`` [m], ``laps`` (L,) [m] (None: no lap is moved) and ``ends``
    (K, 2) [m] (None: each row sprayed end to end), each a change from the planned route
    (zeros: the route as planned)."""

    offsets: jax.Array
    spacing: jax.Array
    height: jax.Array
    laps: jax.Array | None = None
    ends: jax.Array | None = None


class Lanes(NamedTuple):
    """What :func:`shifted` needs of a planned route, computed once in NumPy: ``times``
    (W,) [s] when the reference reaches each waypoint, ``row`` (W - 1,) the row each leg
    belongs to (a crossing: the row it leaves; −1 for the headland laps and the transit
    from them into the first row), ``crossing`` (W - 1,) bool, ``across`` (3,) the unit
    vector from the first row towards the second (horizontal), ``rows`` K, ``spacing`` [m]
    and ``height`` [m] the route's own, and ``lead`` the waypoints before the first row's
    start (the headland laps', which the row offsets and the spacing do not move, and a
    lead-in's first point, its hold flown where the first row's shift puts it);
    ``lap_normals`` (L, 2) the lap legs' left unit normals (north, west) and
    ``lap_corners`` (W, 2) the two lap legs whose lines meet at each waypoint (−1: none,
    a row's or a crossing's), and ``departs`` (W,) [s] when the reference leaves each
    waypoint (its arrival plus its hold: a leg's blend starts then; None: no holds);
    for the row ends' cuts, ``row_length`` (K,) [m] and ``row_release`` (K,) [kg/m] (each
    row's length and planned release per metre), and for each knot of the plan's mass
    history (its ``sortie.profile``, (N,)) ``knot_row`` (N,) the row it is on or last
    left (−1: before the first) and ``knot_along`` (N,) [m] how far along that row."""

    times: np.ndarray
    row: np.ndarray
    crossing: np.ndarray
    across: np.ndarray
    rows: int
    spacing: float
    height: float
    lead: int = 0
    lap_normals: np.ndarray = np.zeros((0, 2))
    lap_corners: np.ndarray | None = None
    departs: np.ndarray | None = None
    row_length: np.ndarray | None = None
    row_release: np.ndarray | None = None
    knot_row: np.ndarray | None = None
    knot_along: np.ndarray | None = None

    @property
    def laps(self) -> int:
        """The number of lap legs L (the ``laps`` parameter's length)."""
        return len(self.lap_normals)


def lanes_of(plan, mission) -> Lanes:
    """The :class:`Lanes` of ``plan`` (a field's :class:`~agriuav_jax.mission.spraying.
    SprayPlan` from ``mission``, its rows flown stop-and-turn, without refills).
    **Raises:** ``ValueError`` for a plan's own path, turns flown through or refills
    (their legs are not a field's rows and crossings)."""
    if mission.waypoints is not None or mission.turn != "stop" or mission.refill is not None:
        raise ValueError(
            "plan parameters move a field's rows flown stop-and-turn without refills "
            "(FieldMission.waypoints, .turn, .refill)"
        )
    wps = np.asarray(plan.waypoints, float)
    hold = None  # the lead-in: a hold at the route's first waypoint, planned twice
    if mission.lead_in:
        hold = np.zeros(len(wps))
        hold[1] = float(mission.lead_in)
    times = arrivals(wps, plan.speeds, mission.accel, mission.jerk, dwell=hold)
    legs, lead = len(wps) - 1, int(plan.lead)
    rel = np.arange(legs) - lead  # the legs from the first row's start
    # row, crossing, row, ...; and the transit from the laps into the first row
    crossing = ((rel >= 0) & (rel % 2 == 1)) | (rel == -1)
    row = np.where(rel >= 0, rel // 2, -1)  # the headland laps': -1, not moved
    k = len(plan.rows)
    mid = np.asarray(plan.rows, float).mean(axis=1)  # (K, 2)
    if k > 1:
        d = mid[1] - mid[0]
        along = plan.rows[0, 1] - plan.rows[0, 0]
        along = along / max(np.linalg.norm(along), 1e-12)
        d = d - (d @ along) * along  # across the track
        across = d / max(np.linalg.norm(d), 1e-12)
    else:  # one row: across is its left
        along = plan.rows[0, 1] - plan.rows[0, 0]
        across = np.array([-along[1], along[0]]) / max(np.linalg.norm(along), 1e-12)
    normals, corners = _lap_legs(wps[:, :2], np.asarray(plan.spray, bool), lead)
    departs = None if hold is None else times + hold
    cuts = _row_knots(plan, wps, times if departs is None else departs, times, lead)
    return Lanes(times, row, crossing, np.array([across[0], across[1], 0.0]), k,
                 float(mission.spacing), float(plan.height), lead, normals, corners,
                 departs, *cuts)  # fmt: skip


def _row_knots(plan, wps: np.ndarray, leave: np.ndarray, arrive: np.ndarray, lead: int):
    """For :func:`scaled_masses`' row-end cuts: each row's length (K,) [m] and planned
    release per metre (K,) [kg/m] (its mass history's drop from leaving the row's start to
    arriving at its end, over its length), and for each knot of the mass history the row
    it is on or last left (N,) (−1: before the first row) and how far along that row (N,)
    [m] (the reference's position projected on it, within [0, length])."""
    prof = plan.sortie.profile
    t = np.asarray(prof.times, float)
    mass = np.asarray(prof.masses, float)
    k = len(plan.rows)
    legs = lead + 2 * np.arange(k)  # row r is leg lead + 2r: waypoint j to j + 1
    start, end = wps[legs, :2], wps[legs + 1, :2]
    length = np.linalg.norm(end - start, axis=1)
    unit = (end - start) / np.maximum(length, 1e-12)[:, None]
    drop = np.interp(leave[legs], t, mass) - np.interp(arrive[legs + 1], t, mass)
    release = np.where(length > 1e-9, drop / np.maximum(length, 1e-12), 0.0)
    leg = np.searchsorted(arrive, t, side="right") - 1 - lead  # from the first row's start
    row = np.where(leg >= 0, np.minimum(leg // 2, k - 1), -1)
    r = np.maximum(row, 0)
    p = np.asarray(jax.vmap(lambda s: plan.ref(s)[0])(jnp.asarray(t)), float)[:, :2]
    on = ((p - start[r]) * unit[r]).sum(axis=1)
    along = np.where(leg % 2 == 0, np.clip(on, 0.0, length[r]), length[r])  # left: its length
    return length, release, row.astype(int), np.where(row >= 0, along, 0.0)


def _lap_legs(pts: np.ndarray, spray: np.ndarray, lead: int) -> tuple[np.ndarray, np.ndarray]:
    """The lap legs among the first ``lead`` legs of the route ``pts`` (W, 2) [m] (those
    sprayed, of non-zero length): their left unit normals (L, 2), and for each waypoint
    the two lap legs that meet there (W, 2), −1 where none does. A ring's closing point and
    its start are one corner (its last leg and its first); a lead-in's first point, a
    hover at the first lap's start, takes that start's legs."""
    W = len(pts)
    legs = [j for j in range(min(lead, W - 1))
            if spray[j] and np.linalg.norm(pts[j + 1] - pts[j]) > 1e-9]  # fmt: skip
    index = {j: i for i, j in enumerate(legs)}
    normals = np.zeros((len(legs), 2))
    for i, j in enumerate(legs):
        d = (pts[j + 1] - pts[j]) / np.linalg.norm(pts[j + 1] - pts[j])
        normals[i] = [-d[1], d[0]]
    corners = np.full((W, 2), -1, int)
    rings, ring = [], []  # runs of consecutive lap legs: one ring each
    for j in legs:
        if ring and j != ring[-1] + 1:
            rings.append(ring)
            ring = []
        ring.append(j)
    rings += [ring] if ring else []
    for ring in rings:
        first, last = index[ring[0]], index[ring[-1]]
        corners[ring[0]] = (last, first)  # the start: the ring's last leg meets its first
        for a, b in zip(ring[:-1], ring[1:], strict=True):
            corners[b] = (index[a], index[b])
        corners[ring[-1] + 1] = (last, first)  # the closing point: the same corner
    if rings and rings[0][0] > 0 and corners[rings[0][0] - 1, 0] < 0:  # a lead-in's hover
        corners[: rings[0][0]] = corners[rings[0][0]]
    return normals, corners


def nominal(lanes: Lanes, dtype=None, ends: bool = False) -> PlanParams:
    """The route as planned: every change zero (with ``ends``, the row ends' cuts too;
    without, None: the rows sprayed end to end)."""
    dtype = jnp.result_type(float) if dtype is None else dtype
    zero = jnp.zeros((), dtype)
    laps = jnp.zeros(lanes.laps, dtype) if lanes.laps else None
    cuts = jnp.zeros((lanes.rows, 2), dtype) if ends else None
    return PlanParams(jnp.zeros(lanes.rows, dtype), zero, zero, laps, cuts)


def _blend(u):
    """``S(u) = 10u³ − 15u⁴ + 6u⁵`` and its first two derivatives in ``u``."""
    s = u**3 * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u**2 * (1.0 - u) ** 2
    dds = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u)
    return s, ds, dds


def row_shifts(lanes: Lanes, params: PlanParams) -> jax.Array:
    """Each row's shift across the track (K,) [m]: its offset and its share of the
    spacing's change (module docstring)."""
    k = jnp.arange(lanes.rows)
    return params.offsets + (k - 0.5 * (lanes.rows - 1)) * params.spacing


def moved_route(plan, lanes: Lanes, params: PlanParams):
    """``plan`` (a :class:`~agriuav_jax.mission.spraying.SprayPlan` of a field's rows)
    with its rows, waypoints and height where ``params`` move them: what a ground station
    flies (:func:`~agriuav_jax.mission.plan_writer.job_plan`); NumPy."""
    shift = np.asarray(row_shifts(lanes, params), float)
    across, up = lanes.across, float(params.height)
    rows = np.asarray(plan.rows, float) + (shift[:, None, None] * across[None, None, :2])
    # each waypoint where the moved reference is when it gets there (the laps unmoved, a
    # lead-in's hold with the first row)
    at = jax.vmap(lambda t: shifted(plan.ref, lanes, params)(t)[0])
    wps = np.asarray(plan.waypoints, float).copy()
    wps[:, :3] = np.asarray(at(jnp.asarray(lanes.times)), float)
    moved = dataclasses.replace(plan, rows=rows, waypoints=wps, height=plan.height + up)
    return moved if params.ends is None else _cut_route(moved, lanes, params.ends)


def _cut_route(plan, lanes: Lanes, ends):
    """``plan`` (moved) with each row's leg split where its spray turns on and off
    (``ends`` (K, 2) [m], :func:`row_cuts`): the cut lengths flown with the spray off, the
    rows (K, 2, 2) the sprayed lines (a row cut whole: both ends at its on point); NumPy."""
    b, e = (np.asarray(x, float) for x in row_cuts(lanes, jnp.asarray(ends)))
    wps, spray, speeds = plan.waypoints, plan.spray, plan.speeds
    rows = np.asarray(plan.rows, float).copy()
    first = {lanes.lead + 2 * k: k for k in range(lanes.rows)}  # a row's leg: its index
    out_w, out_s, out_v = [wps[0]], [], []
    for j in range(len(wps) - 1):
        k = first.get(j)
        if k is None:
            out_w.append(wps[j + 1])
            out_s.append(spray[j])
            out_v.append(speeds[j])
            continue
        a, z = wps[j], wps[j + 1]
        length = float(lanes.row_length[k])
        u = (z - a) / max(length, 1e-12)
        on, off = a + b[k] * u, z - e[k] * u
        pieces = [(on, False, b[k]), (off, True, length - b[k] - e[k]), (z, False, e[k])]
        for point, flag, size in pieces:
            if size > 1e-6:
                out_w.append(point)
                out_s.append(bool(flag and spray[j]))
                out_v.append(speeds[j])
        near = np.linalg.norm(rows[k] - a[:2], axis=1)  # which of the row's ends is its start
        start = int(np.argmin(near))
        sprayed = length - b[k] - e[k] > 1e-6
        rows[k, start], rows[k, 1 - start] = on[:2], (off if sprayed else on)[:2]
    return dataclasses.replace(
        plan, rows=rows, waypoints=np.asarray(out_w), spray=np.asarray(out_s, bool),
        speeds=np.asarray(out_v, float),
    )  # fmt: skip


def shifted(ref, lanes: Lanes, params: PlanParams):
    """The reference ``ref`` (the planned route's, ``t -> (p, v, a)`` each (3,)) moved by
    ``params`` (module docstring): a callable of the same signature, traceable in ``t``
    and ``params``."""
    times = jnp.asarray(lanes.times)
    leave = times if lanes.departs is None else jnp.asarray(lanes.departs)
    row = jnp.asarray(lanes.row)
    crossing = jnp.asarray(lanes.crossing)
    across = jnp.asarray(lanes.across)
    up = jnp.array([0.0, 0.0, 1.0])
    # index r + 1: the headland laps' legs (row −1) keep shift 0
    shift = jnp.concatenate([jnp.zeros(1, params.offsets.dtype), row_shifts(lanes, params)])
    last = lanes.rows
    corner = None
    if lanes.laps and params.laps is not None:
        corner = lap_moves(lanes, params.laps)  # (W, 2)

    def moved(t):
        p, v, a = ref(t)
        dtype = p.dtype
        j = jnp.clip(jnp.searchsorted(times, t, side="right") - 1, 0, row.shape[0] - 1)
        r = row[j]
        start, end = leave[j], times[j + 1]  # a hold at the leg's start: the blend after it
        span = jnp.maximum(end - start, 1e-9)
        u = jnp.clip((t - start) / span, 0.0, 1.0)
        s, ds, dds = _blend(u)
        here = shift[r + 1]
        step = shift[jnp.minimum(r + 2, last)] - here
        on = crossing[j]
        d = here + jnp.where(on, step * s, 0.0)
        dv = jnp.where(on, step * ds / span, 0.0)
        da = jnp.where(on, step * dds / span**2, 0.0)
        p = p + (d * across + params.height * up).astype(dtype)
        if corner is not None:  # the laps' legs: each from its start's move to its end's
            gap = corner[j + 1] - corner[j]
            lap = jnp.concatenate([corner[j] + gap * s, jnp.zeros(1, gap.dtype)])
            lap_v = jnp.concatenate([gap * ds / span, jnp.zeros(1, gap.dtype)])
            lap_a = jnp.concatenate([gap * dds / span**2, jnp.zeros(1, gap.dtype)])
            p, v, a = p + lap.astype(dtype), v + lap_v.astype(dtype), a + lap_a.astype(dtype)
        return p, v + (dv * across).astype(dtype), a + (da * across).astype(dtype)

    return moved


def blend_peaks(lanes: Lanes, params: PlanParams) -> jax.Array:
    """The largest acceleration [m/s²] (W − 1,) each leg's blend adds to the reference's:
    ``BLEND_PEAK · |Δ| / T²``, ``Δ`` (2,) the horizontal displacement the leg blends
    through (a crossing's change of row shift along ``across``, a lap leg's change of
    corner move) and ``T`` [s] the leg's time from leaving its waypoint to reaching the
    next; 0 on the rows (their shift is constant), where nothing moves and on a leg of no
    time (the reference never flies it: a lead-in's first point is its row's start);
    traceable."""
    times = jnp.asarray(lanes.times)
    leave = times if lanes.departs is None else jnp.asarray(lanes.departs)
    shift = jnp.concatenate([jnp.zeros(1, params.offsets.dtype), row_shifts(lanes, params)])
    row = np.asarray(lanes.row)
    here = shift[row + 1]
    step = jnp.where(jnp.asarray(lanes.crossing), shift[np.minimum(row + 2, lanes.rows)] - here, 0)
    disp = step[:, None] * jnp.asarray(lanes.across[:2])[None, :]
    if lanes.laps and params.laps is not None:
        corner = lap_moves(lanes, params.laps)
        disp = disp + (corner[1:] - corner[:-1]).astype(disp.dtype)
    span = times[1:] - leave[:-1]
    size = jnp.sqrt(jnp.sum(disp * disp, axis=1))
    flown = span > 1e-9  # a leg of no time (a lead-in's repeated point) is never flown
    return jnp.where(flown, BLEND_PEAK * size / jnp.where(flown, span, 1.0) ** 2, 0.0)


def lap_moves(lanes: Lanes, laps) -> jax.Array:
    """Each waypoint's move (W, 2) [m] (north, west) by the lap legs' shifts ``laps`` (L,)
    [m]: where its two legs' shifted lines meet (zero for a row's or a crossing's; a corner
    of two parallel legs moves by their mean shift along their normal); traceable."""
    n = jnp.asarray(lanes.lap_normals)
    pairs = jnp.asarray(lanes.lap_corners)
    a, b = jnp.maximum(pairs[:, 0], 0), jnp.maximum(pairs[:, 1], 0)
    na, nb = n[a], n[b]  # (W, 2)
    da, db = laps[a], laps[b]
    det = na[:, 0] * nb[:, 1] - na[:, 1] * nb[:, 0]
    par = jnp.abs(det) < 1e-6  # parallel legs (a straight corner): their mean shift
    safe = jnp.where(par, 1.0, det)
    x = (da * nb[:, 1] - db * na[:, 1]) / safe
    y = (na[:, 0] * db - nb[:, 0] * da) / safe
    mean = 0.5 * (da + db)[:, None] * na
    move = jnp.where(par[:, None], mean, jnp.stack([x, y], axis=1))
    return jnp.where((pairs[:, :1] >= 0), move, 0.0)


def scaled_masses(masses, lanes: Lanes, params: PlanParams, dry: float):
    """A mass history's masses (N,) [kg] (the planned route's, full at take-off, at its
    knots) with the liquid the row ends' cuts keep in the tank (``params.ends``, module
    docstring) and the liquid released so far scaled by the spacing's change (the pump
    meters for the new swath: ``(spacing + Δ) / spacing``), never below the ``dry`` mass
    [kg]; traceable."""
    masses = jnp.asarray(masses)
    scale = (lanes.spacing + params.spacing) / lanes.spacing
    released = masses[..., :1] - masses
    if params.ends is not None:
        released = released - kept_by_cuts(lanes, params.ends).astype(masses.dtype)
    return jnp.maximum(masses[..., :1] - scale * released, dry)


def row_cuts(lanes: Lanes, ends) -> tuple[jax.Array, jax.Array]:
    """The cuts ``ends`` (K, 2) [m] where a row can take them: the start's within [0, L],
    the end's within [0, L − start's] (L the row's length); traceable."""
    length = jnp.asarray(lanes.row_length)
    b = jnp.clip(ends[:, 0], 0.0, length)
    return b, jnp.clip(ends[:, 1], 0.0, length - b)


def kept_by_cuts(lanes: Lanes, ends) -> jax.Array:
    """The liquid [kg] (N,) the cuts ``ends`` (K, 2) [m] have kept in the tank by each knot
    of the mass history: ``Σ_k c_k (D_k − (clip(D_k, b_k, L_k − e_k) − b_k))``, ``D_k`` the
    distance flown along row ``k`` by the knot (module docstring); traceable."""
    b, e = row_cuts(lanes, ends)
    length = jnp.asarray(lanes.row_length)
    k = np.arange(lanes.rows)
    row = np.asarray(lanes.knot_row)[:, None]
    flown = np.where(k < row, lanes.row_length, 0.0)  # (N, K): the rows left behind
    flown = np.where(k == row, np.asarray(lanes.knot_along)[:, None], flown)
    flown = jnp.asarray(flown, b.dtype)
    sprayed = jnp.clip(flown, b[None, :], (length - e)[None, :]) - b[None, :]
    return (flown - sprayed) @ jnp.asarray(lanes.row_release, b.dtype)
