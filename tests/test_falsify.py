"""The falsifier: bounds always hold, a written worst case reproduces with `agriuav
simulate --mass-file`, the profile map's gradient is right, an STL requirement's
robustness reproduces, bad input exits 2 naming the problem."""

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import agriuav_jax as ag
from agriuav_jax.analysis import stl
from agriuav_jax.analysis.falsifier import breakpoints, falsify, family_box, make_search
from agriuav_jax.cli import main
from agriuav_jax.ensemble.montecarlo import FamilyConfig
from agriuav_jax.model.mass import MassProfile
from agriuav_jax.sim.rollout import batch_rollout

AIRFRAME_MIN = 1.0089  # [kg], 0.9 m̂: the searched airframe may be lighter than m̂


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("falsify") / "out"
    argv = ["falsify", "--family", "drop", "--objective", "z_rmse", "--budget", "40"]
    argv += ["--starts", "3", "--T", "3", "--seed", "1", "--airframe-min", str(AIRFRAME_MIN)]
    assert main(argv + ["--out", str(out)]) == 0
    return out, json.loads((out / "report.json").read_text())


def test_bounds_hold_and_the_report_is_complete(run):
    out, r = run
    for key in ("objective", "value", "values", "robustness", "rollouts_used", "wall_s"):
        assert key in r
    assert r["values"] == sorted(r["values"], reverse=True) and r["value"] == r["values"][0]
    assert r["rollouts_used"] <= r["budget"]
    for p in r["params"]:
        for name, v in p.items():
            lo, hi = r["bounds"][name]
            assert lo <= v <= hi, (name, v, lo, hi)
    fc = FamilyConfig()
    assert r["bounds"]["airframe_mass"] == [AIRFRAME_MIN, fc.m_hat]
    for i, p in enumerate(r["params"]):
        prof = json.loads((out / "worst" / f"{i:02d}.json").read_text())
        m = np.asarray(prof["masses"])
        assert np.all(m >= AIRFRAME_MIN - 1e-6) and np.all(m <= fc.m_max + 1e-6)
        # the payload drops onto the airframe: its mass is the profile's last
        assert abs(m[-1] - p["airframe_mass"]) < 1e-9
        assert abs(m[0] - m[-1] - p["drop_payload"]) < 1e-9
        assert np.all(np.diff(prof["times"]) >= 0)
    assert (out / "worst_cases.png").stat().st_size > 0


def test_the_worst_profile_reproduces_with_simulate(run, tmp_path):
    out, r = run
    sim = tmp_path / "sim"
    argv = ["simulate", "--mass-file", str(out / "worst" / "00.json"), "--T", "3"]
    assert main(argv + ["--out", str(sim)]) == 0
    z = json.loads((sim / "metrics.json").read_text())["rmse"]["z"]
    assert abs(z - r["value"]) <= 1e-3 * abs(z), (z, r["value"])


def test_profile_map_gradient_matches_finite_differences(lmi_gains):
    """d z-RMSE / d (drop time, payload) through the breakpoints and the simulator."""
    seed, _ = lmi_gains
    box = family_box("drop", 2.0)
    cfg = ag.SimConfig(T=2.0, save_every=10)
    x0 = ag.initial_state(ag.Hover(), jnp.float64)

    def f(u):
        times, masses = breakpoints(box, u[None], jnp.asarray([True]))
        sol = batch_rollout(ag.UAVParams(), seed, MassProfile(times, masses), ag.Hover(), x0, cfg)
        return sol.metrics.rmse[0, 2]

    u = jnp.asarray([0.7003, 0.9])  # off the 1 ms grid: no sample on a kink of the ramp
    grad = jax.jacfwd(f)(u)
    for j, h in ((0, 1e-6), (1, 1e-6)):
        e = jnp.zeros(2).at[j].set(h)
        fd = (f(u + e) - f(u - e)) / (2 * h)
        assert abs(float(grad[j]) - float(fd)) < 1e-4 * abs(float(fd)) and abs(float(fd)) > 1e-4


