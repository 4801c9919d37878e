"""One chunk loop for every ensemble (issue 48 §3): a compiled batch function mapped over
the chunks of a campaign's N draws.

Each chunk of draws ``[lo, hi)`` is padded to one shape (the last draw repeated, so that the
batch function compiles once), placed as global arrays sharded over the mesh's ``"batch"``
axis, skipped where a resumed store already holds it, and its per-draw results brought
back to the host with the padding dropped. The Monte-Carlo of mass profiles
(:func:`agriuav_jax.ensemble.montecarlo.iter_chunks`), the spray campaign
(:func:`agriuav_jax.mission.spray_campaign.run_spray_campaign`) and their run records
(``run.json``, :func:`run_record`) are built on it; the store and resume are
:mod:`agriuav_jax.ensemble.campaign`'s.
"""

from __future__ import annotations

from collections.abc import Callable, Container, Iterator, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

__all__ = [
    "make_mesh",
    "global_array",
    "to_host",
    "chunk_size",
    "map_chunks",
    "host_rows",
    "run_record",
]


def make_mesh(devices=None) -> Mesh:
    """A 1-D device mesh with axis ``"batch"`` over ``devices`` (default: all JAX devices)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), ("batch",))


def global_array(host: np.ndarray, sharding: NamedSharding) -> jax.Array:
    """A sharded array from a host array that every process holds in full (the draws are
    made deterministically, so on several hosts each one makes the same N)."""
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def to_host(x: jax.Array) -> np.ndarray:
    """The whole array on this host (gathered from the other processes on several hosts)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def chunk_size(n: int, chunk: int, block: int, n_devices: int) -> int:
    """The chunk :func:`map_chunks` is given for ``n`` draws: ``chunk`` rounded up to whole
    blocks of ``block`` draws on every one of ``n_devices``, and no more than ``n`` needs."""
    unit = block * n_devices
    return min(-(-chunk // unit), -(-n // unit)) * unit


def map_chunks(
    run: Callable,
    inputs: Callable[[int, int], tuple[Sequence[np.ndarray], object]],
    n: int,
    chunk: int,
    *,
    mesh: Mesh,
    skip: Container[int] = (),
) -> Iterator[tuple[int, int, int, object, object]]:
    """Map the compiled batch function ``run`` over the chunks of ``n`` draws.

    ``inputs(lo, hi)`` gives ``(arrays, info)`` for draws ``[lo, hi)``: the host arrays, each
    with a leading axis of ``hi − lo``, and what else the caller keeps of those draws
    (``None`` where nothing). The arrays are padded to ``chunk`` rows by repeating the last
    draw, sharded over ``mesh``'s ``"batch"`` axis, and ``run(*arrays, hi − lo)`` is called on
    them. ``chunk`` is a multiple of the device count (:func:`chunk_size`). Chunks whose
    index is in ``skip`` are neither made nor run (a resumed store holds them).

    Yields ``(k, lo, hi, out, info)`` per chunk ``k`` as it finishes, ``out`` what ``run``
    returned (on the devices: :func:`host_rows` brings per-draw results home without the
    padding).
    """
    if not (isinstance(chunk, int | np.integer) and chunk >= 1):
        raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
    sharding = NamedSharding(mesh, P("batch"))
    for k, lo in enumerate(range(0, n, chunk)):
        if k in skip:
            continue
        hi = min(lo + chunk, n)
        pad = np.minimum(np.arange(chunk), hi - lo - 1)  # the same shape every chunk
        host, info = inputs(lo, hi)
        arrays = [global_array(np.asarray(h)[pad], sharding) for h in host]
        yield k, lo, hi, run(*arrays, hi - lo), info


def host_rows(tree, keep: int):
    """Every leaf of ``tree`` on this host, its first ``keep`` rows (a chunk's padding dropped)."""
    return jax.tree.map(lambda x: to_host(x)[:keep], tree)


def run_record(
    campaign: dict, wall: float, ran: int, resumed: int, mesh: Mesh, chunk: int,
    unit: str = "rollouts",
) -> dict:  # fmt: skip
    """What ``run.json`` records of a session of a campaign (settings as ``campaign``): the
    wall time [s], the ``ran`` draws this session (called ``unit``) and their rate [1/s],
    the ``resumed`` chunks, the devices, processes, device kind, the real chunk and JAX's
    version. Nothing in it changes a result."""
    return {
        "campaign": campaign,
        "wall_s": wall,
        f"{unit}_this_session": ran,
        "chunks_resumed": resumed,
        f"{unit}_per_s": ran / wall if wall > 0 else float("nan"),
        "devices": int(mesh.devices.size),
        "processes": jax.process_count(),
        "device_kind": jax.devices()[0].device_kind,
        "chunk": chunk,
        "jax": jax.__version__,
    }
