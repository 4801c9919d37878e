"""Test settings: float64 and loud broadcasting, as in diffrax's test suite.

``AGRIUAV_COMPILE_REPORT=DIR`` records, per test, the seconds JAX spent tracing, lowering
and compiling (XLA) against the test's wall time, one JSON file per process in ``DIR``;
``python tests/compile_report.py DIR`` sums them: where the suite's time goes.

Every test runs with ``jax_enable_x64`` (finite differences need it) and
``jax_numpy_rank_promotion="raise"`` so that an accidental broadcast fails, on four fake CPU
devices (``--xla_force_host_platform_device_count=4``), with XLA's CPU elemental emitters
(``--xla_cpu_use_fusion_emitters=false``, where this jaxlib has the flag: they compile
faster), and with JAX's ``jax_disable_most_optimizations`` (LLVM at ``-O0``: the suite
spent 15 % less CPU, docs/performance.md); ``AGRIUAV_TEST_XLA_DEFAULTS=1`` keeps XLA's
defaults for both. A test marked ``xla_optimized`` (a property of the optimised program
itself: the Monte-Carlo's bitwise reproducibility over chunks and devices, which holds for
the programs users run and not for ``-O0``'s) runs with the optimisations on and the
in-memory caches cleared around it.

Every process does its linear algebra on one BLAS thread (``OPENBLAS_NUM_THREADS=1``
unless the user set it): two workers on two cores with two OpenBLAS threads each slowed the
margin tests thirty-fold.

Compiled programs are shared through JAX's persistent compilation cache in a temporary
directory of this session (removed at the end; ``JAX_COMPILATION_CACHE_DIR`` set by the user
wins): the tuner, the falsifier and the notebooks each build their jitted functions afresh,
and identical programs (same HLO) then compile once per run instead of once per test, on
every pytest-xdist worker and notebook kernel (they inherit the environment), each program
that took 0.1 s or more to compile (``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS``). The
cache starts empty, so a fresh clone's run still compiles everything once.
"""

import atexit
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

#: XLA compiling is most of the suite's time (``tests/compile_report.py``). XLA's CPU
#: backend compiles this project's programs (long fused loops of small ops) in about 0.65
#: of the time with its elemental IR emitters instead of its newer fusion emitters, to the
#: same numbers; ``AGRIUAV_TEST_XLA_DEFAULTS=1`` runs the suite under XLA's defaults.
#: (docs/performance.md, "The test suite".)
_FAST_COMPILE = "--xla_cpu_use_fusion_emitters=false"


def _xla_knows(flag: str) -> bool:
    """Whether this jaxlib accepts the XLA flag (XLA aborts on an unknown one): probed in a
    child process, once per session (the xdist workers inherit the answer)."""
    probe = "import jax; jax.numpy.zeros(1).block_until_ready()"
    env = dict(os.environ, XLA_FLAGS=flag, JAX_PLATFORMS="cpu")
    run = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True)
    return run.returncode == 0


if "AGRIUAV_TEST_XLA_FLAGS" not in os.environ:  # the first process: the xdist controller
    if os.environ.get("AGRIUAV_TEST_XLA_DEFAULTS") != "1":
        # read by JAX at import in every process of the run: workers, kernels, subprocesses
        os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
    fast = os.environ.get("AGRIUAV_TEST_XLA_DEFAULTS") != "1" and _xla_knows(_FAST_COMPILE)
    # Four CPU devices, so that sharded runs are tested against one device (issue 3).
    os.environ["AGRIUAV_TEST_XLA_FLAGS"] = " ".join(
        ["--xla_force_host_platform_device_count=4"] + ([_FAST_COMPILE] if fast else [])
    )
    os.environ["XLA_FLAGS"] = (
        os.environ.get("XLA_FLAGS", "") + " " + os.environ["AGRIUAV_TEST_XLA_FLAGS"]
    ).strip()

#: One BLAS thread per process. ``make test`` runs two pytest-xdist workers (and notebook
#: kernels) on two cores; OpenBLAS's own two threads per process then spin against each
#: other and against XLA's compiler: the certificate's margin tests (SVDs and eigenvalues of
#: 100-state loops) took 30-40 times their time alone (178 s against 4.6 s). A setting the
#: user made wins; the workers and kernels inherit it from the first process, and this
#: process, which may have loaded numpy already, is limited through threadpoolctl.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # the first process: the xdist controller
    _cache = tempfile.mkdtemp(prefix="agriuav-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
#: Programs that compile in 0.1 s or more are cached, not only JAX's default 1 s: at -O0
#: most of the suite's programs compile in under a second, and with the default only the
#: longest were shared (a notebook wrote one entry). Measured on the whole suite, 843 s →
#: 797 s (docs/performance.md, "The test suite").
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.1")

import jax  # noqa: E402
import pytest  # noqa: E402
from threadpoolctl import threadpool_limits  # noqa: E402

threadpool_limits(int(os.environ["OPENBLAS_NUM_THREADS"]), "blas")

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "xla_optimized: run with XLA's optimisations on (a property of the optimised program)",
    )


