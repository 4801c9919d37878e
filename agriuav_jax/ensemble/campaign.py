"""A Monte-Carlo run on disk: chunks persisted as they finish, resumable, in bounded memory.

:func:`agriuav_jax.ensemble.montecarlo.iter_chunks` yields the results of one chunk of rollouts
at a time; this module keeps them in the output directory and turns them into the run's
files at the end. Layout of ``DIR`` while a run is under way::

    DIR/chunks/manifest.json     the arguments that define the run (Campaign), chunk count
    DIR/chunks/000012.z.npy      (C, S) decimated z error [m] of chunk 12, written first
    DIR/chunks/000012.npz        its per-rollout metrics, written last: the chunk's commit

Every file is written to a temporary name and renamed, so a ``kill -9`` at any moment
leaves whole chunks (or none): ``--resume`` runs the chunks that have no ``.npz`` and then
writes the same ``summary.json`` and ``profiles.csv`` as an uninterrupted run (a chunk's
numbers do not depend on which process, device count or session computed it). When the
run's files are all written, ``DIR/chunks`` is removed.

Memory does not grow with N: the profiles are drawn a chunk at a time (profile i depends
on (seed, i) only), the statistics are taken one metric column at a time from the chunk
files (a few (N,) columns at once: 8 bytes per rollout each), the z-error percentiles over
time exactly, a block of time samples at a time, from a time-major copy of the chunk files,
and ``profiles.csv`` is streamed row by row, a chunk's records at a time.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from ..field.conditions import IDEAL, Conditions, conditions_to_dict
from ..flight import controller_of
from ..flight.laws import Gains
from ..io import (
    check_output_dir,
    claim_output,
    read_text_file,
    write_csv,
    write_json,
    write_npy,
    write_npz,
)
from ..model.mass import MassProfile
from ..model.params import UAVParams
from ..sim.metrics import Metrics
from ..sim.rollout import SimConfig
from . import chunks
from . import montecarlo as mc

__all__ = [
    "Campaign",
    "gains_digest",
    "prepare",
    "open_store",
    "run_campaign",
    "PERCENTILES",
    "chunk_path",
    "write_npz_chunk",
    "rollouts_in",
    "share_verdict",
    "drop_chunk_store",
]

#: Percentiles of the z error over time in ``z_error_percentiles.npz``.
PERCENTILES = (5, 25, 50, 75, 95)

_MANIFEST = "manifest.json"


@dataclasses.dataclass(frozen=True)
class Campaign:
    """What defines a Monte-Carlo run: two runs with equal campaigns give the same
    ``summary.json`` and ``profiles.csv``. A ``--resume`` must match the stored one.

    ``T``, ``dt`` [s]; ``save_every`` steps between kept z-error samples; ``chunk`` and
    ``block`` rollouts; ``gains`` the SHA-256 of the gain arrays (:func:`gains_digest`);
    ``conditions`` the field conditions as :func:`~agriuav_jax.field.conditions.conditions_to_dict`
    writes them; ``vehicle`` ``{name, digest}`` of the airframe (``None``: the paper's, as
    in every run before vehicles).
    """

    family: str
    n: int
    seed: int
    T: float
    dt: float
    save_every: int
    trajectory: str
    chunk: int
    block: int
    x64: bool
    gains: str
    conditions: dict = dataclasses.field(default_factory=lambda: conditions_to_dict(IDEAL))
    vehicle: dict | None = None

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def gains_digest(gains: Gains) -> str:
    """SHA-256 of the gains as float64 (their leaves in order: K_pid then K_ts for ``paper``,
    whose digest is the one of every release before the controller registry; another
    controller's name goes first, and for the controllers after ``paper-adaptive`` the
    parameters' structure, whose static settings (px4's limits and filters, an absent
    optional field) are not leaves; for those two a named ``allocation``): equal gains, equal
    digest."""
    h = hashlib.sha256()
    name = controller_of(gains).name
    if name != "paper":
        h.update(name.encode())
    if name not in ("paper", "paper-adaptive"):  # the two whose digests predate this
        h.update(str(jax.tree.structure(gains)).encode())
    elif getattr(gains, "allocation", None) is not None:  # a file's allocation, when named
        h.update(f"allocation={gains.allocation}".encode())
    for a in jax.tree.leaves(gains):
        h.update(np.ascontiguousarray(np.asarray(a, dtype=np.float64)).tobytes())
    return h.hexdigest()


def _chunks_dir(out: Path) -> Path:
    return Path(out) / "chunks"


def chunk_path(out: Path, k: int) -> Path:
    """Chunk ``k``'s committed file in the store of ``out``."""
    return _chunks_dir(out) / f"{k:06d}.npz"


