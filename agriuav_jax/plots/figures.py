"""Figures of rollouts, equivalent to the paper's Figs 5–15 (matplotlib).

Each function takes NumPy-convertible arrays from a :class:`~agriuav_jax.sim.rollout.Solution`
(unbatched) and returns a ``matplotlib.figure.Figure``; :func:`save_figure` writes a PNG.
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

__all__ = [
    "trajectory_3d",
    "position_tracking",
    "attitude",
    "mass_profile",
    "scenario_figures",
    "z_error_comparison",
    "save_figure",
    "histograms",
    "fan_chart",
    "fan_chart_percentiles",
    "certificate_figures",
    "worst_cases",
    "loss_curves",
    "before_after",
    "tuning_comparison",
]


def _np(sol):
    keys = ("t", "state", "ref", "mass", "mass_estimate", "rotor_speeds")
    return {
        k: (None if getattr(sol, k, None) is None else np.asarray(getattr(sol, k))) for k in keys
    }


def trajectory_3d(sol, title: str = "") -> Figure:
    """3-D flight path against the reference [m] (paper Figs 5, 8, 11, 14)."""
    s = _np(sol)
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*s["ref"].T, "k--", lw=1.0, label="reference")
    ax.plot(*s["state"][:, 0:3].T, "C0", lw=1.2, label="UAV")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title or "3-D trajectory")
    ax.legend(loc="upper left")
    fig.tight_layout()
    return fig


def position_tracking(sol, title: str = "") -> Figure:
    """x, y, z against their references over time, with the errors [m] (paper Figs 6, 9, 12)."""
    s = _np(sol)
    fig, axes = plt.subplots(3, 2, figsize=(10, 7), sharex=True)
    for j, name in enumerate("xyz"):
        axes[j, 0].plot(s["t"], s["ref"][:, j], "k--", lw=1.0, label="reference")
        axes[j, 0].plot(s["t"], s["state"][:, j], "C0", lw=1.2, label="UAV")
        axes[j, 0].set_ylabel(f"{name} [m]")
        axes[j, 1].plot(s["t"], s["state"][:, j] - s["ref"][:, j], "C3", lw=1.0)
        axes[j, 1].set_ylabel(f"e_{name} [m]")
        axes[j, 1].axhline(0.0, color="0.6", lw=0.6)
    axes[0, 0].legend(loc="best")
    axes[-1, 0].set_xlabel("t [s]")
    axes[-1, 1].set_xlabel("t [s]")
    fig.suptitle(title or "Position tracking")
    fig.tight_layout()
    return fig


def attitude(sol, title: str = "") -> Figure:
    """Roll, pitch and yaw over time [deg] (paper Figs 7, 10, 13, 15)."""
    s = _np(sol)
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for j, name in enumerate(("roll", "pitch", "yaw")):
        axes[j].plot(s["t"], np.degrees(s["state"][:, 6 + j]), f"C{j}", lw=1.0)
        axes[j].set_ylabel(f"{name} [deg]")
        axes[j].axhline(0.0, color="0.6", lw=0.6)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(title or "Attitude")
    fig.tight_layout()
    return fig


def mass_profile(sol, title: str = "") -> Figure:
    """The true mass m(t) [kg] against the mass the flight software believes (its online
    estimate, or m̂), and the rotor speeds [rad/s]."""
    s = _np(sol)
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    axes[0].plot(s["t"], s["mass"], "C2", lw=1.5, label="true mass")
    if s.get("mass_estimate") is not None:
        axes[0].plot(s["t"], s["mass_estimate"], "C3--", lw=1.2, label="believed (estimate)")
        axes[0].legend(loc="best", fontsize="small")
    axes[0].set_ylabel("mass [kg]")
    for k in range(4):
        axes[1].plot(s["t"], s["rotor_speeds"][:, k], lw=0.8, label=f"rotor {k + 1}")
    axes[1].set_ylabel("rotor speed [rad/s]")
    axes[1].set_xlabel("t [s]")
    axes[1].legend(loc="best", ncol=4, fontsize="small")
    fig.suptitle(title or "Mass profile and rotor speeds")
    fig.tight_layout()
    return fig


def scenario_figures(sol, title: str = "") -> dict[str, Figure]:
    """All four figures of one rollout, keyed by file stem."""
    return {
        "trajectory3d": trajectory_3d(sol, title),
        "position": position_tracking(sol, title),
        "attitude": attitude(sol, title),
        "mass": mass_profile(sol, title),
    }


def z_error_comparison(solutions: dict, title: str = "z error across scenarios") -> Figure:
    """z error [m] over time for several named rollouts on one axis, and the masses."""
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for i, (name, sol) in enumerate(solutions.items()):
        s = _np(sol)
        axes[0].plot(s["t"], s["state"][:, 2] - s["ref"][:, 2], f"C{i}", lw=1.0, label=name)
        axes[1].plot(s["t"], s["mass"], f"C{i}", lw=1.2, label=name)
    axes[0].set_ylabel("e_z [m]")
    axes[0].axhline(0.0, color="0.6", lw=0.6)
    axes[0].legend(loc="best", fontsize="small")
    axes[1].set_ylabel("mass [kg]")
    axes[1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def save_figure(fig: Figure, path: str | os.PathLike, dpi: int = 110) -> Path:
    """Save ``fig`` as PNG at ``path`` and close it."""
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def histograms(values: dict[str, np.ndarray], title: str = "", bins: int = 50) -> Figure:
    """One histogram per named metric (e.g. z-RMSE and xyz-RMSE [m]) side by side."""
    fig, axes = plt.subplots(1, len(values), figsize=(5 * len(values), 4), squeeze=False)
    for ax, (name, v) in zip(axes[0], values.items(), strict=True):
        v = np.asarray(v, dtype=float)
        ax.hist(v, bins=bins, color="C0", alpha=0.85)
        for q, style in ((50, "-"), (95, "--"), (99, ":")):
            ax.axvline(np.percentile(v, q), color="C3", ls=style, lw=1.0, label=f"p{q}")
        ax.set_xlabel(name)
        ax.set_ylabel("rollouts")
        ax.legend(loc="best", fontsize="small")
    fig.suptitle(title or f"{len(next(iter(values.values())))} rollouts")
    fig.tight_layout()
    return fig


def fan_chart(t: np.ndarray, z_error: np.ndarray, title: str = "") -> Figure:
    """Median and 5–95 % / 25–75 % bands of the z error [m] over time [s], (N, S) input."""
    z = np.asarray(z_error, dtype=float)
    pct = (5, 25, 50, 75, 95)
    q = np.percentile(z, pct, axis=0)
    return fan_chart_percentiles(t, q, pct, title or f"z error across {z.shape[0]} rollouts")


def fan_chart_percentiles(t: np.ndarray, q: np.ndarray, percentiles, title: str = "") -> Figure:
    """The fan chart of :func:`fan_chart` from percentiles already taken: ``q`` (5, S) [m]
    at ``percentiles`` = (5, 25, 50, 75, 95) over time ``t`` (S,) [s]."""
    if tuple(percentiles) != (5, 25, 50, 75, 95):
        raise ValueError(f"percentiles must be (5, 25, 50, 75, 95), got {tuple(percentiles)}")
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.fill_between(t, q[0], q[4], color="C0", alpha=0.2, label="5-95 %")
    ax.fill_between(t, q[1], q[3], color="C0", alpha=0.35, label="25-75 %")
    ax.plot(t, q[2], "C0", lw=1.5, label="median")
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("e_z [m]")
    ax.legend(loc="best", fontsize="small")
    ax.set_title(title or "z error across rollouts")
    fig.tight_layout()
    return fig


def worst_cases(sol, labels: list[str], title: str = "Worst rollouts") -> Figure:
    """z against reference (top) and the mass (bottom) of a few rollouts (batched ``sol``)."""
    t = np.asarray(sol.t)[0]
    state, ref, mass = (np.asarray(x) for x in (sol.state, sol.ref, sol.mass))
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    for i, lab in enumerate(labels):
        axes[0].plot(t, state[i, :, 2] - ref[i, :, 2], f"C{i}", lw=1.0, label=lab)
        err = np.linalg.norm(state[i, :, 0:3] - ref[i, :, 0:3], axis=1)
        axes[1].plot(t, err, f"C{i}", lw=1.0)
        axes[2].plot(t, mass[i], f"C{i}", lw=1.2)
    axes[0].set_ylabel("e_z [m]")
    axes[0].legend(loc="best", fontsize="small")
    axes[1].set_ylabel("||p - p_ref|| [m]")
    axes[2].set_ylabel("mass [kg]")
    axes[2].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def loss_curves(rows: list[dict], title: str = "Tuning loss") -> Figure:
    """Training and held-out loss [m²] against step and against rollouts used."""
    step = np.array([r["step"] for r in rows], float)
    train = np.array([r["train_loss"] for r in rows], float)
    held = np.array([r["heldout_loss"] for r in rows], float)
    used = np.array([r["rollouts"] for r in rows], float)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    ok = np.isfinite(held)
    axes[0].semilogy(step, train, "C0", lw=1.0, label="train (minibatch)")
    axes[0].semilogy(step[ok], held[ok], "C3o-", ms=3, label="held-out")
    axes[0].set_xlabel("step")
    axes[1].semilogy(used[ok], held[ok], "C3o-", ms=3)
    axes[1].set_xlabel("rollouts used (rollout-equivalents)")
    for ax in axes:
        ax.set_ylabel("loss [m²]")
    axes[0].legend(loc="best", fontsize="small")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def before_after(before: dict, after: dict, title: str = "z error: LMI seed vs tuned") -> Figure:
    """z error [m] of each paper scenario with the seed and the tuned gains."""
    names = list(before)
    fig, axes = plt.subplots(len(names), 1, figsize=(9, 2.2 * len(names)), sharex=True)
    for ax, n in zip(np.atleast_1d(axes), names, strict=True):
        for sol, lab, c in ((before[n], "LMI seed", "C0"), (after[n], "tuned", "C3")):
            t, s, r = np.asarray(sol.t), np.asarray(sol.state), np.asarray(sol.ref)
            ax.plot(t, s[:, 2] - r[:, 2], c, lw=1.0, label=lab)
        ax.set_ylabel(f"e_z [m]\n{n}")
        ax.axhline(0.0, color="0.6", lw=0.6)
    np.atleast_1d(axes)[0].legend(loc="best", fontsize="small")
    np.atleast_1d(axes)[-1].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def tuning_comparison(curves: dict[str, list[list[tuple[float, float]]]]) -> Figure:
    """Held-out loss [m²] against rollouts used, one line per (method, seed)."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for i, (method, runs) in enumerate(curves.items()):
        for k, run in enumerate(runs):
            if not run:
                continue
            r, loss = zip(*run, strict=True)
            ax.semilogy(r, loss, f"C{i}", lw=1.0, alpha=0.8, label=method if k == 0 else None)
    ax.set_xlabel("rollouts used (rollout-equivalents)")
    ax.set_ylabel("held-out loss [m²]")
    ax.legend(loc="best")
    ax.set_title("Held-out loss against budget")
    fig.tight_layout()
    return fig


