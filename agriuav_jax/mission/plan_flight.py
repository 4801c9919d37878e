"""Any QGroundControl plan flown as it is (issue 49 §2; docs/missions.md, "A plan flown"):
the path its items give (:func:`~agriuav_jax.mission.plan.read_plan`), flown stop-and-turn
within the plan's speeds and PX4's acceleration and jerk, with the mass history its
payload items imply, and how closely each leg and each waypoint was flown.

**The path.** The plan's waypoints in flight order, from rest at the first (a take-off's
height over home: the simulator has no ground to take off from, as in
:func:`~agriuav_jax.mission.fly_field`); each leg within the speed in force
(``DO_CHANGE_SPEED``, else the plan's ``hoverSpeed``: a multicopter's), ``accel`` [m/s²]
and ``jerk`` [m/s³] (:func:`~agriuav_jax.mission.fly`), at rest at each waypoint for its
hold (loiters, delays, a waypoint's hold time).

**The mass.** The airframe's mass m̂ plus the payloads on board. A ``DO_GRIPPER`` release
or a ``DO_WINCH`` delivery drops one payload of ``payload`` [kg] at that moment (a mass
step, the anti-load case of the paper, SPEC §4); a grab or a load-payload takes one on.
The vehicle takes off with as many as the plan releases before it takes any on.
``payload`` defaults to the vehicle file's: its maximum take-off mass less m̂, shared among
the most payloads on board at once.

**The metrics** (:func:`leg_metrics`). Per leg (from leaving a waypoint, its hold over, to
reaching the next): the RMSE and largest distance [m] of the flown position from the
reference. Per waypoint: the closest approach [m] while the vehicle is on its way to it or
holding there, when, and whether it came within the waypoint's acceptance radius; where it
holds (a loiter, a delay, a drop), the farthest it strayed from it in the hold [m]; the
heading the plan asks there and the heading flown then [deg, compass].
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from ..model.mass import MassProfile
from .budget import Budget, within_limits
from .plan import Plan
from .settings import PX4_ACCEL, PX4_JERK
from .trajectory import PiecewiseJerk, arrivals, fly

__all__ = [
    "PlanPath",
    "PlanFlight",
    "plan_path",
    "plan_mass",
    "check_steps",
    "fly_plan",
    "leg_metrics",
]


class PlanPath(NamedTuple):
    """A plan's path before it is flown: ``waypoints`` (W, 3) [m], ``speeds`` (W - 1,)
    [m/s] each leg's limit, ``holds`` (W,) [s], ``arrivals`` (W,) [s] when the reference
    reaches each, ``ref`` the :class:`~agriuav_jax.mission.PiecewiseJerk`, ``end`` [s] the
    last arrival and hold; ``radius`` (W,) [m] the acceptance radii, ``yaw`` (W,) [deg]
    the headings asked (NaN: none); ``item`` (W,) the plan's item of each; ``capped`` the
    legs whose speed was capped at the vehicle's (:func:`plan_path`'s ``limits``)."""

    waypoints: np.ndarray
    speeds: np.ndarray
    holds: np.ndarray
    arrivals: np.ndarray
    ref: PiecewiseJerk
    end: float
    radius: np.ndarray
    yaw: np.ndarray
    item: np.ndarray
    capped: tuple = ()


class PlanFlight(NamedTuple):
    """A plan flown (:func:`fly_plan`): its :class:`PlanPath`, the ``mass``
    :class:`~agriuav_jax.model.mass.MassProfile`, the ``payload`` [kg] of each release, the
    rollout's :class:`~agriuav_jax.sim.rollout.Solution` and :func:`leg_metrics`'s
    ``metrics``."""

    path: PlanPath
    mass: MassProfile
    payload: float
    solution: object
    metrics: dict


def plan_path(plan: Plan, accel: float = PX4_ACCEL, jerk: float = PX4_JERK,
              limits=None) -> PlanPath:  # fmt: skip
    """The path of ``plan`` (module docstring) within ``accel`` [m/s²] and ``jerk`` [m/s³],
    and within a vehicle's ``limits`` where given (:class:`~agriuav_jax.model.vehicle.
    Limits`: its legs' speeds capped, listed in ``PlanPath.capped``). **Raises:**
    ``ValueError`` naming the limit, a waypoint over the ceiling or a plan with a single
    position."""
    wps = list(plan.waypoints)
    pts = [w.position for w in wps]
    items = [w.item for w in wps]
    speeds = [plan.hover_speed if w.speed is None else w.speed for w in wps[1:]]
    holds = [w.hold for w in wps]
    radius = [w.radius for w in wps]
    yaw = [np.nan if w.yaw is None else w.yaw for w in wps]
    if len(pts) < 2:
        raise ValueError("mission.items: the plan has a single position, no leg to fly")
    pts, speeds, holds = np.asarray(pts, float), np.asarray(speeds, float), np.asarray(holds)
    fast = []
    if limits is not None:
        speeds, fast = within_limits(limits, pts[:, 2], speeds, "mission.items", items)
    ref = fly(pts, speeds, accel, jerk, dwell=holds)
    times = arrivals(pts, speeds, accel, jerk, dwell=holds)
    end = float(times[-1] + holds[-1])
    return PlanPath(
        pts, speeds, holds, times, ref, end, np.asarray(radius, float), np.asarray(yaw, float),
        np.asarray(items), tuple(fast),
    )  # fmt: skip


def plan_mass(
    plan: Plan,
    path: PlanPath,
    airframe: float,
    payload: float | None,
    top: float,
    valid_range: tuple[float, float],
) -> tuple[MassProfile, float]:
    """The mass history of ``plan`` flown along ``path`` (module docstring): ``airframe``
    [kg] plus the payloads on board, each ``payload`` [kg] (``None``: ``top − airframe``
    shared among the most on board at once, ``top`` the maximum take-off mass [kg]).
    **Returns:** ``(profile, payload)``. **Raises:** ``ValueError`` naming ``--payload``
    where a mass leaves ``valid_range`` [kg]."""
    events = sorted(
        (float(path.arrivals[k]) + dt, change)
        for k, w in enumerate(plan.waypoints)
        for dt, change, _ in w.payload
    )
    changes = np.array([c for _, c in events], int)
    aboard = np.cumsum(changes) if len(changes) else np.zeros(0, int)
    start = max(0, -int(aboard.min())) if len(aboard) else 0
    most = start + (int(aboard.max()) if len(aboard) else 0)
    most = max(most, start)
    if payload is None:
        payload = (top - airframe) / most if most else 0.0
    elif not (math.isfinite(payload) and payload > 0.0):
        raise ValueError(f"--payload must be > 0 kg, got {payload!r}")
    times, masses = [0.0], [airframe + start * payload]
    for (t, _), n in zip(events, aboard, strict=True):
        times += [t, t]
        masses += [masses[-1], airframe + (start + int(n)) * payload]
    lo, hi = valid_range
    if max(masses) > hi or min(masses) < lo:
        raise ValueError(
            f"--payload {payload:g} kg: {most} payload(s) on board make {max(masses):.4g} kg, "
            f"beyond the vehicle's masses [{lo:g}, {hi:g}] kg"
        )
    return MassProfile.from_breakpoints(times, masses, valid_range=valid_range), float(payload)


def leg_metrics(t, position, ref, path: PlanPath) -> dict:
    """How closely the plan was flown (module docstring): ``t`` (S,) [s], ``position`` (S,
    3) and ``ref`` (S, 3) [m] the flown and reference positions (or (S, 12) states, SPEC
    §2, whose ψ [rad] gives the heading flown). **Returns:**
    ``{"legs": [...], "waypoints": [...], "reached": n, "max_closest_m": d}``, JSON-ready."""
    t, state, ref = (np.asarray(a, float) for a in (t, position, ref))
    p = state[:, :3]
    psi = state[:, 8] if state.shape[1] == 12 else np.zeros(len(t))
    err = np.linalg.norm(p - ref, axis=1)
    leave = path.arrivals + path.holds
    legs, waypoints = [], []
    for k in range(len(path.waypoints) - 1):
        on = (t >= leave[k]) & (t <= path.arrivals[k + 1])
        e = err[on] if on.any() else err[np.argmin(np.abs(t - leave[k]))][None]
        legs.append({"leg": k, "from_item": int(path.item[k]), "to_item": int(path.item[k + 1]),
                     "rmse_m": float(np.sqrt(np.mean(e**2))), "max_m": float(e.max())})  # fmt: skip
    for k, w in enumerate(path.waypoints):
        on = (t >= (leave[k - 1] if k else 0.0)) & (t <= leave[k] + (t[1] - t[0]))
        d = np.linalg.norm(p[on] - w, axis=1)
        j = int(np.argmin(d))
        yaw = path.yaw[k]
        held = (t >= path.arrivals[k]) & (t <= leave[k])
        drift = float(np.linalg.norm(p[held] - w, axis=1).max()) if held.any() else None
        waypoints.append({
            "waypoint": k, "item": int(path.item[k]), "closest_m": float(d[j]),
            "at_s": float(t[on][j]), "radius_m": float(path.radius[k]),
            "reached": bool(d[j] <= path.radius[k]),
            "hold_s": float(path.holds[k]), "hold_max_m": drift if path.holds[k] > 0 else None,
            "yaw_asked_deg": None if np.isnan(yaw) else float(yaw),
            "yaw_flown_deg": float(np.round(np.degrees(-psi[on][j]), 6) % 360.0),
        })  # fmt: skip
    return {
        "legs": legs,
        "waypoints": waypoints,
        "reached": sum(w["reached"] for w in waypoints),
        "max_closest_m": max(w["closest_m"] for w in waypoints),
    }


def check_steps(path: PlanPath, dt: float, budget: Budget | None = None) -> PlanPath:
    """``path``, or a ``ValueError`` when flying it (2 s past its end) in steps of ``dt``
    [s] takes more than ``budget``'s ``max_steps`` (default
    :class:`~agriuav_jax.mission.budget.Budget`'s)."""
    budget = (Budget() if budget is None else budget).check()
    steps = (path.end + 2.0) / dt
    if steps > budget.max_steps:
        raise ValueError(
            f"the plan's path asks for {path.end / 3600:.3g} h of flight ({steps:.2g} steps of "
            f"{dt:g} s); the limit is {budget.max_steps:.2g} steps (Budget.max_steps)"
        )
    return path


def fly_plan(vehicle, gains, plan: Plan, payload: float | None = None, *, conditions=None,
             dt: float = 1e-3, save_every: int = 10, accel: float = PX4_ACCEL,
             jerk: float = PX4_JERK, key=None, budget: Budget | None = None,
             path: PlanPath | None = None) -> PlanFlight:  # fmt: skip
    """Fly ``plan`` with ``gains`` on ``vehicle`` (a
    :class:`~agriuav_jax.model.vehicle.Vehicle`) under ``conditions`` (default ideal), each
    released payload ``payload`` [kg] (module docstring), ``dt`` [s] steps, a sample every
    ``save_every``, 2 s past the plan's end, its steps within ``budget``'s ``max_steps``
    (checked before anything is compiled); ``path`` the plan's :func:`plan_path` where it
    is planned already (else planned within ``accel``, ``jerk`` and ``vehicle.limits``).
    **Returns:** the :class:`PlanFlight`."""
    from ..field.conditions import IDEAL
    from ..sim.rollout import SimConfig, simulate

    if path is None:
        path = plan_path(plan, accel, jerk, vehicle.limits)
    path = check_steps(path, dt, budget)
    profile, payload = plan_mass(
        plan, path, vehicle.mass_range[0], payload, vehicle.max_takeoff_mass,
        vehicle.profile_range,
    )  # fmt: skip
    period = save_every * dt
    config = SimConfig(T=math.ceil((path.end + 2.0) / period) * period, dt=dt,
                       save_every=save_every)  # fmt: skip
    sol = simulate(
        vehicle.params, gains, profile, path.ref, config=config,
        conditions=IDEAL if conditions is None else conditions, key=key,
    )  # fmt: skip
    metrics = leg_metrics(sol.t, sol.state, sol.ref, path)
    return PlanFlight(path, profile, payload, sol, metrics)
