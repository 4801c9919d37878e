"""Stage ``record``: what a rollout keeps of each step (SPEC §7): the metrics' running sums
(:mod:`agriuav_jax.sim.metrics`), the divergence test, and the freeze of a diverged rollout so
that nothing downstream turns into NaN.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from ...flight import Controller
from ...flight.laws import ControllerConfig, _wrap_angle
from ...model.params import UAVParams
from ..metrics import Accumulator, MetricsConfig, accumulate
from .sense import Truth

__all__ = ["Recorder", "make_recorder", "premise_excess"]


def premise_excess(ccfg: ControllerConfig, ang_rate: Array) -> Array:
    """How far each premise (3, *batch) [rad/s] is outside the fuzzy box (0 inside)."""
    return jnp.maximum(ang_rate - ccfg.premise_max, 0.0) + jnp.maximum(
        ccfg.premise_min - ang_rate, 0.0
    )


class Recorder(NamedTuple):
    """``accumulate(acc, t, truth, setpoint, speeds, saturated) -> acc``: the step's terms
    added to the :class:`~agriuav_jax.sim.metrics.Accumulator` (the true attitude against the
    one the setpoint asks for, the rotor effort of the commands (4, *batch) [rad/s], the
    premises' excursions); ``judge(acc, t, tilt_cos, old, new) -> (acc, kept)``: the
    divergence test on the new internal state ``new[0]`` at ``t + dt`` (non-finite, too far
    from the reference, or tilted too far at the step's start, ``tilt_cos`` (*batch)), and
    ``new`` (a tuple of states, ``None`` for absent parts) kept where the rollout has not
    diverged, ``old`` where it has."""

    accumulate: Callable
    judge: Callable


def make_recorder(
    fsw: Controller,
    params: UAVParams,
    ccfg: ControllerConfig,
    mcfg: MetricsConfig,
    ref_at: Callable,
    dt: float,
) -> Recorder:
    """The recorder of a rollout of controller ``fsw`` on ``params`` with the metrics'
    settings ``mcfg``; ``ref_at(t)`` the reference (p, v, a) at ``t`` [s], step ``dt``."""
    inv_hover2 = 4.0 * params.b / (params.m_hat * params.g)  # 1 / w_hover²

    def add(acc: Accumulator, t, truth: Truth, sp, speeds, saturated) -> Accumulator:
        ang, ang_rate = truth.ang, truth.ang_rate
        ang_ref = fsw.attitude_reference(sp)
        ang_err = (ang - ang_ref).at[2].set(_wrap_angle(ang[2] - ang_ref[2]))
        out_of_box = jnp.any((ang_rate < ccfg.premise_min) | (ang_rate > ccfg.premise_max), axis=0)
        err = truth.pos - truth.ref[0]
        w2_rel = speeds * speeds * inv_hover2 - 1.0
        excess = premise_excess(ccfg, ang_rate)
        return accumulate(
            acc,
            mcfg,
            t,
            err,
            ang,
            ang_err,
            saturated,
            out_of_box,
            effort=jnp.sum(w2_rel * w2_rel, axis=0),
            premise_excess=jnp.sum(excess * excess, axis=0),
        )

    def judge(acc: Accumulator, t, tilt_cos, old: tuple, new: tuple):
        # SPEC §7, judged on the new state's position and finiteness and on the tilt at the
        # step's start (its cosine is at hand): one step late at worst.
        state = new[0]
        err_new = state[0:3] - ref_at(t + dt)[0]
        bad = (
            ~jnp.all(jnp.isfinite(state), axis=0)
            | (jnp.max(jnp.abs(err_new), axis=0) > mcfg.max_position_error)
            | (tilt_cos < math.cos(mcfg.max_tilt))
        )
        newly = bad & ~acc.diverged
        acc = acc._replace(
            diverged=acc.diverged | bad,
            diverge_time=jnp.where(newly, t + dt, acc.diverge_time),
        )
        kept = jax.tree.map(lambda o, n: jnp.where(acc.diverged[None], o, n), old, new)
        return acc, kept

    return Recorder(add, judge)
