"""STL requirements: exact robustness against rtamt on a recorded rollout, the smooth
robustness's convergence and gradient, and bad requirement strings."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import agriuav_jax as ag
from agriuav_jax.analysis import stl

# ours, rtamt's spelling of the same requirement (rtamt: seconds, abs(), explicit brackets)
PAIRS = [
    ("always[0.5,T] |e_z| <= 0.05", "always[0.5,4](abs(e_z) <= 0.05)"),
    ("always tilt <= 0.5 deg", "always(tilt <= 0.0087266462599716)"),
    ("eventually[1,3] e_z >= 0.01", "eventually[1,3](e_z >= 0.01)"),
    (
        "always[0,3] (|e_z| <= 0.1 and not q >= 0.01)",
        "always[0,3]((abs(e_z) <= 0.1) and not(q >= 0.01))",
    ),
    (
        "always[0,4] eventually[0,0.5] |e_z| <= 0.02",
        "always[0,4](eventually[0,0.5](abs(e_z) <= 0.02))",
    ),
    (
        "eventually[0,2] (e_xyz <= 0.01 or mass >= 1.5)",
        "eventually[0,2]((e_xyz <= 0.01) or (mass >= 1.5))",
    ),
]


@pytest.fixture(scope="module")
def recorded(lmi_gains):
    """A 4 s hover with a 0.4 kg payload added at 1 s, sampled every 10 ms."""
    seed, _ = lmi_gains
    prof = ag.MassProfile(
        jnp.asarray([0.0, 1.0, 1.001, 4.0]), jnp.asarray([1.121, 1.121, 1.521, 1.521])
    )
    sol = ag.simulate(
        ag.UAVParams(), seed, prof, ag.Hover(), config=ag.SimConfig(T=4.0, save_every=10)
    )
    return stl.signals(sol)


def test_exact_robustness_equals_rtamt_on_a_recorded_rollout(recorded):
    rtamt = pytest.importorskip("rtamt")
    sig = recorded
    assert abs(sig["h"] - 0.01) < 1e-12
    t = np.round(np.arange(sig["e_z"].shape[-1]) * sig["h"], 9)
    for ours, theirs in PAIRS:
        spec = rtamt.StlDiscreteTimeSpecification()
        names = ("e_z", "tilt", "q", "e_xyz", "mass")
        for n in names:
            spec.declare_var(n, "float")
        spec.set_sampling_period(10, "ms", 0.1)
        spec.spec = theirs
        spec.parse()
        ref = spec.evaluate({"time": t.tolist(), **{n: np.asarray(sig[n]).tolist() for n in names}})
        mine = float(stl.robustness(ours, sig))
        assert abs(mine - ref[0][1]) <= 1e-9 * max(1.0, abs(ref[0][1])), (ours, mine, ref[0][1])
    # the rollout does violate some and satisfy others: both signs are exercised
    signs = {np.sign(float(stl.robustness(o, sig))) for o, _ in PAIRS}
    assert signs == {-1.0, 1.0}


def test_smooth_robustness_converges_to_the_exact_one(recorded):
    for req, _ in PAIRS:
        exact = float(stl.robustness(req, recorded))
        gaps = [
            abs(float(stl.smooth_robustness(req, recorded, tau)) - exact)
            for tau in (1e-2, 1e-3, 1e-4)
        ]
        assert gaps[2] <= gaps[0] + 1e-12 and gaps[2] < 1e-3, (req, gaps)
    # one operator over n samples: within tau log n, and below the exact min (a soft min)
    req = "always[0.5,T] |e_z| <= 0.05"
    n = recorded["e_z"].shape[-1] - 50
    for tau in (1e-2, 1e-3):
        s, e = (
            float(stl.smooth_robustness(req, recorded, tau)),
            float(stl.robustness(req, recorded)),
        )
        assert e - tau * math.log(n) - 1e-12 <= s <= e + 1e-12


def test_smooth_robustness_gradient_matches_finite_differences():
    rng = np.random.default_rng(1)
    base = jnp.asarray(rng.normal(size=200) * 0.1)
    req = stl.parse("always[0.2,1.5] (|e_z| <= 0.3 or eventually[0,0.1] e_x >= 0.05)")

    def f(scale):
        return stl.smooth_robustness(req, {"h": 0.01, "e_z": scale * base, "e_x": base[::-1]}, 0.01)

    g = float(jax.grad(f)(1.0))
    h = 1e-6
    fd = (float(f(1.0 + h)) - float(f(1.0 - h))) / (2 * h)
    assert abs(g - fd) < 1e-6 * max(1.0, abs(fd)) and abs(fd) > 1e-3


@pytest.mark.parametrize(
    "text, message",
    [
        ("always |e_w| <= 1", "unknown signal 'e_w'"),
        ("always[3,1] e_z <= 1", r"interval \[3.0, 1.0\]"),
        ("always e_z <=", "expected more but found the end"),
        ("always e_z <= 1 e_x", "unexpected 'e_x' after a complete formula"),
        ("always e_z <= 1 deg", "deg on 'e_z', which is not an angle"),
        ("always[0,x] e_z <= 1", "a time must be a number of seconds or T"),
        ("always e_z == 1", "unexpected character"),
        ("", "empty"),
        ("always (e_z <= 1", "expected \\) but found the end"),
    ],
)
def test_bad_requirement_strings_name_the_problem(text, message):
    with pytest.raises(ValueError, match=message):
        stl.parse(text)


def test_units_on_bounds():
    r = stl.parse("always tilt <= 35 deg and always p <= 90 deg/s")
    preds = [a.arg for a in r.tree.args]
    assert (
        abs(preds[0].bound - math.radians(35)) < 1e-15 and abs(preds[1].bound - math.pi / 2) < 1e-15
    )