def certificate_figures(report: dict) -> dict[str, Figure]:
    """``decay_vs_mass`` (decay rate [1/s] and spectral radius against mass [kg], with the
    required decay; with a payload part that moves, the other modes', the slowest payload
    mode's and the part's own decay apart) and, where the loop is single-rate,
    ``disk_margin_vs_frequency`` (the loop-at-a-time disk gain margin [dB] of each wrench
    channel at the end masses)."""
    out = {}
    fig, ax = plt.subplots(figsize=(7, 4))
    m = np.asarray(report["masses"])
    ax.plot(m, report["decay_rate"], "o-", label="decay rate")
    rows = report["per_mass"]
    if rows and "payload_modes" in rows[0]:  # a part that moves: the modes apart
        ax.plot(m, [r["decay_rate_rigid"] for r in rows], "s-", label="all but the payload's")
        slowest = [min((p["decay_rate"] for p in r["payload_modes"]), default=np.nan) for r in rows]
        own = [min((p["own_decay_rate"] for p in r["payload_modes"]), default=np.nan) for r in rows]
        ax.plot(m, slowest, "^-", label="slowest payload mode")
        ax.plot(m, own, ":", color="0.4", label="the part's own, vehicle held")
    req = report["requirements"]["decay_rate"]["required"]
    ax.axhline(req, color="C3", ls="--", lw=1, label=f"required {req:g} /s")
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set_xlabel("mass [kg]")
    ax.set_ylabel("decay rate −ln ρ / T_h [1/s]")
    ax.set_title("closed-loop decay rate over the mass range")
    ax.legend(fontsize="small")
    fig.tight_layout()
    out["decay_vs_mass"] = fig
    if report.get("omega_rad_s") and any("disk_margins" in r for r in report["per_mass"]):
        w = np.asarray(report["omega_rad_s"])
        fig, ax = plt.subplots(figsize=(8, 4))
        for row, ls in ((report["per_mass"][0], "-"), (report["per_mass"][-1], "--")):
            if "disk_margins" not in row:
                continue
            for j, (ch, d) in enumerate(row["disk_margins"]["loops"].items()):
                ax.semilogx(
                    w,
                    d["disk_gain_margin_db_vs_omega"],
                    ls,
                    color=f"C{j}",
                    label=f"{ch}, {row['mass']:.2f} kg",
                )
        req = report["requirements"]["gain_margin_db"]["required"]
        ax.axhline(req, color="C3", ls=":", lw=1)
        ax.set_ylim(0, 40)
        ax.set_xlabel("ω [rad/s]")
        ax.set_ylabel("disk gain margin [dB]")
        ax.set_title("loop-at-a-time disk margins at the plant input")
        ax.legend(fontsize="x-small", ncol=2)
        fig.tight_layout()
        out["disk_margin_vs_frequency"] = fig
    return out