@pytest.fixture(autouse=True)
def _xla_optimized(request):
    """Under the ``xla_optimized`` mark, the test compiles with JAX's optimisations on (the
    session's ``-O0`` off), with the compiled programs of before and of the test dropped so
    that neither kind is reused by the other (the persistent cache keys them apart)."""
    if request.node.get_closest_marker("xla_optimized") is None:
        yield
        return
    before = jax.config.read("jax_disable_most_optimizations")
    jax.clear_caches()
    jax.config.update("jax_disable_most_optimizations", False)
    try:
        yield
    finally:
        jax.config.update("jax_disable_most_optimizations", before)
        jax.clear_caches()


@pytest.fixture(scope="session")
def lmi_gains():
    """The default LMI gains (SPEC §6) and their certificates, solved once per session."""
    from agriuav_jax import synthesize

    return synthesize()


@pytest.fixture
def disk_full_at(monkeypatch):
    """``disk_full_at(module, n, where=None)``: the ``n``-th call of ``module.write_npz`` on
    a path ``where(path)`` accepts (every path by default) starts its file as
    :func:`agriuav_jax.io.atomic_write` does, writes part of it and fails as a full disk
    does (``OSError`` ``ENOSPC``); the other calls write. **Returns:** the paths that call
    saw, in order (the n-th is the one that failed)."""
    import errno

    from agriuav_jax.io import atomic_write

    def arm(module, n, where=None):
        real, seen = module.write_npz, []

        def write(path, **arrays):
            if where is None or where(path):
                seen.append(path)
                if len(seen) == n:

                    def partial(f):
                        f.write(b"PK partial")
                        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

                    atomic_write(path, partial)
            real(path, **arrays)

        monkeypatch.setattr(module, "write_npz", write)
        return seen

    return arm


def pytest_collection_modifyitems(config, items):
    """For pytest-xdist's ``--dist loadgroup`` (``make test``): each test file is one group,
    run on one worker (its module fixtures and compiled programs are shared), except the
    files of long, independent tests (the notebooks, each controller of the family), whose
    tests go one by one to whichever worker is free.

    The longest work goes first (:data:`_LONGEST_FIRST`, then the rest in file order): with
    ``--no-loadscope-reorder`` (``make test``) the scheduler hands out groups in collection
    order, so a long group or notebook last would leave the other worker idle while it
    runs, and the short files at the end fill both workers' tails. (xdist's own reorder
    sorts groups by their number of tests, which puts every ungrouped test, the notebooks
    among them, last.)"""
    rank = {name: i for i, name in enumerate(_LONGEST_FIRST)}
    order = {id(item): k for k, item in enumerate(items)}
    items.sort(key=lambda it: (rank.get(it.path.name, len(rank)), order[id(it)]))
    for item in items:
        if item.path.name not in _UNGROUPED:
            item.add_marker(pytest.mark.xdist_group(item.path.stem))


#: Test files by their measured time, longest first (docs/performance.md, "The test suite";
#: the order of the rest does not matter).
_LONGEST_FIRST = (
    "test_falsify.py",
    "test_tuning.py",
    "test_plan_optimisation.py",
    "test_certify.py",
    "test_notebooks.py",
    "test_controller_family.py",
    "test_field.py",
    "test_simulate.py",
    "test_flight.py",
    "test_vehicle.py",
    "test_payload.py",
)


#: Test files whose tests are spread over the workers one by one.
_UNGROUPED = (
    "test_notebooks.py",
    "test_controller_family.py",
    "test_payload.py",
    "test_vehicle.py",
)


_REPORT = os.environ.get("AGRIUAV_COMPILE_REPORT")
if _REPORT:
    import jax.monitoring

    _current = {"test": None}
    _times: dict = {}
    _EVENTS = {
        "/jax/core/compile/jaxpr_trace_duration": "trace_s",
        "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
        "/jax/core/compile/backend_compile_duration": "compile_s",
    }

    def _listen(event, secs, **kwargs):
        key = _EVENTS.get(event)
        if key is not None and _current["test"] is not None:
            row = _times.setdefault(_current["test"], {})
            row[key] = row.get(key, 0.0) + secs
            if key == "compile_s":
                row["programs"] = row.get("programs", 0) + 1
                fun = row.setdefault("functions", {}).setdefault(
                    kwargs.get("fun_name", "?"), [0, 0.0]
                )
                fun[0] += 1
                fun[1] += secs

    jax.monitoring.register_event_duration_secs_listener(_listen)

    @pytest.hookimpl(wrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        _current["test"] = item.nodeid
        t0 = time.perf_counter()
        try:
            return (yield)
        finally:
            row = _times.setdefault(item.nodeid, {})
            row["wall_s"] = time.perf_counter() - t0
            _current["test"] = None

    def pytest_sessionfinish(session):
        os.makedirs(_REPORT, exist_ok=True)
        name = os.environ.get("PYTEST_XDIST_WORKER", "main")
        with open(os.path.join(_REPORT, f"{name}.json"), "w") as f:
            json.dump(_times, f, indent=1)
