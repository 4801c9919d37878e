"""The JAX rollout agrees with an independent NumPy implementation (benchmarks/)."""

import dataclasses
import sys
from pathlib import Path

import numpy as np

import agriuav_jax as ag

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
from numpy_reference import NumpyClosedLoop  # noqa: E402


def test_numpy_reference_matches_jax_rollout(lmi_gains):
    gains, _ = lmi_gains
    profiles, _ = ag.sample_profiles("mixed", 6, 3, T=2.0)
    ref = NumpyClosedLoop(dataclasses.asdict(ag.UAVParams()), gains.K_pid, gains.K_ts)
    x_np, rmse_np = ref.rollout(np.asarray(profiles.times), np.asarray(profiles.masses), 2.0, 1e-3)
    for attitude in ("euler", "quaternion"):
        sol = ag.simulate_batch(
            ag.UAVParams(),
            gains,
            profiles,
            ag.Helix(),
            config=ag.SimConfig(T=2.0, save_every=100, attitude=attitude),
        )
        np.testing.assert_allclose(
            np.asarray(sol.final_state).T,
            x_np,
            atol=1e-8,
            err_msg=f"final states differ ({attitude})",
        )
        np.testing.assert_allclose(
            np.asarray(sol.metrics.rmse).T, rmse_np, rtol=1e-8, err_msg=f"RMSE differs ({attitude})"
        )