def falsification_figure(result: dict, t: np.ndarray, z_error: np.ndarray) -> Figure:
    """The worst payload histories a falsification found (mass [kg] against t [s]), their z
    error [m] (``t`` (S,), ``z_error`` (k, S), worst first), and the search: the worst value
    found against the rollouts spent."""
    fig, (a0, a1, a2) = plt.subplots(1, 3, figsize=(16, 4))
    k = z_error.shape[0]
    for i in range(k):
        times, masses = np.asarray(result["times"][i]), np.asarray(result["masses"][i])
        a0.plot(
            np.append(times, t[-1]),
            np.append(masses, masses[-1]),
            color=f"C{i}",
            label=f"#{i}: {result['values'][i]:.4g}",
        )
        a1.plot(t, z_error[i], color=f"C{i}", lw=0.8)
    a0.set_xlabel("t [s]")
    a0.set_ylabel("mass [kg]")
    a0.set_title(f"worst {result['family']} histories ({result['objective']})")
    a0.legend(fontsize="small")
    a1.set_xlabel("t [s]")
    a1.set_ylabel("z error [m]")
    a1.set_title("their z tracking error")
    tr = result["trace"]
    a2.plot([r["rollouts"] for r in tr], [r["best"] for r in tr], "o-")
    a2.set_xlabel("rollouts used")
    a2.set_ylabel("worst value found")
    a2.set_title("the search")
    fig.tight_layout()
    return fig