def write_npz_chunk(out: Path, k: int, **arrays) -> None:
    """Commit chunk ``k`` of a campaign in ``out``: its arrays in one NPZ, written to a
    temporary name and renamed (a chunk is done when this file exists)."""
    write_npz(chunk_path(out, k), **arrays)


def rollouts_in(chunks, chunk: int, n: int) -> int:
    """How many rollouts the chunks ``chunks`` (indices) of ``chunk`` rollouts hold."""
    return sum(min(chunk, n - k * chunk) for k in chunks)


def _done(out: Path, n_chunks: int) -> list[int]:
    return [k for k in range(n_chunks) if chunk_path(out, k).exists()]


def prepare(out: Path, campaign: Campaign, chunk: int, *, resume: bool, force: bool) -> list:
    """Check ``out`` and open its chunk store; the indices of the chunks already done.

    Without ``resume`` the directory must be absent or empty (``force`` empties it first).
    With ``resume`` it must hold a store whose manifest equals ``campaign``.

    **Raises:** ``ValueError`` naming the path, or the first argument that differs.
    """
    out = Path(out)
    store = _chunks_dir(out)
    n_chunks = -(-campaign.n // chunk)
    manifest = {"campaign": campaign.to_dict(), "chunk_size": chunk, "chunks": n_chunks}
    owner = type(campaign).__name__  # the settings' name in messages (the CLI's flags)
    if resume:
        if out.exists() and not out.is_dir():
            raise ValueError(f"resume=True: output directory {out} is an existing file")
        path = store / _MANIFEST
        if not path.exists():
            raise ValueError(
                f"resume=True: {out} holds no unfinished run (no {path}); start it without "
                "resume=True"
            )
        try:
            stored = json.loads(read_text_file(path, "run manifest"))
        except json.JSONDecodeError as exc:
            raise ValueError(f"resume=True: run manifest {path} is not valid JSON: {exc}") from None
        old = stored.get("campaign", {}) if isinstance(stored, dict) else {}
        for key, value in manifest["campaign"].items():
            if old.get(key) != value:
                raise ValueError(
                    f"resume=True: {out} was started with {key}={old.get(key)!r}, not "
                    f"{value!r} ({owner}.{key}); resume with the same settings, or start anew "
                    "with force=True"
                )
        if stored.get("chunk_size") != chunk:
            raise ValueError(
                f"resume=True: {out} was run in chunks of {stored.get('chunk_size')} rollouts, "
                f"this run would use {chunk} ({owner}.chunk rounded to whole blocks on every "
                "device: use as many devices as the first run)"
            )
        claim_output(out)  # one resume at a time (a fresh run claims it in check_output_dir)
        return _done(out, n_chunks)
    check_output_dir(out, force)
    if out.is_dir() and force:
        for entry in out.iterdir():
            shutil.rmtree(entry) if entry.is_dir() and not entry.is_symlink() else entry.unlink()
    store.mkdir(parents=True, exist_ok=True)
    write_json(store / _MANIFEST, manifest)
    return []


def _write_chunk(out: Path, k: int, lo: int, hi: int, metrics: Metrics, z: np.ndarray) -> None:
    d = _chunks_dir(out)
    write_npy(d / f"{k:06d}.z.npy", z)
    write_npz_chunk(out, k, lo=lo, hi=hi, **metrics._asdict())  # the commit


def _chunk_metrics(out: Path, k: int) -> Metrics:
    with np.load(_chunks_dir(out) / f"{k:06d}.npz", allow_pickle=False) as f:
        return Metrics(**{name: f[name] for name in Metrics._fields})


def _flat_columns(out: Path) -> dict[str, tuple[str, int | None]]:
    """Each flat metric name (:func:`~agriuav_jax.ensemble.montecarlo.flat_metrics`) → the chunk
    field it comes from and its component (None: the whole (C,) field)."""
    with np.load(_chunks_dir(out) / f"{0:06d}.npz", allow_pickle=False) as f:
        shapes = {name: f[name].shape for name in Metrics._fields}
    m = Metrics(**{name: np.zeros((1,) + shapes[name][1:]) for name in Metrics._fields})
    where = {}
    for name in mc.flat_metrics(m):
        if name in Metrics._fields:
            where[name] = (name, None)
            continue
        field, label = name.rsplit("_", 1)
        labels = ("roll", "pitch", "yaw") if field.startswith("attitude") else ("x", "y", "z")
        where[name] = (field, labels.index(label))
    return where


def _column(out: Path, n_chunks: int, where: tuple[str, int | None]) -> np.ndarray:
    """One flat metric over all rollouts (N,), read chunk by chunk (only that field)."""
    field, j = where
    d = _chunks_dir(out)
    parts = []
    for k in range(n_chunks):
        with np.load(d / f"{k:06d}.npz", allow_pickle=False) as f:
            v = f[field]
        parts.append(v if j is None else v[:, j].copy())
    return np.concatenate(parts)


#: z-error values read at once when taking its percentiles over time (memory ≈ 8 B each).
_Z_BLOCK = 1 << 22


def _z_percentiles(out: Path, n_chunks: int, n_saved: int, n: int) -> np.ndarray:
    """(len(PERCENTILES), S) exact percentiles over all N rollouts of the z error.

    The chunk files are (C, S) (rollout-major); they are first copied chunk by chunk into
    one time-major scratch file (S, N) with plain writes, then read a block of whole time
    rows at a time (at most :data:`_Z_BLOCK` values, at least one row of N): memory is a
    chunk plus a block, whatever N (no memory map stays open, so no page of the files
    counts in the process's resident memory)."""
    d = _chunks_dir(out)
    scratch = d / "z_time_major.tmp"
    dtype = None
    with open(scratch, "wb") as f:
        lo = 0
        for k in range(n_chunks):
            z = np.load(d / f"{k:06d}.z.npy")
            dtype = z.dtype
            c = z.shape[0]
            zt = np.ascontiguousarray(z.T)
            for t in range(n_saved):
                f.seek((t * n + lo) * dtype.itemsize)
                f.write(zt[t].tobytes())
            lo += c
    q = np.empty((len(PERCENTILES), n_saved))
    rows = max(1, _Z_BLOCK // max(n, 1))
    with open(scratch, "rb") as f:
        for a in range(0, n_saved, rows):
            b = min(a + rows, n_saved)
            f.seek(a * n * dtype.itemsize)
            block = np.fromfile(f, dtype=dtype, count=(b - a) * n).reshape(b - a, n)
            q[:, a:b] = np.percentile(block, PERCENTILES, axis=1)
    scratch.unlink()
    return q


def _records(source, n: int, chunk: int):
    """Every profile's record, chunk by chunk, as :func:`~agriuav_jax.ensemble.montecarlo.
    sample_profiles` gives them (drawn again where the source samples)."""
    for lo in range(0, n, chunk):
        hi = min(lo + chunk, n)
        _, recs = source.take(lo, hi)
        yield lo, hi, recs


def run_campaign(
    out: Path,
    campaign: Campaign,
    gains: Gains,
    profiles: MassProfile | mc.SampledProfiles,
    records: list[dict] | None,
    reference,
    *,
    resume: bool = False,
    force: bool = False,
    mesh=None,
    progress: Callable[[int], None] | None = None,
    on_start: Callable[[int, int], None] | None = None,
    conditions: Conditions = IDEAL,
    params: UAVParams = UAVParams(),
) -> tuple[dict, dict] | tuple[None, None]:
    """Run (or finish) a Monte-Carlo campaign into ``out``; on several processes every one
    calls it with the same arguments and only process 0 touches the disk.

    ``profiles`` is a :class:`~agriuav_jax.ensemble.montecarlo.SampledProfiles` of the campaign's
    family, N and seed (each chunk's profiles drawn when it runs, their records again when
    the files are written: memory independent of N), or a batched (N, K) profile with its
    ``records`` from :func:`~agriuav_jax.ensemble.montecarlo.sample_profiles` (``records`` None
    with a sampled source); ``conditions`` are those that
    ``campaign.conditions`` records (rollout i draws its noise from ``(seed, i)``).
    ``progress(k)`` is called after each chunk with its rollout count, ``on_start(done,
    total)`` once with the rollouts already done (a resumed run) and N. Writes
    ``summary.json``, ``profiles.csv``, ``run.json``, ``z_error_percentiles.npz`` and
    plots (see ``docs/monte-carlo.md``).

    **Returns:** ``(summary, run)``, the contents of ``summary.json`` and ``run.json``, on
    process 0; ``(None, None)`` on the others.
    **Raises:** ``ValueError`` for a bad output directory or a mismatched resume (every
    process raises it, so none is left waiting).
    """
    out = Path(out)
    mesh = chunks.make_mesh() if mesh is None else mesh
    n = campaign.n
    source = mc.profile_source(profiles, records)
    if source.n != n:
        raise ValueError(f"profiles hold {source.n} histories, the campaign {n}")
    chunk = chunks.chunk_size(n, campaign.chunk, campaign.block, mesh.devices.size)
    n_chunks = -(-n // chunk)
    config = SimConfig(T=campaign.T, dt=campaign.dt, save_every=campaign.save_every)
    writer = jax.process_index() == 0
    done = open_store(out, campaign, chunk, n_chunks, resume=resume, force=force)
    if on_start is not None:
        on_start(rollouts_in(done, chunk, n), n)
    start = time.perf_counter()
    for k, lo, hi, metrics, z in mc.iter_chunks(
        gains,
        source,
        reference,
        config=config,
        chunk=campaign.chunk,
        block=campaign.block,
        mesh=mesh,
        skip=set(done),
        conditions=conditions,
        seed=campaign.seed,
        params=params,
    ):
        if writer:
            _write_chunk(out, k, lo, hi, metrics, z)
        if progress is not None:
            progress(hi - lo)
    wall = time.perf_counter() - start
    if not writer:
        return None, None
    ctx = _Finished(out, campaign, source, n_chunks, chunk, config)
    summary, header, rows, where, order = _summary(ctx, getattr(profiles, "config", None))
    rmse_xyz = _column(out, n_chunks, where["rmse_xyz"])
    diverged = _column(out, n_chunks, where["diverged"])
    none = Metrics(**dict.fromkeys(Metrics._fields))
    worst = mc.worst_indices(none._replace(diverged=diverged, rmse_xyz=rmse_xyz), 5)
    steps = round(campaign.T / campaign.dt)
    worst_sol = mc.rollouts_of(
        gains,
        source,
        worst,
        reference,
        config=SimConfig(T=campaign.T, dt=campaign.dt, save_every=math.gcd(steps, 10)),
        conditions=conditions,
        seed=campaign.seed,
    )
    t = mc.saved_times(config)
    q = _z_percentiles(out, n_chunks, t.size, n)
    ran = n - rollouts_in(done, chunk, n)

    write_json(out / "summary.json", summary)
    write_csv(out / "profiles.csv", header, rows)
    write_npz(out / "z_error_percentiles.npz", t=t, percentiles=np.array(PERCENTILES), z_error=q)
    run = chunks.run_record(campaign.to_dict(), wall, ran, len(done), mesh, chunk)
    run["vehicle_steps_per_s"] = run["rollouts_per_s"] * steps
    run["worst_indices"] = [int(i) for i in worst]
    write_json(out / "run.json", run)
    _plots(ctx, where, t, q, worst, worst_sol, rmse_xyz, diverged)
    del rmse_xyz, diverged
    drop_chunk_store(out, n_chunks)
    return summary, run


class _Finished(NamedTuple):
    """A campaign whose chunks are all on disk: what its results are made from."""

    out: Path
    campaign: Campaign
    source: object  # the profile source (SampledProfiles or HeldProfiles)
    n_chunks: int
    chunk: int
    config: SimConfig


def _summary(ctx: _Finished, family_config):
    """``summary.json``'s content (the statistics one metric column at a time), and
    ``profiles.csv``'s header and rows (a generator, a chunk at a time), the metric
    columns' places in the chunk files and the families in order: memory does not grow
    with N beyond a few (N,) columns."""
    out, campaign, source, n_chunks, chunk = (
        ctx.out,
        ctx.campaign,
        ctx.source,
        ctx.n_chunks,
        ctx.chunk,
    )
    n = campaign.n
    # the records once over (the header's columns, each rollout's family)
    param_names: list[str] = []
    families: list[str] = []
    codes = np.empty(n, np.int8)
    for lo, hi, recs in _records(source, n, chunk):
        for r in recs:
            param_names += [k for k in r if k != "family" and k not in param_names]
            if r["family"] not in families:
                families.append(r["family"])
        codes[lo:hi] = [families.index(r["family"]) for r in recs]
    order = sorted(families)
    codes = np.array([order.index(f) for f in families], np.int8)[codes]
    where = _flat_columns(out)
    family_config = family_config or mc.FamilyConfig()
    summary = {**campaign.to_dict(), "mass_range_kg": list(family_config.mass_range)}
    del summary["chunk"], summary["block"], summary["gains"]  # they do not change results
    if summary["vehicle"] is None:  # the paper's airframe: summary.json as before vehicles
        del summary["vehicle"]
    summary.update(
        mc.summarize_columns(lambda k: _column(out, n_chunks, where[k]), list(where), codes, order)
    )
    header = ["index", "family", *param_names, *where]

    def rows():
        for c, (lo, _, recs) in enumerate(_records(source, n, chunk)):
            cols = mc.flat_metrics(_chunk_metrics(out, c))
            for i, r in enumerate(recs):
                yield [
                    lo + i,
                    r["family"],
                    *(r.get(name) for name in param_names),
                    *(v[i] for v in cols.values()),
                ]

    return summary, header, rows(), where, order


def _plots(ctx: _Finished, where, t, q, worst, worst_sol, rmse_xyz, diverged) -> None:
    """The campaign's figures: RMSE histograms, the z-error fan chart, the worst cases."""
    from .. import plots

    out = ctx.out
    plots.save_figure(
        plots.histograms(
            {"z-RMSE [m]": _column(out, ctx.n_chunks, where["rmse_z"]), "xyz-RMSE [m]": rmse_xyz}
        ),
        out / "rmse_histograms.png",
    )
    plots.save_figure(plots.fan_chart_percentiles(t, q, PERCENTILES), out / "z_error_fan.png")
    labels = [
        f"#{i} {ctx.source.take(int(i), int(i) + 1)[1][0]['family']}"
        + (" (diverged)" if diverged[i] else f" xyz-RMSE {rmse_xyz[i]:.3f} m")
        for i in worst
    ]
    plots.save_figure(plots.worst_cases(worst_sol, labels), out / "worst_cases.png")


def drop_chunk_store(out: Path, n_chunks: int) -> None:
    """Every result is in place: drop the chunk files, the manifest last."""
    store = _chunks_dir(out)
    for k in range(n_chunks):
        for name in (f"{k:06d}.z.npy", f"{k:06d}.npz"):
            (store / name).unlink(missing_ok=True)
    (store / _MANIFEST).unlink(missing_ok=True)
    shutil.rmtree(store, ignore_errors=True)  # and what a killed write left behind


def open_store(out: Path, campaign, chunk: int, n_chunks: int, *, resume: bool,
               force: bool) -> list[int]:  # fmt: skip
    """:func:`prepare` on process 0, and its verdict on every process: the chunks already
    done, or the ``ValueError`` it raised (raised on every process, so none is left
    waiting)."""
    error, done = "", []
    if jax.process_index() == 0:
        try:
            done = prepare(out, campaign, chunk, resume=resume, force=force)
        except ValueError as exc:
            error = str(exc)
    return share_verdict(done, error, n_chunks)


def share_verdict(done: list[int], error: str, n_chunks: int) -> list[int]:
    """Process 0's verdict (an error, or the chunks already done) on every process."""
    if jax.process_count() == 1:
        if error:
            raise ValueError(error)
        return done
    from jax.experimental import multihost_utils

    msg = np.zeros(1024, np.uint8)
    raw = error.encode()[:1024]
    msg[: len(raw)] = np.frombuffer(raw, np.uint8)
    mask = np.zeros(n_chunks, np.int32)
    mask[done] = 1
    msg, mask = multihost_utils.broadcast_one_to_all((msg, mask))
    text = bytes(np.asarray(msg)).rstrip(b"\0").decode(errors="replace")
    if text:
        raise ValueError(text if jax.process_index() == 0 else f"process 0 refused: {text}")
    return [int(k) for k in np.flatnonzero(np.asarray(mask))]
