"""A Monte-Carlo of spraying a field (``agriuav spray --n N --seed S``; issue 30 §5,
docs/spraying.md "A Monte-Carlo over winds and fills").

Draw i of a campaign depends on ``(seed, i)`` only (:func:`draws`): the mean wind's speed,
uniform in [0, ``wind_max``] m/s, and the compass heading it blows towards, uniform in
[0, 360)°; the Dryden turbulence's realisation (the rollout's noise key,
:func:`~agriuav_jax.field.noise.rollout_keys`) with its intensity set by the drawn speed
(``w20`` = the speed: light air, light turbulence), where the conditions have turbulence;
and the tank's fill at take-off, uniform in [``fill_min``, 1]. Every draw flies the same
rows and trajectory (the plan's path does not depend on the fill); the fill sets the mass
history and where the tank runs dry.

The rollouts run in chunks through the campaign store of :mod:`agriuav_jax.ensemble.campaign`
(``DIR/chunks``, each chunk's file written last, ``--resume``), each chunk ``vmap``ped and
sharded across every JAX device (on several processes, each takes part in every chunk and
process 0 writes, as ``montecarlo`` does). Each rollout's dose map and metrics are
computed inside the compiled chunk (:func:`~agriuav_jax.mission.spraying.outcome`): only the
metrics and the chunk's summed dose come back, not the trajectories.

Files: ``summary.json`` (the campaign and the statistics of every metric: mean, std,
median, p5, p95, max, min), ``draws.csv`` (one row per draw: its wind and fill, its
metrics), ``mean_dose.npz`` (the mean dose (ny, nx) [L/ha] over the draws, the masks and
the cell centres), ``run.json`` (timings, devices) and ``spray_montecarlo.png`` (the
distributions of the CV and the under-dosed area, and the CV against the wind).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from ..ensemble import campaign as store
from ..ensemble import chunks
from ..ensemble import montecarlo as mc
from ..field.conditions import Conditions
from ..field.noise import rollout_keys
from ..io import write_csv, write_json, write_npz
from .budget import Budget
from .settings import SprayWeather
from .spraying import (
    FieldMission,
    drift_guidance,
    fly_draws,
    pattern_of,
    prepare,
    sortie_draws,
    sortie_metrics,
    weather_draws,
)

__all__ = ["SprayCampaign", "draws", "mission_record", "run_spray_campaign", "METRICS"]

#: The per-draw metrics of ``draws.csv`` and ``summary.json``, in order.
METRICS = (
    "cv",
    "mean",
    "mean_vs_target",
    "under",
    "over",
    "field_cv",
    "field_under",
    "drift_share",
    "released_l",
    "outside_field_l",
    "max_ez_rows_m",
    "cross_track_rmse_m",
    "time_s",
    "liquid_l",
    "remaining_area_m2",
    "diverged",
)


@dataclasses.dataclass(frozen=True)
class SprayCampaign:
    """What defines a spraying Monte-Carlo: equal campaigns give equal files.

    ``n`` draws from ``seed``; ``wind_max`` [m/s] the largest mean wind; ``fill_min`` (0, 1]
    the emptiest tank at take-off; ``chunk`` draws per compiled call; ``mission`` the
    field's settings (``polygon`` [m] as a list, its ``parts`` where it has holes,
    ``angle``, ``spacing``, ``headland``, ``rate``, ``turn``); ``gains`` their SHA-256
    (:func:`~agriuav_jax.ensemble.campaign.gains_digest`);
    ``conditions`` as :func:`~agriuav_jax.field.conditions.conditions_to_dict` writes them;
    ``vehicle`` ``{name, digest}``; ``cell`` [m] the dose grid; ``dt`` [s] and
    ``save_every`` steps between releases; ``drift_compensation``: the flight software
    moves the route upwind by its own wind estimate's drift
    (:func:`~agriuav_jax.mission.spraying.drift_guidance`; written only when on, so a
    campaign from before it resumes as it was)."""

    n: int
    seed: int
    wind_max: float
    fill_min: float
    chunk: int
    mission: dict
    gains: str
    conditions: dict
    vehicle: dict
    cell: float = 1.0
    dt: float = 1e-3
    save_every: int = 100
    drift_compensation: bool = False

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        if not d["drift_compensation"]:
            del d["drift_compensation"]
        return d

    def check(self) -> SprayCampaign:
        """Itself, or ``ValueError`` naming the setting out of range (``SprayCampaign.n``,
        ``SprayWeather.wind_max``, ``SprayWeather.fill_min``)."""
        if not (isinstance(self.n, int) and self.n >= 1):
            raise ValueError(f"SprayCampaign.n must be an integer >= 1, got {self.n!r}")
        SprayWeather(self.wind_max, self.fill_min).check()
        return self


def mission_record(mission: FieldMission) -> dict:
    """The settings of ``mission`` that a campaign records (JSON-ready)."""
    keys = ("angle", "spacing", "headland", "rate", "turn", "accel", "jerk", "speed", "height")
    rec = {k: getattr(mission, k) for k in keys}
    if mission.headland_passes:  # recorded where flown (a campaign before laps had none)
        rec["headland_passes"] = int(mission.headland_passes)
    rec["polygon"] = np.asarray(mission.polygon, float).tolist()
    if mission.parts is not None:  # holes or several parts: every ring of each
        rec["parts"] = [[np.asarray(r, float).tolist() for r in part] for part in mission.parts]
    return rec


def draws(campaign: SprayCampaign, lo: int, hi: int) -> dict[str, np.ndarray]:
    """Draws ``[lo, hi)`` of ``campaign`` (:func:`~agriuav_jax.mission.spraying.weather_draws`):
    ``wind_speed`` [m/s], ``wind_towards_deg`` (compass) and ``fill`` [-], each (hi − lo,)."""
    return weather_draws(campaign.seed, lo, hi, campaign.wind_max, campaign.fill_min)


def _runner(setup, params, gains, conditions, pattern, rate, mesh):
    """The jitted chunk: per draw (its profile (K,) times and masses, wind speed, compass
    heading, noise key data) a sortie and its outcome
    (:func:`~agriuav_jax.mission.spraying.fly_draws`);
    returns the (C,) metrics and the chunk's dose summed over its first ``keep`` draws."""

    def chunk(times, masses, speed, towards, key_data, keep):
        draws = (times, masses, speed, towards, key_data)
        dose, m = fly_draws(setup, params, gains, conditions, pattern, rate, draws)
        used = (jnp.arange(dose.shape[0]) < keep)[:, None, None]
        return m, jnp.sum(jnp.where(used, dose, 0.0), axis=0)

    batch = NamedSharding(mesh, P("batch"))
    whole = NamedSharding(mesh, P())
    return jax.jit(
        chunk,
        in_shardings=(batch, batch, batch, batch, batch, whole),
        out_shardings=(batch, whole),
    )


