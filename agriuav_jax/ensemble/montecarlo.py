"""Monte-Carlo over payload histories (SPEC §4 families): sampling, sharded chunks, statistics.

This module sits beside :mod:`agriuav_jax.sim.rollout` and calls it:

- :func:`sample_profiles` (from :mod:`agriuav_jax.model.families`, re-exported here) draws N mass
  profiles of a family (``step``, ``ramp``, ``spray``, ``drop``, ``mixed``) from a seed into
  one batched :class:`MassProfile` of fixed width :data:`K_MAX`, and records each profile's
  parameters. Profile ``i`` depends only on ``(seed, i)``, so a run of N profiles is a
  prefix of a run of more.
- :func:`run` simulates them in chunks of C rollouts, each chunk sharded across all JAX
  devices with ``shard_map`` over a named mesh axis ``"batch"``; it keeps only the metrics
  and the decimated z error of each rollout, so memory stays flat in N.
- :func:`summarize` turns the per-rollout metrics into the statistics of ``summary.json``.

Rollouts are independent, element-wise computations: the result of a profile does not
depend on the chunk size, on the device count or on its neighbours (tests check this).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time
from collections.abc import Callable, Container

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from ..field.conditions import IDEAL, Conditions, schedule
from ..field.noise import rollout_keys
from ..flight.laws import Gains
from ..model.families import (
    FAMILIES,
    K_MAX,
    FamilyConfig,
    HeldProfiles,
    SampledProfiles,
    profile_source,
    sample_profiles,
)
from ..model.mass import MassProfile
from ..model.params import UAVParams
from ..sim.metrics import Metrics
from ..sim.rollout import SimConfig, Solution, batch_rollout, check_gains_shape, initial_state
from .chunks import chunk_size, global_array, host_rows, make_mesh, map_chunks, to_host

__all__ = [
    "FAMILIES",
    "K_MAX",
    "FamilyConfig",
    "sample_profiles",
    "SampledProfiles",
    "HeldProfiles",
    "profile_source",
    "make_mesh",
    "use_every_cpu_core",
    "init_distributed",
    "chunk_size",
    "global_array",
    "to_host",
    "stats",
    "iter_chunks",
    "run",
    "saved_times",
    "MonteCarloResult",
    "flat_metrics",
    "summarize",
    "summarize_metrics",
    "summarize_columns",
    "worst_indices",
    "rollouts_of",
]


def use_every_cpu_core() -> None:
    """Make each CPU core a JAX device, for :func:`run`'s sharding, unless ``XLA_FLAGS``
    already sets ``--xla_force_host_platform_device_count``. Call it before JAX starts its
    backend (importing this package does not start it; the first array or device query does).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:
        n = os.cpu_count() or 1
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def init_distributed(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> None:
    """Join JAX's multi-process runtime (one call per process, before any computation).

    With all three arguments (``coordinator`` as ``HOST:PORT``, the process count and this
    process's id in ``[0, num_processes)``) they are passed to
    ``jax.distributed.initialize``; with none, JAX detects a cluster launcher (SLURM, Open
    MPI, Kubernetes ...). CPU collectives use gloo, so that hosts without accelerators can
    gather results as well as GPUs can.

    **Raises:** ``ValueError`` when only some of the three are given or they are out of range.
    """
    given = [a is not None for a in (coordinator, num_processes, process_id)]
    if any(given) and not all(given):
        raise ValueError(
            "init_distributed.coordinator, init_distributed.num_processes and "
            "init_distributed.process_id go together: give all three "
            "(or none, to let a cluster launcher set them)"
        )
    if all(given):
        host, _, port = coordinator.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise ValueError(f"init_distributed.coordinator must be HOST:PORT, got {coordinator!r}")
        if num_processes < 1:
            raise ValueError(f"init_distributed.num_processes must be >= 1, got {num_processes}")
        if not 0 <= process_id < num_processes:
            raise ValueError(
                f"init_distributed.process_id must lie in [0, {num_processes - 1}], "
                f"got {process_id}"
            )
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    if all(given):
        jax.distributed.initialize(coordinator, num_processes=num_processes, process_id=process_id)
    else:
        jax.distributed.initialize()


@dataclasses.dataclass
class MonteCarloResult:
    """Per-rollout results of :func:`run`, NumPy arrays with leading axis N.

    - ``metrics``: :class:`~agriuav_jax.sim.metrics.Metrics` with (N, ...) arrays.
    - ``t``: (S,) times of the decimated z error [s]; ``z_error``: (N, S) ``z - z_ref`` [m].
    - ``wall_s``: wall time of the rollouts [s] (compile included); ``devices``: how many.
    """

    metrics: Metrics
    t: np.ndarray
    z_error: np.ndarray
    wall_s: float
    devices: int


#: Rollouts per vectorised block on each device. Every block has this width whatever the
#: chunk size and the device count, so every profile runs through the same compiled loop
#: body: results are bitwise identical across chunkings (and the block stays in cache).
BLOCK = 128


@functools.lru_cache(maxsize=16)
def _sharded_runner(config: SimConfig, mesh: Mesh, block: int) -> Callable:
    """The jitted, sharded runner of one chunk; cached so repeated runs do not recompile."""

    def one_block(params, gains, times, masses, key_data, reference, x0, conditions):
        keys = jax.random.wrap_key_data(key_data)
        sol = batch_rollout(
            params, gains, MassProfile(times, masses), reference, x0, config, conditions, keys
        )
        z_err = sol.state[:, :, 2] - sol.ref[:, :, 2]
        return sol.metrics, z_err

    def local(params, gains, times, masses, key_data, reference, x0, conditions):
        n_sub = times.shape[0] // block
        split = lambda x: x.reshape((n_sub, block) + x.shape[1:])  # noqa: E731
        out = jax.lax.map(
            lambda tmk: one_block(params, gains, tmk[0], tmk[1], tmk[2], reference, x0, conditions),
            (split(times), split(masses), split(key_data)),
        )
        return jax.tree.map(lambda x: x.reshape((n_sub * block,) + x.shape[2:]), out)

    batch = P("batch")
    fn = jax.shard_map(
        local,
        mesh=mesh,
        in_specs=(P(), P(), batch, batch, batch, P(), P(), P()),
        out_specs=(batch, batch),
        check_vma=False,  # rollouts are independent: no collectives, nothing to check
    )
    return jax.jit(fn)


def iter_chunks(
    gains: Gains,
    profiles: MassProfile,
    reference,
    *,
    config: SimConfig = SimConfig(),
    params: UAVParams = UAVParams(),
    chunk: int = 1024,
    mesh: Mesh | None = None,
    block: int = BLOCK,
    skip: Container[int] = (),
    conditions: Conditions = IDEAL,
    seed: int = 0,
):
    """Simulate ``profiles`` chunk by chunk, yielding each as it finishes: a batched
    :class:`MassProfile` (N, K), or a :class:`SampledProfiles` (each chunk's profiles drawn
    when it runs).

    Yields ``(k, lo, hi, metrics, z_error)`` for chunk ``k`` of profiles ``[lo, hi)``, with
    :class:`Metrics` of (hi − lo, ...) NumPy arrays and the decimated z error (hi − lo, S)
    [m], on every process. Under field ``conditions`` the noise and turbulence of profile
    i come from ``rollout_keys(seed, i)``: independent of chunks and devices. Chunks whose
    index is in ``skip`` are not run (a resumed run); on several processes every one must
    pass the same ``skip``. The chunk boundaries depend on ``n``, ``chunk``, ``block`` and
    the device count (:func:`chunk_size`).
    """
    if not (isinstance(chunk, int | np.integer) and chunk >= 1):
        raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
    if not (isinstance(block, int | np.integer) and block >= 1):
        raise ValueError(f"block must be an integer >= 1, got {block!r}")
    check_gains_shape(gains, batched=False)
    schedule(conditions, config.dt)
    mesh = make_mesh() if mesh is None else mesh
    dtype = np.dtype(jnp.result_type(float))
    gains = jax.tree.map(lambda x: jnp.asarray(x, dtype), gains)
    x0 = initial_state(reference, dtype)
    runner = _sharded_runner(config, mesh, block)
    source = profile_source(profiles)
    n = source.n
    chunk = chunk_size(n, chunk, block, mesh.devices.size)

    def inputs(lo, hi):
        part, _ = source.take(lo, hi)
        keys = rollout_keys(seed, lo + np.arange(hi - lo))
        arrays = (
            np.asarray(part.times).astype(dtype),
            np.asarray(part.masses).astype(dtype),
            np.asarray(jax.random.key_data(keys)),
        )
        return arrays, None

    def run_chunk(t_c, m_c, k_c, keep):
        return runner(params, gains, t_c, m_c, k_c, reference, x0, conditions)

    for k, lo, hi, (metrics, z_err), _ in map_chunks(
        run_chunk, inputs, n, chunk, mesh=mesh, skip=skip
    ):
        yield k, lo, hi, host_rows(metrics, hi - lo), host_rows(z_err, hi - lo)


def run(
    gains: Gains,
    profiles: MassProfile,
    reference,
    *,
    config: SimConfig = SimConfig(),
    params: UAVParams = UAVParams(),
    chunk: int = 1024,
    mesh: Mesh | None = None,
    block: int = BLOCK,
    progress: Callable[[int], None] | None = None,
    conditions: Conditions = IDEAL,
    seed: int = 0,
) -> MonteCarloResult:
    """Simulate every profile of a batched ``profiles`` (N, K), ``chunk`` rollouts at a time,
    and keep every result in memory (see :mod:`agriuav_jax.ensemble.campaign` for runs that
    stream to disk and resume).

    Each chunk is padded to a multiple of ``block`` × the device count (the padding is
    dropped), sharded across ``mesh`` (default: all devices), and run ``block`` rollouts
    at a time on each device. ``config.save_every`` sets the
    decimation of the kept z error. ``progress(k)`` is called after each chunk with the
    number of rollouts it finished. ``conditions`` (default ideal) apply to every rollout;
    rollout i draws its noise from ``rollout_keys(seed, i)``.

    **Raises:** ``ValueError`` for ``chunk`` < 1, gains of the wrong shape or conditions
    whose rates do not fit ``config.dt``.
    """
    mesh = make_mesh() if mesh is None else mesh
    metric_chunks, z_chunks = [], []
    start = time.perf_counter()
    for _, lo, hi, metrics, z_err in iter_chunks(
        gains,
        profiles,
        reference,
        config=config,
        params=params,
        chunk=chunk,
        mesh=mesh,
        block=block,
        conditions=conditions,
        seed=seed,
    ):
        metric_chunks.append(metrics)
        z_chunks.append(z_err)
        if progress is not None:
            progress(hi - lo)
    wall = time.perf_counter() - start
    metrics = jax.tree.map(lambda *xs: np.concatenate(xs), *metric_chunks)
    return MonteCarloResult(
        metrics, saved_times(config), np.concatenate(z_chunks), wall, mesh.devices.size
    )


def saved_times(config: SimConfig) -> np.ndarray:
    """(S,) times [s] of the decimated z error that :func:`run` keeps."""
    return np.arange(config.n_saved) * (config.save_every * config.dt)


def flat_metrics(m: Metrics) -> dict[str, np.ndarray]:
    """Per-rollout metrics as named (N,) columns (``rmse_z``, ``attitude_..._roll``, ...)."""
    out: dict[str, np.ndarray] = {}
    for name, value in m._asdict().items():
        v = np.asarray(value)
        if v.ndim == 2 and v.shape[1] == 3:
            labels = ("roll", "pitch", "yaw") if name.startswith("attitude") else ("x", "y", "z")
            for j, lab in enumerate(labels):
                out[f"{name}_{lab}"] = v[:, j]
        else:
            out[name] = v
    return out


_STAT_KEYS = ("mean", "std", "median", "p95", "p99", "max", "min")


def stats(v: np.ndarray) -> dict:
    """Mean, std, median, p95, p99, max and min of ``v`` (N,) (each None where N is 0)."""
    v = np.asarray(v, dtype=float)
    if v.size == 0:
        return {k: None for k in _STAT_KEYS}
    return {
        "mean": float(np.mean(v)),
        "std": float(np.std(v)),
        "median": float(np.median(v)),
        "p95": float(np.percentile(v, 95)),
        "p99": float(np.percentile(v, 99)),
        "max": float(np.max(v)),
        "min": float(np.min(v)),
    }


def summarize(result: MonteCarloResult, records: list[dict]) -> dict:
    """``summary.json`` content of a :class:`MonteCarloResult` (:func:`summarize_metrics`)."""
    return summarize_metrics(result.metrics, records)


def summarize_metrics(metrics: Metrics, records: list[dict]) -> dict:
    """``summary.json`` content: statistics of every metric (N rollouts) over all rollouts
    (and over the rollouts that did not diverge), the diverged count and rate, saturation
    and premise-box statistics, and a per-family breakdown. Quantiles are exact (NumPy's
    linear interpolation over all N values). Nothing is dropped: a diverged rollout's
    metrics are finite (frozen at divergence) and counted in ``metrics``."""
    cols = flat_metrics(metrics)
    names = sorted(set(r["family"] for r in records))
    codes = np.array([names.index(r["family"]) for r in records], np.int8)
    return summarize_columns(cols.__getitem__, list(cols), codes, names)


def summarize_columns(
    column: Callable[[str], np.ndarray], names: list[str], family: np.ndarray, families: list
) -> dict:
    """:func:`summarize_metrics` one metric at a time: ``column(name)`` gives the (N,)
    values of the flat metric ``name`` (:func:`flat_metrics`' names, ``names`` in its
    order, ``diverged`` among them), ``family`` (N,) each rollout's index into
    ``families`` (sorted names). Memory: a few (N,) columns at once."""
    diverged = column("diverged").astype(bool)
    names = [k for k in names if k != "diverged"]
    n = diverged.size
    ok = ~diverged
    per_family = {}
    rmse_z, rmse_xyz = column("rmse_z"), column("rmse_xyz")
    for code, fam in enumerate(families):
        sel = family == code
        if not sel.any():
            continue
        per_family[fam] = {
            "n": int(sel.sum()),
            "diverged": int(diverged[sel].sum()),
            "rmse_z_mean": float(np.mean(rmse_z[sel])),
            "rmse_xyz_mean": float(np.mean(rmse_xyz[sel])),
            "rmse_xyz_p95": float(np.percentile(rmse_xyz[sel], 95)),
        }
    del rmse_z, rmse_xyz
    sat = column("saturation_fraction")
    oob = column("premise_out_of_bounds_fraction")
    metrics, not_diverged = {}, {}
    for k in names:
        v = column(k)
        metrics[k], not_diverged[k] = stats(v), stats(v[ok])
    return {
        "n": int(n),
        "diverged": {"count": int(diverged.sum()), "rate": float(diverged.mean())},
        "saturation": {
            "rollouts_with_any": int((sat > 0).sum()),
            "rate_of_rollouts": float((sat > 0).mean()),
            "time_fraction": stats(sat),
        },
        "premise_box": {
            "rollouts_with_any_excursion": int((oob > 0).sum()),
            "rate_of_rollouts": float((oob > 0).mean()),
            "time_fraction": stats(oob),
        },
        "metrics": metrics,
        "metrics_not_diverged": not_diverged,
        "per_family": per_family,
    }


def worst_indices(result: MonteCarloResult | Metrics, k: int = 5) -> np.ndarray:
    """The ``k`` worst rollouts of a result (or of its metrics): diverged ones first, then by
    xyz RMSE, descending (ties by index)."""
    m = result.metrics if isinstance(result, MonteCarloResult) else result
    score = np.where(np.asarray(m.diverged), np.inf, np.asarray(m.rmse_xyz))
    order = np.lexsort((np.arange(score.size), -score))
    return order[: min(k, score.size)]


def rollouts_of(
    gains: Gains,
    profiles: MassProfile,
    indices,
    reference,
    *,
    config: SimConfig,
    params: UAVParams = UAVParams(),
    conditions: Conditions = IDEAL,
    seed: int = 0,
) -> Solution:
    """Full solutions (states, references, masses) of selected profiles (of a batched
    :class:`MassProfile` or a :class:`SampledProfiles`), for plots; under
    ``conditions`` each with the noise it had in :func:`run` with ``seed``."""
    from ..sim.rollout import simulate_batch

    idx = np.asarray(indices)
    source = profile_source(profiles)
    parts = [source.take(int(i), int(i) + 1)[0] for i in idx]
    sub = MassProfile(
        jnp.asarray(np.concatenate([np.asarray(p.times) for p in parts])),
        jnp.asarray(np.concatenate([np.asarray(p.masses) for p in parts])),
    )
    return simulate_batch(
        params,
        gains,
        sub,
        reference,
        config=config,
        conditions=conditions,
        keys=rollout_keys(seed, idx),
    )