def test_requirement_robustness_reproduces(lmi_gains):
    seed, _ = lmi_gains
    req = "always[0.5,T] |e_z| <= 0.05"
    cfg = ag.SimConfig(T=2.0, save_every=10)
    r = falsify(seed, "step", objective=None, requirement=req, budget=12, starts=2, config=cfg)
    assert r["robustness"][0] == min(r["robustness"])
    prof = MassProfile.from_breakpoints(np.asarray(r["times"][0]), np.asarray(r["masses"][0]))
    sol = ag.simulate(ag.UAVParams(), seed, prof, ag.Helix(), config=cfg)
    again = float(stl.robustness(req, stl.signals(sol)))
    assert abs(again - r["robustness"][0]) <= 1e-6 + 1e-3 * abs(again)


def test_a_gradient_priced_beyond_the_budget_is_not_spent(lmi_gains, monkeypatch):
    """Where one value-and-gradient of all starts costs more than the budget (a loaded
    machine measured its price at 14 values on 3 starts and a budget of 40), the search
    returns the starts' values and charges them alone: never more than the budget."""
    from agriuav_jax.analysis.falsifier import Search

    seed, _ = lmi_gains
    measure = Search.measure
    monkeypatch.setattr(Search, "measure", lambda self, g, s: (7.0, measure(self, g, s, 1)[1]))
    req = "always[0.5,T] |e_z| <= 0.05"
    cfg = ag.SimConfig(T=2.0, save_every=10)
    r = falsify(seed, "step", objective=None, requirement=req, budget=12, starts=2, config=cfg)
    assert r["rollouts_used"] == 2 and len(r["trace"]) == 1 and r["grad_cost"] == 7.0
    # the values are the starts' own: the seed's draws, evaluated once
    search = make_search("step", 2, objective=None, requirement=req, config=cfg)
    s0 = np.random.default_rng(0).uniform(size=(2, len(search.box.names)))
    _, exact = search.value(seed, jnp.asarray(s0))
    assert sorted(r["values"], reverse=True) == sorted(np.asarray(exact).tolist(), reverse=True)


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--requirement", "always |e_q| <= 1"], "unknown signal 'e_q'"),
        (["--requirement", "always[2,1] e_z <= 1"], "interval"),
        (
            ["--objective", "z_rmse", "--starts", "8", "--budget", "4"],
            "--budget must be >= --starts",
        ),
        (["--objective", "z_rmse", "--wind-max", "3"], "--wind-max needs conditions with wind"),
        (
            ["--objective", "z_rmse", "--conditions", "field", "--wind-max", "40"],
            "--wind-max must lie in [0, 30] m/s",
        ),
        (
            ["--objective", "z_rmse", "--airframe-min", "2"],
            "--airframe-min must lie in (0, 1.121] kg",
        ),
    ],
)
def test_bad_arguments_exit_2_naming_the_problem(tmp_path, capsys, extra, message):
    argv = ["falsify", "--family", "step", "--budget", "10", "--T", "2"]
    argv += extra + ["--out", str(tmp_path / "o")]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_min_max_tuning_step_adds_the_adversarys_worst_profiles(lmi_gains):
    """With an adversary the step's loss is (1 − w) loss(minibatch) + w loss(worst
    profiles), the worst profiles lie in the family's box, their reported z-RMSE is the
    simulator's, and each start's value never falls (the ascent keeps its best)."""
    from agriuav_jax import tuning as tn
    from agriuav_jax.tuning.adversary import Adversary, AdversaryConfig

    gains, _ = lmi_gains
    sim = ag.SimConfig(T=2.0, save_every=100)
    param = tn.GainParametrization()
    tc = tn.TrainConfig(batch=2, steps=1, heldout_n=2, eval_every=1)
    cfg = AdversaryConfig(
        family="drop", starts=2, ascent_steps=2, weight=0.25, seed=3, airframe_min=AIRFRAME_MIN
    )
    ref = ag.Helix()

    # the same adversary, alone: its first worst profiles at the seed gains (the adversaries
    # below share its compiled search)
    first = Adversary(cfg, ref)
    before = first.worst(gains, sim)[3]

    def fresh_adversary():
        adv = Adversary(cfg, ref)
        adv._searches = first._searches
        return adv

    adv = fresh_adversary()
    times, masses, wind, values, cost = adv.worst(gains, sim)
    assert wind is None  # ideal: no wind in the box
    assert cost >= (1 + cfg.ascent_steps) * cfg.starts
    np.testing.assert_allclose(values, before)  # deterministic
    box = family_box("drop", sim.T)
    assert np.all(masses >= AIRFRAME_MIN - 1e-6)
    assert np.all(masses <= FamilyConfig().m_hat + box.hi[1] + 1e-6)
    assert np.all((times[:, 1] >= box.lo[0] - 1e-6) & (times[:, 1] <= box.hi[0] + 1e-6))
    sol = batch_rollout(
        ag.UAVParams(),
        gains,
        MassProfile(jnp.asarray(times), jnp.asarray(masses)),
        ref,
        ag.initial_state(ref, jnp.result_type(float)),
        sim,
    )
    np.testing.assert_allclose(np.asarray(sol.metrics.rmse)[:, 2], values, rtol=1e-4)
    fresh = first._search(sim)
    s0 = np.random.default_rng(cfg.seed).uniform(size=(cfg.starts, 3))  # time, payload, airframe
    v0 = np.sort(np.asarray(fresh.value(gains, jnp.asarray(s0, fresh.dtype))[1]))[::-1]
    assert values[0] >= v0[0] - 1e-6

    _, vg = tn.make_forward_objective(gains, param, tn.LossConfig(), sim, ref)
    theta = param.init()
    b_times, b_masses = tn._profiles(tc.family, tc.batch, tc.seed + 1, sim.T, theta.dtype)
    keys = tn.minibatch_keys(tc.seed + 1, tc.batch)
    (l_batch, _), _ = vg(theta, b_times, b_masses, keys)
    (l_adv, _), _ = vg(
        theta,
        jnp.asarray(times, theta.dtype),
        jnp.asarray(masses, theta.dtype),
        tn.minibatch_keys(tc.seed + 1, cfg.starts),
    )
    _, hist = tn.train(gains, param, tn.LossConfig(), sim, tc, ref, adversary=fresh_adversary())
    row = hist.rows[1]
    expected = 0.75 * float(l_batch) + 0.25 * float(l_adv)
    assert abs(row["train_loss"] - expected) < 1e-5 * expected
    assert row["adversary_worst"] == pytest.approx(values[0], rel=1e-6)


