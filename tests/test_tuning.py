"""Tuning (issue 4): loss gradients, a short run, resume, the guard, recipes, checked-in gains."""

import errno
import importlib
import json
import os
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

import agriuav_jax as ag
from agriuav_jax import tuning as tn
from agriuav_jax.gains.files import load_gains
from agriuav_jax.tuning.recipe import load_recipe, validate_recipe

ROOT = Path(__file__).parents[1]


def small(tc_kw=None, sim_T=1.0):
    param = tn.GainParametrization()
    lc = tn.LossConfig()
    sim = ag.SimConfig(T=sim_T, save_every=100)
    kw = {"batch": 4, "steps": 6, "heldout_n": 8, "eval_every": 2, "checkpoint_every": 2}
    tc = tn.TrainConfig(**{**kw, **(tc_kw or {})})
    return param, lc, sim, tc


def test_loss_gradient_matches_finite_differences(lmi_gains):
    gains, _ = lmi_gains
    param = tn.GainParametrization(tune_ts_scale=True)
    for lc in (
        tn.LossConfig(),
        tn.LossConfig(effort_weight=0.01, premise_weight=1.0, cvar_alpha=0.5),
    ):
        value, vg = tn.make_objective(
            gains, param, lc, ag.SimConfig(T=0.5, save_every=50), ag.Helix()
        )
        times, masses = tn._profiles("mixed", 4, 2, 0.5, jnp.float64)
        theta = jnp.linspace(-0.2, 0.3, param.size)
        (loss, _), grad = vg(theta, times, masses)
        h = 1e-5
        for i in (0, 4, 8, 9):
            e = jnp.zeros(param.size).at[i].set(h)
            fd = (value(theta + e, times, masses)[0] - value(theta - e, times, masses)[0]) / (2 * h)
            assert float(grad[i]) == pytest.approx(float(fd), rel=1e-4, abs=1e-9), i
    # forward mode gives the same gradient
    _, fg = tn.make_forward_objective(
        gains, param, lc, ag.SimConfig(T=0.5, save_every=50), ag.Helix()
    )
    np.testing.assert_allclose(fg(theta, times, masses)[1], grad, rtol=1e-8)


def test_auto_grad_mode_takes_the_cheaper_by_the_measured_costs():
    cost = tn.GRAD_COST
    for n in (1, 9, 10, 27, 28):
        forward = 1.0 + cost["forward_per_param"] * n
        expect = "forward" if forward < cost["reverse"] else "reverse"
        assert tn.resolve_grad_mode("auto", n) == expect
        assert tn.gradient_cost("auto", n) == pytest.approx(min(forward, cost["reverse"]))
    assert tn.resolve_grad_mode("reverse", 1) == "reverse"
    assert tn.gradient_cost("forward", 9) == pytest.approx(1.0 + 9 * cost["forward_per_param"])
    with pytest.raises(ValueError, match="grad_mode must be"):
        tn.resolve_grad_mode("backward", 9)
    with pytest.raises(ValueError, match="run.grad_mode must be one of"):
        validate_recipe({"run": {"grad_mode": "backward"}})


def test_parametrization_preserves_signs_and_bounds(lmi_gains):
    gains, _ = lmi_gains
    param = tn.GainParametrization(log_bound=1.0)
    g = param.gains(gains, jnp.full(9, 5.0))  # clipped to +1
    seed = np.asarray(gains.K_pid)
    tuned = np.asarray(g.K_pid)
    for j in range(3):
        for c in (2 * j, 2 * j + 1, 6 + j):
            assert tuned[j, c] == pytest.approx(seed[j, c] * np.e)
            assert np.sign(tuned[j, c]) == np.sign(seed[j, c])
    assert np.count_nonzero(tuned) == 9
    np.testing.assert_allclose(param.gains(gains, param.init()).K_ts, gains.K_ts)

    # full: the seed at θ = 0; seed entries scale, zero entries become signed couplings
    full = tn.GainParametrization(mode="full", log_bound=1.0)
    np.testing.assert_allclose(full.gains(gains, full.init()).K_pid, seed, atol=1e-12)
    theta = np.zeros((3, 9))
    theta[0, 0], theta[0, 4], theta[1, 2] = 0.5, -0.25, 3.0  # k_p of x; e_z -> x; k_p of y
    k = np.asarray(full.gains(gains, jnp.asarray(theta.ravel())).K_pid)
    assert k[0, 0] == pytest.approx(seed[0, 0] * np.exp(0.5))
    assert k[0, 4] == pytest.approx(-0.25 * abs(seed[2, 4]))  # coupling, in units of k_p of z
    assert k[1, 2] == pytest.approx(seed[1, 2] * np.e)  # clipped to +1
    assert np.sum(np.abs(k) > 1e-9) == 10  # the seed's zeros are ~1e-17 from the LMI