def dose_figure(dose, centres, polygon, path, target: float, title: str = "") -> Figure:
    """The dose map [L/ha] as a heat map (``dose`` (ny, nx) on cell ``centres`` (ny, nx, 2)
    [m], local north-west), the field ``polygon`` (M, 2) [m] (or a list of its rings: a
    field with holes or parts) outlined and the flown ``path`` (S, 2) [m] over it; colours
    from 0 to twice the ``target`` [L/ha]."""
    fig, ax = plt.subplots(figsize=(9, 6))
    # east to the right, north up: plot (−west, north)
    mesh = ax.pcolormesh(
        -centres[..., 1], centres[..., 0], np.asarray(dose), shading="nearest",
        cmap="viridis", vmin=0.0, vmax=2.0 * target,
    )  # fmt: skip
    for k, ring in enumerate(polygon if isinstance(polygon, list) else [polygon]):
        ring = np.vstack([ring, ring[:1]])
        ax.plot(-ring[:, 1], ring[:, 0], color="white", lw=1.5, label="field" if k == 0 else None)
    ax.plot(-path[:, 1], path[:, 0], color="red", lw=0.6, alpha=0.8, label="flown path")
    ax.set_aspect("equal")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title(title or "dose")
    ax.legend(loc="upper right", fontsize=8)
    fig.colorbar(mesh, ax=ax, label="dose [L/ha]")
    fig.tight_layout()
    return fig