def run_spray_campaign(
    out: Path,
    campaign: SprayCampaign,
    vehicle,
    gains,
    mission: FieldMission,
    conditions: Conditions,
    *,
    resume: bool = False,
    force: bool = False,
    mesh=None,
    progress: Callable[[int], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
    budget: Budget | None = None,
) -> tuple[dict, dict] | tuple[None, None]:
    """Run (or finish, ``resume``) the campaign into ``out`` (module docstring); on several
    processes every one calls it with the same arguments and only process 0 writes.
    ``progress(k)`` after each chunk with its draw count, ``on_start(done, total)`` once;
    the sortie within ``budget`` (:func:`~agriuav_jax.mission.budget.sized`, default its
    limits).

    **Returns:** ``(summary, run)`` on process 0, ``(None, None)`` elsewhere.
    **Raises:** ``ValueError`` naming the option: a mission that refills (each fill would
    fly another route), conditions without a wind, a bad output directory or resume."""
    campaign.check()
    if mission.refill is not None:
        raise ValueError(
            "a spray campaign with FieldMission.refill: each fill would fly another route"
        )
    if not conditions.wind.on:
        raise ValueError(
            "a spray campaign draws the mean wind: its conditions need a [wind] (e.g. the "
            "field preset)"
        )
    out = Path(out)
    mesh = mc.make_mesh() if mesh is None else mesh
    pattern = pattern_of(vehicle)
    # the grid's margin for the strongest wind; the plan of a full tank: the longest sortie
    worst = dataclasses.replace(conditions, wind=dataclasses.replace(
        conditions.wind, mean=(campaign.wind_max, 0.0, 0.0)))  # fmt: skip
    setup = prepare(
        vehicle, dataclasses.replace(mission, fill=1.0), worst, pattern, campaign.cell,
        campaign.dt, campaign.save_every, budget,
        drift_guidance(pattern) if campaign.drift_compensation else None,
    )  # fmt: skip
    plan = setup.plan  # the route every draw flies; each fill its own mass history
    n = campaign.n
    chunk = chunks.chunk_size(n, campaign.chunk, 1, mesh.devices.size)
    n_chunks = -(-n // chunk)
    gains = jax.tree.map(lambda x: jnp.asarray(x, jnp.result_type(float)), gains)
    runner = _runner(setup, vehicle.params, gains, conditions, pattern, mission.rate, mesh)
    writer = jax.process_index() == 0
    done = store.open_store(out, campaign, chunk, n_chunks, resume=resume, force=force)
    if on_start is not None:
        on_start(store.rollouts_in(done, chunk, n), n)
    dtype = np.dtype(jnp.result_type(float))
    knots = 0  # the most knots so far: a chunk's profiles pad to them

    def inputs(lo, hi):
        nonlocal knots
        d, prof, sorties = sortie_draws(
            vehicle, mission, plan, campaign.seed, lo, hi, campaign.wind_max,
            campaign.fill_min, knots,
        )  # fmt: skip
        knots = int(np.shape(prof.times)[1])
        for name, attr in (("time_s", "end"), ("liquid_l", "volume"),
                           ("remaining_area_m2", "remaining_area")):  # fmt: skip
            d[name] = np.array([getattr(x, attr) for x in sorties], float)
        keys = rollout_keys(campaign.seed, lo + np.arange(hi - lo))
        arrays = (
            np.asarray(prof.times).astype(dtype),
            np.asarray(prof.masses).astype(dtype),
            d["wind_speed"].astype(dtype),
            d["wind_towards_deg"].astype(dtype),
            np.asarray(jax.random.key_data(keys)),
        )
        return arrays, d  # d: the draws, written with the chunk's metrics

    start = time.perf_counter()
    for k, lo, hi, (m, dose_sum), d in chunks.map_chunks(
        runner, inputs, n, chunk, mesh=mesh, skip=set(done)
    ):
        m = chunks.host_rows(m, hi - lo)
        if writer:
            store.write_npz_chunk(out, k, lo=lo, hi=hi, dose_sum=np.asarray(dose_sum), **d, **m)
        if progress is not None:
            progress(hi - lo)
    wall = time.perf_counter() - start
    if not writer:
        return None, None
    return _finish(out, campaign, setup, pattern, n_chunks, chunk, done, wall, mesh)


def _finish(out, campaign, setup, pattern, n_chunks, chunk, done, wall, mesh):
    """The run's files from its chunk files, then the chunks dropped."""
    from .. import plots

    cols: dict[str, list] = {}
    dose = None
    for k in range(n_chunks):
        with np.load(store.chunk_path(out, k), allow_pickle=False) as f:
            for name in f.files:
                if name in ("lo", "hi", "dose_sum"):
                    continue
                cols.setdefault(name, []).append(f[name])
            dose = f["dose_sum"] if dose is None else dose + f["dose_sum"]
    cols = {k: np.concatenate(v) for k, v in cols.items()}
    n = campaign.n
    fixed = sortie_metrics(setup.plan, pattern)
    summary = {
        **campaign.to_dict(),
        "effective_swath_m": fixed["effective_swath_m"],
        "metrics": {
            k: mc.stats(cols[k]) | {"p5": float(np.percentile(cols[k], 5))}
            for k in METRICS
            if k != "diverged"
        },  # fmt: skip
        "diverged": {"count": int(cols["diverged"].sum()), "rate": float(cols["diverged"].mean())},
        "draws": {k: mc.stats(cols[k]) for k in ("wind_speed", "wind_towards_deg", "fill")},
    }
    del summary["chunk"]  # it does not change results
    header = ["index", "wind_speed", "wind_towards_deg", "fill", *METRICS]
    rows = (
        [i] + [cols[h][i].item() for h in header[1:]] for i in range(n)
    )  # fmt: skip
    mean_dose = dose / n
    ran = n - store.rollouts_in(done, chunk, n)
    run = chunks.run_record(campaign.to_dict(), wall, ran, len(done), mesh, chunk, unit="draws")
    write_json(out / "summary.json", summary)
    write_csv(out / "draws.csv", header, rows)
    write_npz(
        out / "mean_dose.npz", dose=mean_dose, field=setup.field, interior=setup.interior,
        centres=setup.grid.centres(),
    )  # fmt: skip
    write_json(out / "run.json", run)
    fig = plots.spray_campaign_figure(
        cols["cv"], cols["under"], cols["wind_speed"], campaign.mission["rate"]
    )
    plots.save_figure(fig, out / "spray_montecarlo.png")
    store.drop_chunk_store(out, n_chunks)
    return summary, run