@pytest.mark.parametrize(
    "raw, message",
    [
        ({"adversary": {"weight": 1.0}}, r"adversary.weight must lie in \(0, 1\)"),
        ({"adversary": {"family": "mixed"}}, "adversary.family must be one of"),
        ({"adversary": {"starts": -1}}, "adversary.starts must be >= 0"),
        ({"adversary": {"ascent_steps": 0}}, "adversary.ascent_steps must be >= 1"),
        ({"adversary": {"airframe_min": 1.5}}, r"adversary.airframe_min must be 0 \(off\)"),
    ],
)
def test_bad_adversary_recipes_are_refused(raw, message):
    from agriuav_jax.tuning.recipe import validate_recipe

    with pytest.raises(ValueError, match=message):
        validate_recipe(raw)


def test_under_field_the_mean_wind_is_searched_and_each_worst_case_reproduces(tmp_path):
    """Under field the box takes the mean wind's speed and heading; both stay in their
    bounds, every worst case comes with its conditions, and simulating the first with them
    reproduces its value."""
    out = tmp_path / "out"
    argv = ["falsify", "--family", "drop", "--objective", "z_rmse", "--conditions", "field"]
    argv += ["--budget", "12", "--starts", "2", "--T", "1", "--wind-max", "5"]
    assert main(argv + ["--out", str(out)]) == 0
    r = json.loads((out / "report.json").read_text())
    assert r["wind_searched"] and r["bounds"]["wind_speed"] == [0.0, 5.0]
    for i, p in enumerate(r["params"]):
        assert 0.0 <= p["wind_speed"] <= 5.0 and 0.0 <= p["wind_heading"] <= 2 * np.pi
        wind = json.loads((out / "worst" / f"{i:02d}.conditions.json").read_text())["wind"]
        h = np.hypot(wind["mean"][0], wind["mean"][1])
        assert abs(h - p["wind_speed"]) < 1e-4 * max(1.0, h)
    sim = tmp_path / "sim"
    argv = ["simulate", "--mass-file", str(out / "worst" / "00.json"), "--T", "1"]
    argv += ["--conditions", str(out / "worst" / "00.conditions.json")]
    assert main(argv + ["--out", str(sim)]) == 0
    z = json.loads((sim / "metrics.json").read_text())["rmse"]["z"]
    assert abs(z - r["value"]) <= 1e-3 * abs(z), (z, r["value"])