def spray_campaign_figure(cv, under, wind_speed, target: float) -> Figure:
    """A spraying Monte-Carlo at a glance: the distributions of the dose CV and of the
    under-dosed share of the interior (< 80 % of the ``target`` [L/ha]), each (N,) [-],
    and the CV against the draw's mean ``wind_speed`` (N,) [m/s]."""
    cv, under, wind = (np.asarray(x, float) for x in (cv, under, wind_speed))
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for ax, v, name in ((axes[0], cv, "dose CV [%]"), (axes[1], under, "under-dosed area [%]")):
        ax.hist(100.0 * v, bins=min(30, max(5, v.size // 2)), color="C0", alpha=0.85)
        for q, style in ((50, "-"), (95, "--")):
            ax.axvline(100.0 * np.percentile(v, q), color="C3", ls=style, lw=1.0, label=f"p{q}")
        ax.set_xlabel(name)
        ax.set_ylabel("draws")
        ax.legend(loc="best", fontsize="small")
    axes[0].axvline(25.0, color="k", ls=":", lw=1.0, label="CV 25 %")
    axes[2].scatter(wind, 100.0 * cv, s=12, alpha=0.7)
    axes[2].set_xlabel("mean wind [m/s]")
    axes[2].set_ylabel("dose CV [%]")
    fig.suptitle(f"{cv.size} sorties, target {target:g} L/ha")
    fig.tight_layout()
    return fig


def dose_comparison_figure(maps: dict, polygon, target: float, cv: dict) -> Figure:
    """Dose maps side by side and the CV against the wind: ``maps`` {label: (dose (ny, nx)
    [L/ha], centres (ny, nx, 2) [m])} three to a row on one colour scale (0 to twice the
    ``target`` [L/ha]), the field ``polygon`` (M, 2) [m] outlined; ``cv`` {label: (winds
    (W,) [m/s], cv (W,) [-])} as lines in a panel on the right."""
    n = len(maps)
    cols = min(3, max(1, n))
    rows = max(1, -(-n // cols))
    fig = plt.figure(figsize=(4.0 * cols + 5.0, 2.8 * rows + 0.6))
    grid = fig.add_gridspec(rows, cols + 1, width_ratios=[1.0] * cols + [1.2])
    poly = np.vstack([polygon, polygon[:1]])
    mesh, map_axes = None, []
    for i, (label, (dose, centres)) in enumerate(maps.items()):
        ax = fig.add_subplot(grid[i // cols, i % cols])
        mesh = ax.pcolormesh(
            -centres[..., 1], centres[..., 0], np.asarray(dose), shading="nearest",
            cmap="viridis", vmin=0.0, vmax=2.0 * target,
        )  # fmt: skip
        ax.plot(-poly[:, 1], poly[:, 0], color="white", lw=1.0)
        ax.set_aspect("equal")
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("east [m]", fontsize=8)
        if i % cols == 0:
            ax.set_ylabel("north [m]", fontsize=8)
        map_axes.append(ax)
    ax = fig.add_subplot(grid[:, cols])
    for label, (winds, values) in cv.items():
        ax.plot(winds, 100.0 * np.asarray(values), "o-", label=label)
    ax.axhline(25.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("mean wind across the rows [m/s]")
    ax.set_ylabel("CV of the dose [%]")
    ax.legend(fontsize=7)
    if mesh is not None:
        fig.colorbar(mesh, ax=map_axes, label="dose [L/ha]", shrink=0.9)
    return fig


def plan_front_figure(time, cv, labels, on_front, limit: float | None = None,
                      baseline: tuple[float, float] | None = None) -> Figure:  # fmt: skip
    """The outer search's front (``agriuav plan --rows-search``): each flown candidate's
    sortie ``time`` (n,) [s] against its held-out mean ``cv`` (n,) [-], labelled with
    ``labels`` (n,) (its rows, speed and angle), the Pareto-optimal ones (``on_front`` (n,)
    bool) joined; ``limit`` [s], the time limit, as a dashed line; ``baseline`` (time [s],
    cv [-]), the rule of thumb's, as a star."""
    t, c, on = np.asarray(time, float), 100.0 * np.asarray(cv, float), np.asarray(on_front)
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    ax.plot(t, c, "o", color="0.6", label="candidates")
    order = np.argsort(t[on])
    ax.plot(t[on][order], c[on][order], "o-", color="C0", label="front")
    for ti, ci, k in zip(t, c, labels, strict=True):
        ax.annotate(str(k), (ti, ci), textcoords="offset points", xytext=(4, 4), fontsize=7)
    if baseline is not None:
        ax.plot(baseline[0], 100.0 * baseline[1], "*", color="C3", ms=12, label="rule of thumb")
    if limit is not None and np.isfinite(limit):
        ax.axvline(limit, color="k", lw=0.8, ls="--", label="time limit")
    ax.set_xlabel("sortie time [s]")
    ax.set_ylabel("held-out mean CV of the dose [%]")
    ax.legend(fontsize=7)
    return fig
