"""Test settings: float64 and loud broadcasting, as in diffrax's test suite.

Every test runs with ``jax_enable_x64`` (finite differences need it) and
``jax_numpy_rank_promotion="raise"`` so that an accidental broadcast fails.
"""

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")

import jax  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(scope="session")
def lmi_gains():
    """The default LMI gains (SPEC §6) and their certificates, solved once per session."""
    from agriuav_jax import synthesize

    return synthesize()
