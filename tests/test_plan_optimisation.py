"""The plan optimised through the differentiable sortie (issue 50 §1, §2): the loss's
gradient in the plan's parameters against central finite differences, and Adam steps that
lower it within the bounds."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from agriuav_jax.field.conditions import conditions_from_dict
from agriuav_jax.flight import get_controller
from agriuav_jax.gains.synthesis import synthesize
from agriuav_jax.mission import rectangle_field
from agriuav_jax.mission.spraying import FieldMission
from agriuav_jax.model.vehicle import load_vehicle
from agriuav_jax.tuning.plan_task import Forecast, PlanBounds, PlanProblem, optimise


@pytest.fixture(scope="module")
def problem():
    """A 30 × 20 m field, four rows 6 m apart, on the heavy sprayer in a 3 m/s wind blowing
    east (across the rows' north-south track), at 2 ms."""
    v = load_vehicle("heavy-sprayer")
    gains = get_controller("paper-adaptive").seed(synthesize(v.params)[0], v.params)
    mission = FieldMission(polygon=rectangle_field(30.0, 20.0), headland=2.0, spacing=6.0)
    wind = conditions_from_dict({"wind": {"mean": [3.0, 0.0, 0.0]}})
    bounds = PlanBounds(offset=2.0, spacing=(-1.0, 1.0), height=(-0.5, 0.5))
    return PlanProblem(v, gains, mission, wind, Forecast(speed=3.0, towards=90.0), bounds=bounds,
                       dt=2e-3)  # fmt: skip


def test_the_loss_gradient_in_the_plan_matches_finite_differences(problem):
    draws = problem.draws(0, 1)
    _, grad = problem.value_and_grad(problem.start, draws)
    h = 0.1  # [m]: float32 rollouts, a loss of order 1

    def fd(replace):
        return (problem.value(replace(h), draws) - problem.value(replace(-h), draws)) / (2 * h)

    p = problem.start
    cases = [
        (grad.offsets[1], lambda x: p._replace(offsets=p.offsets.at[1].set(x))),
        (grad.spacing, lambda x: p._replace(spacing=jnp.float32(x))),
        (grad.height, lambda x: p._replace(height=jnp.float32(x))),
    ]
    for analytic, replace in cases:
        assert float(analytic) == pytest.approx(fd(replace), rel=0.03, abs=1e-3)
    assert np.all(np.asarray(grad.offsets) != 0.0)  # every row's offset moves the deposit


def test_adam_on_common_draws_lowers_the_loss_within_the_bounds(problem):
    draws = problem.draws(1, 1)
    best, history = optimise(problem, draws, steps=2, learning_rate=0.3)
    assert [h["step"] for h in history] == [0, 1, 2]
    assert min(h["loss"] for h in history[1:]) < history[0]["loss"]
    assert problem.value(best, draws) == pytest.approx(min(h["loss"] for h in history),
                                                             rel=1e-5)  # fmt: skip
    b = problem.bounds
    assert np.abs(np.asarray(best.offsets)).max() <= b.offset
    assert b.spacing[0] <= float(best.spacing) <= b.spacing[1]
    assert b.height[0] <= float(best.height) <= b.height[1]