def test_short_tuning_lowers_heldout_loss(lmi_gains):
    gains, _ = lmi_gains
    param, lc, sim, tc = small({"steps": 8}, sim_T=2.0)
    best, hist = tn.train(
        gains, param, lc, sim, tc, ag.Helix(), optimizer=tn.default_optimizer(0.2)
    )
    held = [r["heldout_loss"] for r in hist.rows if np.isfinite(r["heldout_loss"])]
    assert held[-1] < 0.9 * held[0]
    assert not np.allclose(best, 0.0)


def test_resume_equals_uninterrupted(tmp_path, lmi_gains, monkeypatch, disk_full_at):
    """Resume after a stop, and after a full disk (issue 31 §4): ``ENOSPC`` while the
    second checkpoint is written raises, leaves no partial file and keeps the first
    checkpoint, from which ``resume`` gives the uninterrupted run."""
    gains, _ = lmi_gains
    param, lc, sim, tc = small()
    full_theta, full = tn.train(gains, param, lc, sim, tc, ag.Helix(), recipe_id="r")
    ck = tmp_path / "checkpoint.npz"
    train_module = importlib.import_module("agriuav_jax.tuning.train")
    real = train_module.write_npz
    disk_full_at(train_module, 2)
    with pytest.raises(OSError, match=os.strerror(errno.ENOSPC)):
        tn.train(gains, param, lc, sim, tc, ag.Helix(), checkpoint=ck, recipe_id="r")
    monkeypatch.setattr(train_module, "write_npz", real)
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.npz"], "a partial file was left"
    with np.load(ck) as z:  # the first checkpoint, complete
        assert json.loads(bytes(z["meta"]).decode())["step"] == tc.checkpoint_every
    theta, _ = tn.train(
        gains, param, lc, sim, tc, ag.Helix(), checkpoint=ck, resume=True, recipe_id="r"
    )
    np.testing.assert_allclose(theta, full_theta, rtol=1e-12, atol=1e-14)
    tn.train(gains, param, lc, sim, tc, ag.Helix(), checkpoint=ck, recipe_id="r", stop_after=3)
    theta, resumed = tn.train(
        gains, param, lc, sim, tc, ag.Helix(), checkpoint=ck, resume=True, recipe_id="r"
    )
    np.testing.assert_allclose(theta, full_theta, rtol=1e-12, atol=1e-14)
    assert [r["step"] for r in resumed.rows] == [r["step"] for r in full.rows]
    np.testing.assert_allclose(
        [r["train_loss"] for r in resumed.rows[1:]],
        [r["train_loss"] for r in full.rows[1:]],
        rtol=1e-12,
    )
    with pytest.raises(ValueError, match="another recipe"):
        tn.train(
            gains, param, lc, sim, tc, ag.Helix(), checkpoint=ck, resume=True, recipe_id="other"
        )
    with pytest.raises(ValueError, match="no checkpoint"):
        tn.train(
            gains,
            param,
            lc,
            sim,
            tc,
            ag.Helix(),
            checkpoint=tmp_path / "none.npz",
            resume=True,
            recipe_id="r",
        )


