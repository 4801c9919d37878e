"""Monte-Carlo (issue 3): families, sharding, chunking, statistics, CLI."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import agriuav_jax as ag
from agriuav_jax.cli import main
from agriuav_jax.ensemble import montecarlo as mc
from agriuav_jax.gains.files import save_gains
from agriuav_jax.io import output_dir
from agriuav_jax.model.mass import evaluate

FC = mc.FamilyConfig()


@pytest.mark.parametrize("family", mc.FAMILIES)
def test_family_samples_stay_in_range_and_are_reproducible(family):
    prof, rec = mc.sample_profiles(family, 200, 7, T=50.0)
    assert prof.times.shape == (200, mc.K_MAX)
    lo, hi = FC.mass_range
    ts = jnp.linspace(0.0, 60.0, 301)
    m = np.asarray(jax.vmap(lambda t: evaluate(prof, t))(ts))
    assert m.min() >= lo - 1e-12 and m.max() <= hi + 1e-12
    assert np.all(np.diff(np.asarray(prof.times), axis=1) >= 0)
    again, rec2 = mc.sample_profiles(family, 200, 7, T=50.0)
    np.testing.assert_array_equal(prof.times, again.times)
    np.testing.assert_array_equal(prof.masses, again.masses)
    assert rec == rec2
    prefix, _ = mc.sample_profiles(family, 20, 7, T=50.0)  # profile i depends on (seed, i) only
    np.testing.assert_array_equal(prefix.masses, prof.masses[:20])
    other, _ = mc.sample_profiles(family, 200, 8, T=50.0)
    assert not np.array_equal(other.masses, prof.masses)
    if family == "mixed":
        assert {r["family"] for r in rec} == {"step", "ramp", "spray", "drop"}


def test_per_chunk_sampling_equals_sampling_all_at_once():
    """A chunk drawn on its own (``start``, :class:`SampledProfiles`) is the same rows and
    records as all N drawn at once, for every family and uneven chunks."""
    for family in mc.FAMILIES:
        whole, rec = mc.sample_profiles(family, 23, 11, T=40.0)
        src = mc.SampledProfiles(family, 23, 11, T=40.0)
        for lo, hi in ((0, 7), (7, 16), (16, 23), (5, 6)):
            part, part_rec = src.take(lo, hi)
            np.testing.assert_array_equal(part.times, np.asarray(whole.times)[lo:hi])
            np.testing.assert_array_equal(part.masses, np.asarray(whole.masses)[lo:hi])
            assert part_rec == rec[lo:hi]
    with pytest.raises(ValueError, match="start must be an integer >= 0"):
        mc.sample_profiles("step", 2, 0, start=-1)


def test_family_parameters_describe_the_profiles():
    prof, rec = mc.sample_profiles("mixed", 100, 1, T=50.0)
    for i, r in enumerate(rec):
        m = lambda t, i=i: float(evaluate(ag.MassProfile(prof.times[i], prof.masses[i]), t))  # noqa: E731
        if r["family"] == "drop":
            assert m(r["drop_time"] - 1e-6) == pytest.approx(FC.m_hat + r["drop_payload"])
            assert m(r["drop_time"]) == pytest.approx(FC.m_hat)
        elif r["family"] == "step":
            jump = m(r["step_time"]) - m(r["step_time"] - 1e-6)
            assert jump == pytest.approx(r["step_size"] if r["step_up"] else -r["step_size"])
        elif r["family"] == "ramp":
            t_peak = r["ramp_start"] + r["ramp_rise"] + 0.5 * r["ramp_hold"]
            assert m(t_peak) == pytest.approx(r["ramp_peak"])
        elif r["family"] == "spray":
            full = FC.m_hat + r["spray_fill"]
            assert m(r["spray_start"]) == pytest.approx(full)
            t1 = r["spray_start"] + 1.0
            if not r["spray_refill"] or t1 < r["refill_time"]:
                assert m(t1) == pytest.approx(full - r["spray_rate"], rel=1e-9)
            assert m(1e4) == pytest.approx(FC.m_hat)


def test_bad_family_arguments():
    with pytest.raises(ValueError, match="family must be one of"):
        mc.sample_profiles("tank", 3, 0)
    with pytest.raises(ValueError, match="n must be"):
        mc.sample_profiles("step", 0, 0)
    with pytest.raises(ValueError, match="seed must be"):
        mc.sample_profiles("step", 3, -1)


@pytest.fixture(scope="module")
def small_run(lmi_gains):
    gains, _ = lmi_gains
    prof, rec = mc.sample_profiles("mixed", 20, 0, T=1.0)
    cfg = ag.SimConfig(T=1.0, save_every=100)
    base = mc.run(
        gains,
        prof,
        ag.Helix(),
        config=cfg,
        chunk=1000,
        block=4,
        mesh=mc.make_mesh(jax.devices()[:1]),
    )
    return gains, prof, rec, cfg, base


@pytest.mark.xla_optimized  # bitwise: the optimised program's property (conftest.py)
def test_sharded_and_chunked_equal_unsharded(small_run):
    gains, prof, _, cfg, _ = small_run
    assert len(jax.devices()) == 4
    runs = [(1, 1000), (4, 1000), (4, 3), (2, 7)]  # the first unsharded, in one chunk
    base = None
    for n_dev, chunk in runs:
        got = mc.run(
            gains,
            prof,
            ag.Helix(),
            config=cfg,
            chunk=chunk,
            block=4,
            mesh=mc.make_mesh(jax.devices()[:n_dev]),
        )
        assert got.devices == n_dev
        base = got if base is None else base
        for a, b in zip(jax.tree.leaves(base.metrics), jax.tree.leaves(got.metrics), strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(base.z_error, got.z_error)


def test_monte_carlo_matches_plain_batch(small_run):
    gains, prof, _, cfg, base = small_run
    sol = ag.simulate_batch(ag.UAVParams(), gains, prof, ag.Helix(), config=cfg)
    np.testing.assert_allclose(base.metrics.rmse, sol.metrics.rmse, rtol=1e-12)
    np.testing.assert_allclose(base.z_error, sol.state[:, :, 2] - sol.ref[:, :, 2], atol=1e-12)


def test_summary_counts_diverged_rollouts(lmi_gains):
    gains, _ = lmi_gains
    prof, rec = mc.sample_profiles("step", 8, 0, T=10.0)
    bad = ag.Gains(K_pid=-gains.K_pid, K_ts=gains.K_ts)  # positive feedback: diverges
    res = mc.run(bad, prof, ag.Helix(), config=ag.SimConfig(T=10.0, save_every=500), block=4)
    s = mc.summarize(res, rec)
    assert s["n"] == 8 and s["diverged"] == {"count": 8, "rate": 1.0}
    assert s["metrics_not_diverged"]["rmse_z"]["mean"] is None
    for stats in s["metrics"].values():
        assert all(np.isfinite(v) for v in stats.values())
    assert set(s["metrics"]["rmse_z"]) == {"mean", "std", "median", "p95", "p99", "max", "min"}


def test_summary_ignores_nothing(small_run):
    _, _, rec, _, base = small_run
    # mark half of the rollouts diverged: they stay in "metrics", leave "metrics_not_diverged"
    div = np.zeros(20, bool)
    div[::2] = True
    res = mc.MonteCarloResult(base.metrics._replace(diverged=div), base.t, base.z_error, 1.0, 1)
    s = mc.summarize(res, rec)
    rmse_z = np.asarray(base.metrics.rmse)[:, 2]
    assert s["diverged"]["count"] == 10
    assert s["metrics"]["rmse_z"]["mean"] == pytest.approx(rmse_z.mean())
    assert s["metrics_not_diverged"]["rmse_z"]["mean"] == pytest.approx(rmse_z[~div].mean())
    assert s["metrics"]["rmse_z"]["p95"] == pytest.approx(np.percentile(rmse_z, 95))
    assert sum(f["n"] for f in s["per_family"].values()) == 20
    worst = mc.worst_indices(res, 12)
    assert all(div[worst[:10]]) and not any(div[worst[10:]])  # diverged ones rank first


def test_montecarlo_cli_is_reproducible_whatever_the_chunk(tmp_path, lmi_gains):
    gains_file = tmp_path / "g.json"
    save_gains(gains_file, *lmi_gains)
    outs = []
    for chunk in ("16", "5"):
        out = tmp_path / f"mc{chunk}"
        rc = main(
            [
                "montecarlo",
                "--n",
                "16",
                "--T",
                "0.5",
                "--seed",
                "3",
                "--chunk",
                chunk,
                "--block",
                "4",
                "--gains",
                str(gains_file),
                "--out",
                str(out),
            ]
        )
        assert rc == 0
        outs.append(out)
    for name in ("summary.json", "profiles.csv"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes(), name
    for name in (
        "rmse_histograms.png",
        "z_error_fan.png",
        "worst_cases.png",
        "run.json",
        "z_error_percentiles.npz",
    ):
        assert (outs[0] / name).stat().st_size > 0
    s = json.loads((outs[0] / "summary.json").read_text())
    assert s["n"] == 16 and s["seed"] == 3 and s["diverged"]["count"] == 0
    rows = (outs[0] / "profiles.csv").read_text().splitlines()
    assert len(rows) == 17 and rows[0].startswith("index,family,")
    with np.load(outs[0] / "z_error_percentiles.npz", allow_pickle=False) as z:
        assert z["z_error"].shape == (5, z["t"].shape[0])
        z_files = z["z_error"]
    # the streamed files (profiles drawn per chunk, statistics a column at a time, z
    # percentiles from a time-major copy) against all 16 profiles drawn and simulated at
    # once (default chunk and block: equal to rounding), their statistics taken here with
    # plain NumPy
    prof, rec = mc.sample_profiles("mixed", 16, 3, T=0.5)
    res = mc.run(lmi_gains[0], prof, ag.Helix(), config=ag.SimConfig(T=0.5, save_every=100))
    m = res.metrics
    flat = mc.flat_metrics(m)
    for name in ("rmse_z", "rmse_xyz", "max_abs_error_z", "attitude_max_after_settle_deg_roll"):
        v = np.asarray(flat[name], float)
        assert s["metrics"][name]["mean"] == pytest.approx(np.mean(v), rel=1e-12), name
        assert s["metrics"][name]["p95"] == pytest.approx(np.percentile(v, 95), rel=1e-12)
    fam = np.array([r["family"] for r in rec])
    assert sorted(s["per_family"]) == sorted(set(fam))
    for f, row in s["per_family"].items():
        assert row["n"] == int(np.sum(fam == f))
        mean = np.mean(np.asarray(m.rmse_xyz, float)[fam == f])
        assert row["rmse_xyz_mean"] == pytest.approx(mean, rel=1e-12)
    q = np.percentile(res.z_error, (5, 25, 50, 75, 95), axis=0)
    np.testing.assert_allclose(z_files, q, rtol=1e-12, atol=1e-15)
    csv_rows = [r.split(",") for r in rows[1:]]
    assert [r[1] for r in csv_rows] == list(fam)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--n", "0"], "--n must be >= 1"),
        (["--n", "-5"], "--n must be >= 1"),
        (["--n", "4", "--family", "tank"], "invalid choice"),
        (["--n", "4", "--chunk", "0"], "--chunk must be >= 1"),
        (["--n", "4", "--seed", "-1"], "--seed must be >= 0"),
        (["--n", "4", "--T", "0.0015"], "multiple of dt"),
    ],
)
def test_montecarlo_cli_bad_input(tmp_path, capsys, args, message):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        raise SystemExit(main(["montecarlo", *args, "--out", str(out)]))
    assert exc.value.code == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_montecarlo_cli_refuses_bad_gains_and_nonempty_dir(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"K_pid": [[0.0] * 9] * 2, "K_ts": np.zeros((8, 3, 9)).tolist()}))
    out = tmp_path / "out"
    assert (
        main(["montecarlo", "--n", "4", "--T", "0.5", "--gains", str(bad), "--out", str(out)]) == 2
    )
    assert "'K_pid' must have shape (3, 9)" in capsys.readouterr().err
    assert not out.exists()
    out.mkdir()
    (out / "keep.txt").write_text("earlier result")
    assert main(["montecarlo", "--n", "4", "--T", "0.5", "--out", str(out)]) == 2
    assert "exists and is not empty" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "earlier result"


def test_interrupted_output_leaves_nothing(tmp_path):
    target = tmp_path / "result"
    with pytest.raises(KeyboardInterrupt):
        with output_dir(target) as tmp:
            (tmp / "summary.json").write_text("{}")
            raise KeyboardInterrupt
    assert not target.exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.xla_optimized  # bitwise: the optimised program's property (conftest.py)
def test_float32_results_do_not_depend_on_chunking_or_devices(lmi_gains):
    """The default float32 path (vectorised polynomial atan2) is bitwise reproducible too."""
    gains, _ = lmi_gains
    with jax.enable_x64(False):
        prof, _ = mc.sample_profiles("mixed", 12, 5, T=1.0)
        prof = ag.MassProfile(
            jnp.asarray(prof.times, jnp.float32), jnp.asarray(prof.masses, jnp.float32)
        )
        cfg = ag.SimConfig(T=1.0, save_every=100)
        runs = [
            mc.run(
                gains,
                prof,
                ag.Helix(),
                config=cfg,
                chunk=c,
                block=4,
                mesh=mc.make_mesh(jax.devices()[:d]),
            )
            for d, c in [(1, 12), (4, 5), (3, 1)]
        ]
    assert runs[0].z_error.dtype == np.float32
    for other in runs[1:]:
        for a, b in zip(
            jax.tree.leaves(runs[0].metrics), jax.tree.leaves(other.metrics), strict=True
        ):
            np.testing.assert_array_equal(a, b)
