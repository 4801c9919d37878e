"""Mass profiles (SPEC §4) and reference trajectories (SPEC §5)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agriuav_jax import SCENARIOS, Helix, Hover, Lawnmower, MassProfile, scenario, stack_profiles
from agriuav_jax.model.mass import evaluate


def test_piecewise_linear_with_jump_and_constant_ends():
    prof = MassProfile.from_breakpoints([1.0, 2.0, 2.0, 4.0], [1.0, 2.0, 3.0, 1.0])
    for t, m in [
        (0.0, 1.0),
        (1.0, 1.0),
        (1.5, 1.5),
        (1.999, 1.999),
        (2.0, 3.0),
        (3.0, 2.0),
        (4.0, 1.0),
        (9.0, 1.0),
    ]:
        assert float(prof(t)) == pytest.approx(m, abs=1e-9), t


@pytest.mark.parametrize(
    "times, masses, field",
    [
        ([0.0, 1.0], [1.0, -1.0], "masses"),
        ([0.0, 1.0], [1.0, 0.0], "masses"),
        ([0.0, 1.0], [1.0, float("nan")], "masses"),
        ([0.0, 1.0], [1.0, float("inf")], "masses"),
        ([0.0, 2.0, 1.0], [1.0, 1.0, 1.0], "non-decreasing"),
        ([0.0, float("nan")], [1.0, 1.0], "times"),
        ([0.0, 1.0], [1.0], "same non-empty shape"),
        ([0.0, 1.0], [1.0, 50.0], r"\[0.5, 5.0\] kg"),
    ],
)
def test_bad_profiles_are_refused(times, masses, field):
    with pytest.raises(ValueError, match=field):
        MassProfile.from_breakpoints(times, masses)


def test_paper_scenarios():
    assert set(SCENARIOS) == {"constant", "small-step", "large-step", "ramp"}
    expect = {
        "constant": [(0, 1.121), (30, 1.121)],
        "small-step": [(9.99, 1.121), (10.0, 1.5), (40, 1.5)],
        "large-step": [(9.99, 1.121), (10.0, 2.5), (40, 2.5)],
        "ramp": [(10, 1.121), (15, 2.0605), (20, 3.0), (25, 3.0), (35, 2.0605), (45, 1.121)],
    }
    for name, pts in expect.items():
        prof = scenario(name)
        for t, m in pts:
            assert float(prof(t)) == pytest.approx(m, abs=1e-9), (name, t)
    with pytest.raises(ValueError, match="scenario must be one of"):
        scenario("huge-step")


def test_stacked_profiles_evaluate_like_singles():
    profs = [scenario(n) for n in SCENARIOS]
    batch = stack_profiles(profs)
    ts = jnp.linspace(0.0, 50.0, 101)
    got = jax.vmap(lambda p: jax.vmap(lambda t: evaluate(p, t))(ts))(batch)
    for i, p in enumerate(profs):
        np.testing.assert_allclose(got[i], [float(p(t)) for t in ts], atol=1e-12)


@pytest.mark.parametrize("ref", [Helix(), Hover(), Lawnmower(), Lawnmower(ramp_time=0.5)])
def test_reference_derivatives_are_consistent(ref):
    # times inside sections (not at the row/turn joins, where the acceleration steps)
    for t in [0.3, 1.1, 3.7, 12.9, 17.3, 33.3]:
        t = jnp.asarray(t)
        p, v, a = ref(t)
        np.testing.assert_allclose(jax.jacfwd(lambda s: ref(s)[0])(t), v, atol=1e-9)
        np.testing.assert_allclose(jax.jacfwd(lambda s: ref(s)[1])(t), a, atol=1e-9)


def test_lawnmower_is_continuous_at_joins():
    ref = Lawnmower(row_length=10.0, spacing=2.0, speed=1.0, ramp_time=2.0)
    half_turn = np.pi * 1.0
    # arc length s(t) = t - 1 after the ramp: joins at s = 10, 10 + pi, 20 + pi, 20 + 2 pi
    for s_join in [10.0, 10.0 + half_turn, 20.0 + half_turn, 20.0 + 2 * half_turn]:
        t = s_join + 1.0
        p0, v0, _ = ref(t - 1e-7)
        p1, v1, _ = ref(t + 1e-7)
        np.testing.assert_allclose(p0, p1, atol=1e-6)
        np.testing.assert_allclose(v0, v1, atol=1e-5)
    # constant speed after the ramp, at the set altitude; the next cycle is 2 rows over
    p, v, _ = ref(30.0)
    assert float(jnp.linalg.norm(v)) == pytest.approx(1.0, abs=1e-12)
    assert float(p[2]) == 2.0
    p, _, _ = ref(20.0 + 2 * half_turn + 1.0 + 3.0)
    np.testing.assert_allclose(p[:2], [3.0, 4.0], atol=1e-9)


def test_lawnmower_rejects_bad_settings():
    with pytest.raises(ValueError, match="Lawnmower.spacing"):
        Lawnmower(spacing=0.0)
    with pytest.raises(ValueError, match="Lawnmower.speed"):
        Lawnmower(speed=float("nan"))


def test_helix_matches_spec():
    p, v, a = Helix()(0.0)
    np.testing.assert_allclose(p, [2.0, 0.0, 1.0])
    np.testing.assert_allclose(v, [0.0, 2 * 2 * np.pi / 20, 0.1])
    # centripetal acceleration R w^2 toward the axis
    np.testing.assert_allclose(a, [-2 * (2 * np.pi / 20) ** 2, 0.0, 0.0])


def test_a_long_profile_is_searched_and_agrees_with_the_dense_sum():
    """Above ``DENSE_MAX`` breakpoints (a draining tank's sortie) the mass is found by a
    binary search: the same values as the dense sum, jumps right-continuous, before and
    after the ends, batched, and the same gradient in the masses."""
    import jax
    import jax.numpy as jnp

    from agriuav_jax.model import mass as mass_mod

    rng = np.random.default_rng(3)
    k = 3 * mass_mod.DENSE_MAX
    times = np.sort(rng.uniform(0.0, 100.0, (k, 2)), axis=0)
    times[40:42] = times[40]  # a jump (a refill) in each profile
    times[-2:] = times[-2]  # and one at the very end
    masses = rng.uniform(1.0, 3.0, (k, 2))
    t_probe = np.concatenate(
        [[-1.0, 0.0, 101.0], times[:, 0], times[:, 1], rng.uniform(0, 100, 50)]
    )

    def dense(tm, ms, t):  # the dense sum, whatever K
        t0, t1 = tm[:-1], tm[1:]
        span = t1 - t0
        ramp = jnp.clip((t - t0) / jnp.where(span > 0, span, 1.0), 0.0, 1.0)
        ramp = jnp.where(span > 0, ramp, (t >= t0).astype(ramp.dtype))
        return ms[0] + jnp.sum((ms[1:] - ms[:-1]) * ramp, axis=0)

    tm, ms = jnp.asarray(times), jnp.asarray(masses)
    for t in t_probe:
        np.testing.assert_allclose(
            mass_mod.evaluate_kfirst(tm, ms, t), dense(tm, ms, t), rtol=1e-5, atol=1e-5
        )
    g_search = jax.grad(lambda m: mass_mod.evaluate_kfirst(tm, m, 37.3).sum())(ms)
    g_dense = jax.grad(lambda m: dense(tm, m, 37.3).sum())(ms)
    np.testing.assert_allclose(g_search, g_dense, atol=1e-6)
    jitted = jax.jit(mass_mod.evaluate_kfirst)
    np.testing.assert_allclose(jitted(tm, ms, 12.5), mass_mod.evaluate_kfirst(tm, ms, 12.5))