def test_an_adversary_with_a_derivative_free_method_exits_2_writing_nothing(tmp_path, capsys):
    out = tmp_path / "tune"
    recipe = Path(__file__).parents[1] / "tuning" / "adversarial.toml"
    argv = ["tune", "--config", str(recipe), "--method", "cmaes", "--out", str(out)]
    assert main(argv) == 2
    assert "needs --method adam" in capsys.readouterr().err
    assert not out.exists()


def test_min_max_tuning_under_field_trains_each_worst_case_under_its_own_wind(lmi_gains):
    """Per-profile mean winds (the adversary's worst cases under field): the rollout of a
    batch in its winds equals one rollout per profile under conditions carrying that wind
    (vmap against a loop), and the tuning objective with ``wind`` is their mean."""
    from agriuav_jax import tuning as tn
    from agriuav_jax.field.conditions import PRESETS, conditions_from_dict, with_mean_wind
    from agriuav_jax.sim.rollout import _simulate_batch, batch_rollout_in_winds, initial_state
    from agriuav_jax.tuning.objective import LossConfig, make_objective, minibatch_keys

    gains, _ = lmi_gains
    field = conditions_from_dict(PRESETS["field"])
    sim = ag.SimConfig(T=0.5, save_every=50)
    ref = ag.Helix()
    x0 = initial_state(ref, jnp.float64)
    times = jnp.asarray([[0.0, 0.2, 0.22, 0.5], [0.0, 0.1, 0.12, 0.5]])
    masses = jnp.asarray([[1.121, 1.121, 2.5, 2.5], [1.121, 1.121, 1.9, 1.9]])
    wind = jnp.asarray([[5.0, 0.3], [1.0, 4.0]])
    keys = minibatch_keys(7, 2)
    batch = jax.jit(batch_rollout_in_winds, static_argnames=("config",))(
        ag.UAVParams(), gains, MassProfile(times, masses), ref, x0, sim, field, keys, wind
    )
    loop = [
        _simulate_batch(
            ag.UAVParams(),
            gains,
            MassProfile(times[i : i + 1], masses[i : i + 1]),
            ref,
            x0,
            sim,
            with_mean_wind(field, wind[i, 0], wind[i, 1]),
            keys[i : i + 1],
        ).metrics.rmse[0]
        for i in range(2)
    ]
    np.testing.assert_allclose(batch.metrics.rmse, np.stack(loop), rtol=1e-9, atol=1e-12)
    assert not np.allclose(loop[0], loop[1])  # the winds differ, so do the rollouts
    value, _ = make_objective(
        gains, tn.GainParametrization(), LossConfig(), sim, ref, conditions=field
    )
    theta = jnp.zeros(tn.GainParametrization().size)
    _, (div, zbar) = value(theta, times, masses, keys, wind)
    assert int(div) == 0
    np.testing.assert_allclose(zbar, np.mean(np.stack(loop)[:, 2]), rtol=1e-9)
