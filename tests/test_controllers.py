"""Controllers (SPEC §6): memberships, PID references, PDC law."""

import types

import jax.numpy as jnp
import numpy as np
import pytest

from agriuav_jax import ControllerConfig, UAVParams
from agriuav_jax.flight.laws import (
    attitude_control,
    memberships,
    pid_gain_matrix,
    position_control,
    rule_vertices,
)

P = UAVParams()
CFG = ControllerConfig()


def test_memberships_sum_to_one_and_are_nonnegative():
    rng = np.random.default_rng(0)
    for premise in rng.uniform(-3.0, 3.0, size=(200, 3)):
        h = memberships(jnp.asarray(premise), CFG)
        assert h.shape == (8,)
        assert float(jnp.min(h)) >= 0.0
        assert float(jnp.sum(h)) == pytest.approx(1.0, abs=1e-12)


def test_memberships_follow_table_1():
    verts = rule_vertices(CFG)
    assert verts[0] == (-2.0, -2.0, -2.0) and verts[7] == (2.0, 2.0, 2.0)
    assert verts[1] == (-2.0, -2.0, 2.0)  # h2 = Min, Min, Max: psi_dot least significant
    assert verts[4] == (2.0, -2.0, -2.0)  # h5 = Max, Min, Min: phi_dot most significant
    for i, v in enumerate(verts):
        np.testing.assert_allclose(memberships(jnp.asarray(v), CFG), np.eye(8)[i], atol=1e-12)
    # eq. 27: w1 = (P - min)/(max - min) is the "Max" weight; centre gives equal weights
    np.testing.assert_allclose(memberships(jnp.zeros(3), CFG), np.full(8, 1 / 8))


def test_pid_gain_matrix_layout():
    k = np.asarray(pid_gain_matrix(4.0, 3.0, 2.0))
    assert k.shape == (3, 9)
    for j in range(3):
        assert k[j, 2 * j] == -4.0 and k[j, 2 * j + 1] == -3.0 and k[j, 6 + j] == -2.0
    assert np.count_nonzero(k) == 9


def test_position_loop_hover_and_tilt_signs():
    k = pid_gain_matrix(4.0, 3.0, 2.0)
    zero3 = jnp.zeros(3)
    ref = (jnp.array([0.0, 0.0, 1.0]), zero3, zero3)
    u1, ang = position_control(P, CFG, k, jnp.array([0.0, 0.0, 1.0]), zero3, ref, zero3)
    assert float(u1) == pytest.approx(P.m_hat * P.g, rel=1e-12)
    np.testing.assert_allclose(ang, 0.0, atol=1e-15)
    # behind the reference in x (e_x < 0): accelerate +x, i.e. pitch positive (SPEC §1)
    _, ang = position_control(P, CFG, k, jnp.array([-0.1, 0.0, 1.0]), zero3, ref, zero3)
    assert float(ang[1]) > 0.0 and abs(float(ang[0])) < 1e-15
    # e_y < 0: accelerate +y, which needs a negative roll
    _, ang = position_control(P, CFG, k, jnp.array([0.0, -0.1, 1.0]), zero3, ref, zero3)
    assert float(ang[0]) < 0.0
    # small-angle check against a = g * tilt: theta = a_x / g
    _, ang = position_control(P, CFG, k, jnp.array([-0.01, 0.0, 1.0]), zero3, ref, zero3)
    assert float(ang[1]) == pytest.approx(np.arctan(0.04 / P.g), rel=1e-9)


def test_tilt_reference_is_limited():
    k = pid_gain_matrix(4.0, 3.0, 2.0)
    zero3 = jnp.zeros(3)
    ref = (zero3, zero3, zero3)
    _, ang = position_control(P, CFG, k, jnp.array([-100.0, 100.0, 0.0]), zero3, ref, zero3)
    assert float(jnp.max(jnp.abs(ang))) <= CFG.tilt_max + 1e-12


def test_pdc_law_is_the_blend_of_rule_gains():
    rng = np.random.default_rng(3)
    k_ts = jnp.asarray(rng.normal(size=(8, 3, 9)))
    ang = jnp.array([0.1, -0.05, 0.2])
    rates = jnp.array([0.5, -1.0, 0.3])
    ang_ref = jnp.array([0.02, 0.01, 0.0])
    q = jnp.array([0.01, 0.02, -0.03])
    torque, err, oob = attitude_control(CFG, k_ts, ang, rates, ang_ref, q)
    from agriuav_jax.model.dynamics import euler_rate_matrix

    prem = euler_rate_matrix(ang) @ rates
    x_e = jnp.array([err[0], prem[0], err[1], prem[1], err[2], prem[2], *q])
    h = memberships(prem, CFG)
    expect = sum(float(h[i]) * (k_ts[i] @ x_e) for i in range(8))  # eq. 31
    np.testing.assert_allclose(torque, expect, rtol=1e-12)
    np.testing.assert_allclose(err, ang - ang_ref, atol=1e-15)
    assert not bool(oob)
    _, _, oob = attitude_control(CFG, k_ts, ang, jnp.array([2.5, 0.0, 0.0]), ang_ref, q)
    assert bool(oob)


def test_controller_config_validation():
    with pytest.raises(ValueError, match="premise_max"):
        ControllerConfig(premise_min=1.0, premise_max=-1.0)
    with pytest.raises(ValueError, match="tilt_max"):
        ControllerConfig(tilt_max=2.0)


def test_a_controller_is_registered_from_its_modules_hooks():
    """``Controller.from_hooks`` reads ``_init``, ``_position`` ... (and a public
    ``hover_setpoint``) from a module's globals, names a missing hook, and never picks up an
    unrelated public function that shares a field's name."""
    from agriuav_jax.flight import PAPER
    from agriuav_jax.flight.base import Controller

    hooks = {f"_{n}": getattr(PAPER, n) for n in ("init", "position", "attitude")}
    hooks |= {f"_{n}": getattr(PAPER, n) for n in ("mass_belief", "trim_guess", "check")}
    hooks |= {"_to_dict": PAPER.to_dict, "_from_dict": PAPER.from_dict}
    hooks |= {"hover_setpoint": PAPER.hover_setpoint, "position": print, "check": print}
    fields = dict(name="probe", params_type=object, seed=PAPER.seed, lead_shape=PAPER.lead_shape)
    c = Controller.from_hooks(hooks, **fields)
    assert c.position is PAPER.position and c.check is PAPER.check
    assert c.hover_setpoint is PAPER.hover_setpoint
    # the defaults: parameters unchanged, the setpoint's attitude field
    assert c.prepare("gains", None, 0.1) == "gains"
    assert c.attitude_reference(types.SimpleNamespace(attitude="euler")) == "euler"
    del hooks["_attitude"]
    with pytest.raises(TypeError, match="_attitude"):
        Controller.from_hooks(hooks, **fields)