def test_a_tune_stopped_by_the_file_system_says_which_checkpoint_is_kept(
    tmp_path, monkeypatch, capsys
):
    """The CLI's answer to ``ENOSPC`` in ``tune`` (issue 31 §4): exit 2, the system's
    message and the file, and the last complete checkpoint that ``--resume`` continues."""
    from agriuav_jax import cli

    out = tmp_path / "t"

    def disk_full_after_a_checkpoint(args):
        out.mkdir()
        (out / "checkpoint.npz").write_bytes(b"PK")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(out / "checkpoint.npz"))

    monkeypatch.setitem(cli.COMMANDS, "tune", disk_full_after_a_checkpoint)
    recipe = str(ROOT / "tuning" / "paper_robust.toml")
    assert cli.main(["tune", "--config", recipe, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert os.strerror(errno.ENOSPC) in err, err
    assert f"the last complete checkpoint is {out}/checkpoint.npz (--resume continues)" in err


def test_guard_rejects_a_step_into_instability(lmi_gains):
    """An optimiser that jumps to huge gains: the rollouts diverge, the step is rejected and
    theta returns to the last accepted value; the result never holds the unstable gains."""
    gains, _ = lmi_gains
    param = tn.GainParametrization(log_bound=12.0)  # allow absurd gains
    _, lc, sim, tc = small({"steps": 3}, sim_T=3.0)
    import optax

    jump = optax.GradientTransformation(
        lambda p: optax.EmptyState(), lambda g, s, p=None: (jnp.full_like(g, 10.0), s)
    )
    best, hist = tn.train(gains, param, lc, sim, tc, ag.Helix(), optimizer=jump)
    accepted = [r["accepted"] for r in hist.rows[1:]]
    assert accepted[0] and not accepted[1]  # the seed is fine; the jump diverges
    assert hist.rows[2]["diverged"] > 0
    np.testing.assert_allclose(best, 0.0)  # the best held-out theta is still the seed
    assert all(np.isfinite(r["train_loss"]) for r in hist.rows[1:])


@pytest.mark.parametrize(
    "raw, message",
    [
        ({"train": {"bach": 3}}, "unknown key train.bach"),
        ({"trian": {}}, r"unknown section \[trian\]"),
        ({"train": {"batch": "32"}}, "train.batch must be an integer"),
        ({"train": {"batch": 0}}, "train.batch must be > 0"),
        ({"sim": {"T": -1.0}}, "sim.T must be > 0"),
        ({"params": {"mode": "all"}}, "params.mode must be one of"),
        ({"loss": {"cvar_alpha": 1.0}}, "loss.cvar_alpha must be < 1"),
        ({"loss": {"effort_weight": -1.0}}, "loss.effort_weight must be >= 0"),
        ({"train": {"curriculum": [[0]]}}, "train.curriculum"),
        ({"optimizer": {"learning_rate": float("nan")}}, "optimizer.learning_rate must be finite"),
    ],
)
def test_bad_recipes_are_refused(raw, message):
    with pytest.raises(ValueError, match=message):
        validate_recipe(raw)


def test_default_recipe_is_valid():
    r = load_recipe(ROOT / "tuning" / "paper_robust.toml")
    assert r["params"]["mode"] == "pid9" and r["evaluate"]["n"] >= 1024


def test_a_recipe_with_a_base_is_the_base_with_its_keys_over_it(tmp_path):
    """``base = "other.toml"``: the base's tables with this file's keys laid over them, key
    by key, through a chain of bases; the merged recipe is what is validated. A missing
    base, a base that is not a string and a cycle are refused, naming the file."""
    (tmp_path / "a.toml").write_text('conditions = "field"\n[train]\nbatch = 8\nsteps = 3\n')
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "b.toml").write_text('base = "../a.toml"\n[train]\nsteps = 5\n')
    (tmp_path / "c.toml").write_text('base = "sub/b.toml"\n[sim]\nT = 7.0\n')
    r = load_recipe(tmp_path / "c.toml")
    assert (r["train"]["batch"], r["train"]["steps"], r["sim"]["T"]) == (8, 5, 7.0)
    assert r["conditions"] == load_recipe(tmp_path / "a.toml")["conditions"]
    expected = dict(load_recipe(tmp_path / "a.toml"))
    expected["train"] = {**expected["train"], "steps": 5}
    expected["sim"] = {**expected["sim"], "T": 7.0}
    assert r == expected
    # the checked-in variants: px4's are controllers_field / sprayer_slosh with two keys
    for child, parent in [
        ("px4_field", "controllers_field"),
        ("sprayer_slosh_px4", "sprayer_slosh"),
    ]:
        c, p = (load_recipe(ROOT / "tuning" / f"{n}.toml") for n in (child, parent))
        assert c["params"]["tune_estimator"] and not p["params"]["tune_estimator"]
        assert (c["constraints"]["n_masses"], p["constraints"]["n_masses"]) == (9, 5)
        for section in ("train", "sim", "heldout", "evaluate", "loss", "optimizer"):
            assert c[section] == p[section], section
    for text, message in [
        ('base = "nowhere.toml"\n', "nowhere.toml does not exist"),
        ("base = 3\n", "base must be the path of a recipe"),
        ('base = "loop.toml"\n', "makes a cycle"),
    ]:
        (tmp_path / "loop.toml").write_text(text)
        with pytest.raises(ValueError, match=message):
            load_recipe(tmp_path / "loop.toml")


def test_cli_tune_bad_input(tmp_path, capsys):
    from agriuav_jax.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text("[train]\nbach = 3\n")
    assert main(["tune", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "unknown key train.bach" in capsys.readouterr().err
    good = ROOT / "tuning" / "paper_robust.toml"
    assert main(["tune", "--config", str(good), "--resume", "--out", str(tmp_path / "o")]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_checked_in_field_robust_gains_meet_their_recipes_constraints(lmi_gains):
    """tuning/results/field_robust: the recipe tunes under field with constraints the seed
    violates; the checked-in gains meet them with the code as it is (linearised here)."""
    from agriuav_jax.tuning.constraints import Constraints, check

    r = load_recipe(ROOT / "tuning" / "field_robust.toml")
    rc = r["constraints"]
    assert r["conditions"]["wind"]["turbulence"] == "dryden" and rc["min_gain_margin_db"] >= 6
    c = Constraints.from_recipe(r, ag.load_conditions("field"))
    assert c.mass_range == (1.0089, 3.0) and c.n_masses == rc["n_masses"]
    tuned = load_gains(ROOT / "tuning" / "results" / "field_robust" / "gains.json")
    ok, values = check(c, tuned)
    assert ok and values["decay_rate_min"] > 0.15, values
    assert not check(c, lmi_gains[0])[0]  # the seed does not: phase 1 was needed


def test_checked_in_tuned_gains_beat_the_seed_on_the_large_step(lmi_gains):
    path = ROOT / "tuning" / "results" / "paper_robust" / "gains.json"
    tuned = load_gains(path)
    seed, _ = lmi_gains
    cfg = ag.SimConfig(T=30.0, save_every=100)
    prof = ag.scenario("large-step")
    a = ag.simulate(ag.UAVParams(), seed, prof, ag.Helix(), config=cfg).metrics
    b = ag.simulate(ag.UAVParams(), tuned, prof, ag.Helix(), config=cfg).metrics
    assert not bool(b.diverged)
    assert float(b.rmse[2]) < 0.8 * float(a.rmse[2])
    report = json.loads((path.parent / "report.json").read_text())
    seed_z, tuned_z = (
        report[k]["rmse_z_mean"] for k in ("heldout_seed_gains", "heldout_tuned_gains")
    )
    assert tuned_z < seed_z


def test_population_objective_equals_one_candidate_at_a_time(lmi_gains):
    gains, _ = lmi_gains
    param, lc = tn.GainParametrization(), tn.LossConfig(cvar_alpha=0.5)
    cfg = ag.SimConfig(T=0.5, save_every=50)
    value, _ = tn.make_objective(gains, param, lc, cfg, ag.Helix())
    many = tn.make_population_objective(gains, param, lc, cfg, ag.Helix())
    times, masses = tn._profiles("mixed", 4, 3, 0.5, jnp.float64)
    thetas = jnp.asarray(np.random.default_rng(0).normal(0, 0.5, (3, param.size)))
    losses, (div, _) = many(thetas, times, masses)
    for i in range(3):
        assert float(losses[i]) == pytest.approx(
            float(value(thetas[i], times, masses)[0]), rel=1e-12
        )
    assert div.shape == (3,)


def test_cmaes_and_random_search_spend_the_budget(lmi_gains):
    gains, _ = lmi_gains
    param, lc, sim, tc = small(sim_T=0.5)
    for search in (tn.cmaes_search, tn.random_search):
        theta, hist = search(gains, param, lc, sim, tc, ag.Helix(), budget=100, popsize=4)
        assert hist.rows[-1]["rollouts"] <= 100 and len(hist.rows) > 1
        assert np.all(np.abs(np.asarray(theta)) <= param.log_bound)


def test_attitude_gains_tuned_per_axis(lmi_gains):
    """ts_axis_scales: three θ scale the roll, pitch and yaw rows of K_ts (every rule); the
    tracking loss depends on them (their gradient is not zero)."""
    gains, _ = lmi_gains
    param = tn.GainParametrization("pid9", ts_axis_scales=True)
    assert param.size == 12 and param.names()[-3:] == [
        "ts_scale_roll",
        "ts_scale_pitch",
        "ts_scale_yaw",
    ]
    theta = jnp.zeros(12).at[9].set(0.5).at[11].set(-0.2)
    g = param.gains(gains, theta)
    K = np.asarray(gains.K_ts)
    np.testing.assert_allclose(np.asarray(g.K_ts)[:, 0], K[:, 0] * np.exp(0.5))
    np.testing.assert_allclose(np.asarray(g.K_ts)[:, 1], K[:, 1])
    np.testing.assert_allclose(np.asarray(g.K_ts)[:, 2], K[:, 2] * np.exp(-0.2))
    with pytest.raises(ValueError, match="exclude each other"):
        tn.GainParametrization("pid9", tune_ts_scale=True, ts_axis_scales=True)
    cfg = ag.SimConfig(T=0.5, save_every=50)
    _, vg = tn.make_objective(gains, param, tn.LossConfig(), cfg, ag.Helix())
    times, masses = tn._profiles("mixed", 2, 2, 0.5, jnp.float64)
    (_, _), grad = vg(jnp.zeros(12), times, masses)
    assert np.all(np.abs(np.asarray(grad)[9:11]) > 0)  # roll and pitch gains matter


def test_constraint_guard_never_accepts_a_violating_step(lmi_gains):
    """A decay-rate floor just below the seed's (0.206 /s at m̂ over [m̂, 3 kg]): the tuner
    raises the gains, which slows the slowest mode, so its updates get projected along the
    constraint; every evaluated step's gains (and the best) meet the constraint, and the
    baselines' best does too."""
    from agriuav_jax.tuning.constraints import Constraints, check

    gains, _ = lmi_gains
    c = Constraints(min_decay_rate=0.19, mass_range=(1.121, 3.0), n_masses=2)
    assert check(c, gains)[0]
    param, lc, sim, tc = small({"steps": 4}, sim_T=1.0)
    best, hist = tn.train(
        gains, param, lc, sim, tc, ag.Helix(), optimizer=tn.default_optimizer(0.4), constraints=c
    )
    names = [f"theta_{n}" for n in param.names()]
    assert any(r["projected"] for r in hist.rows[1:]), "the floor should have bound a step"
    for r in hist.rows[1:]:
        theta = jnp.asarray([r[n] for n in names])
        assert check(c, param.gains(gains, theta))[0], r["step"]
    assert check(c, param.gains(gains, best))[0]
    best_r, _ = tn.random_search(
        gains,
        param,
        lc,
        sim,
        tc,
        ag.Helix(),
        budget=2 * 4 * tc.batch,
        popsize=4,
        sigma=0.5,
        constraints=c,
    )
    assert check(c, param.gains(gains, best_r))[0]


def test_lyapunov_requirement_in_the_constraints(lmi_gains):
    """``lyapunov = true`` adds one yes/no slack: the certificate's common Lyapunov matrix
    over the grid (the same verdict as ``certify``); it holds for the seed and fails for a
    loop that diverges (the height gain's sign flipped), and it is never differentiated."""
    from agriuav_jax.analysis.linearize import closed_loop, jacobian, trim
    from agriuav_jax.analysis.lyapunov import common_lyapunov
    from agriuav_jax.tuning.constraints import LYAPUNOV, Constraints, check, slacks

    gains, _ = lmi_gains
    c = Constraints(min_decay_rate=0.1, mass_range=(1.121, 3.0), n_masses=2, lyapunov=True)
    ok, values = check(c, gains)
    assert ok and values["lyapunov"] is True
    loop = closed_loop()
    As = [np.asarray(jacobian(loop, trim(loop, m, gains)[0], m, gains)) for m in (1.121, 3.0)]
    assert common_lyapunov(As, loop.period, 0.1)["holds_on_grid"]
    s = slacks(c, gains)
    assert [x.channel for x in s].count(LYAPUNOV) == 1 and s[-1].omega is None
    flipped = ag.Gains(jnp.asarray(gains.K_pid).at[2, 4].multiply(-1.0), gains.K_ts)
    ok, values = check(c, flipped)
    assert not ok and values["lyapunov"] is False


def test_phase1_takes_a_step_that_damps_a_mode_while_the_margins_sit_on_their_plateau():
    """An unstable loop's disk margins sit at −1 whatever the step (issue 29 §4: lqr on the
    sloshing sprayer): a step that raises the payload mode's slack and leaves them there is
    taken; one that lowers the smallest slack, or changes nothing, is not; where the
    smallest grows the step is taken whatever the others do."""
    from agriuav_jax.tuning.constraints import PAYLOAD, Slack, improves

    def slacks(payload, margin=-1.0, decay=0.4):
        return [
            Slack(90.0, None, decay),
            Slack(90.0, 1, margin),
            Slack(90.0, 2, margin),
            Slack(90.0, PAYLOAD, payload, own=0.016),
        ]

    old = slacks(-0.875)
    assert improves(slacks(-0.80), old)  # the plateau stays, the mode is damped more
    assert not improves(slacks(-0.90), old)
    assert not improves(slacks(-0.875), old)  # no change: no step
    assert not improves(slacks(-0.5, margin=-1.01), old)  # the smallest fell
    assert improves(slacks(-0.95, margin=-0.9), old)  # the smallest grew
