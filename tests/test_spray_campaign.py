"""The spraying Monte-Carlo (``agriuav spray --n``; issue 30 §5): draws that depend on
(seed, i) alone, a run that stops after a chunk and resumes to the files of an
uninterrupted one, each draw equal to the same sortie flown on its own, and bad input
refused before anything is written."""

from __future__ import annotations

import csv
import dataclasses
import json
import re
import sys

import jax
import numpy as np
import pytest

from agriuav_jax.cli import main

#: A 20 × 30 m field with a 2 m headland: two rows, a 7 s sortie.
FIELD = ["spray", "--field", "20x30", "--headland", "2"]


def test_draws_depend_on_seed_and_index_only():
    from agriuav_jax.mission.spray_campaign import SprayCampaign, draws

    c = SprayCampaign(
        n=10, seed=3, wind_max=6.0, fill_min=0.5, chunk=4, mission={}, gains="", conditions={},
        vehicle={},
    )  # fmt: skip
    whole = draws(c, 0, 10)
    parts = [draws(c, lo, min(lo + 3, 10)) for lo in range(0, 10, 3)]
    for k, v in whole.items():
        np.testing.assert_array_equal(v, np.concatenate([p[k] for p in parts]))
    assert np.all((whole["wind_speed"] >= 0) & (whole["wind_speed"] <= 6.0))
    assert np.all((whole["wind_towards_deg"] >= 0) & (whole["wind_towards_deg"] < 360))
    assert np.all((whole["fill"] >= 0.5) & (whole["fill"] <= 1.0))
    other = draws(dataclasses.replace(c, seed=4), 0, 10)
    assert not np.allclose(other["wind_speed"], whole["wind_speed"])


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_a_run_stopped_after_a_chunk_resumes_to_the_sorties_flown_one_by_one(tmp_path, capsys):
    """Two sorties in chunks of one under `field`: the run stops after its first chunk
    (the progress callback interrupts it), ``--resume`` finishes it, and each row of
    ``draws.csv`` is that draw's sortie flown alone by :func:`~agriuav_jax.mission.spraying.
    fly_field` (the same mean wind, turbulence intensity, noise key and fill): the
    tracking and the liquid to 1e-5, and the summary's statistics are the rows'."""
    from agriuav_jax.field.conditions import load_conditions
    from agriuav_jax.field.noise import rollout_keys
    from agriuav_jax.flight import get_controller
    from agriuav_jax.gains.synthesis import synthesize
    from agriuav_jax.mission import rectangle_field
    from agriuav_jax.mission import spray_campaign as sc
    from agriuav_jax.mission.spraying import FieldMission, fly_field
    from agriuav_jax.model.vehicle import load_vehicle

    out = tmp_path / "mc"
    args = [*FIELD, "--conditions", "field", "--n", "2", "--chunk", "1", "--seed", "5"]
    args += ["--fill-min", "0.6"]  # the fill drawn too
    real = sc.run_spray_campaign

    def stop_after_first(*a, **kw):
        def progress(k):
            raise KeyboardInterrupt

        return real(*a, **{**kw, "progress": progress})

    sc.run_spray_campaign = stop_after_first
    try:
        assert main([*args, "--out", str(out)]) == 130  # as Ctrl-C ends it
    finally:
        sc.run_spray_campaign = real
    assert "finished chunks are in" in capsys.readouterr().err
    assert len(list((out / "chunks").glob("0*.npz"))) == 1  # the first chunk, committed
    assert main([*args, "--out", str(out), "--resume"]) == 0
    assert not (out / "chunks").exists()
    rows = _rows(out / "draws.csv")
    summary = json.loads((out / "summary.json").read_text())
    assert len(rows) == 2 and summary["n"] == 2
    cv = np.array([float(r["cv"]) for r in rows])
    np.testing.assert_allclose(summary["metrics"]["cv"]["mean"], cv.mean(), rtol=1e-6)
    assert (out / "mean_dose.npz").exists() and (out / "spray_montecarlo.png").exists()

    vehicle = load_vehicle("heavy-sprayer")
    gains = get_controller("paper-adaptive").seed(synthesize(vehicle.params)[0], vehicle.params)
    base = load_conditions("field")
    for i, r in enumerate(rows):
        speed, towards = float(r["wind_speed"]), float(r["wind_towards_deg"])
        h = -np.deg2rad(towards)
        wind = dataclasses.replace(
            base.wind, mean=(speed * np.cos(h), speed * np.sin(h), base.wind.mean[2]), w20=speed
        )
        mission = FieldMission(polygon=rectangle_field(20.0, 30.0), headland=2.0,
                               fill=float(r["fill"]))  # fmt: skip
        alone = fly_field(
            vehicle, gains, mission, conditions=dataclasses.replace(base, wind=wind),
            key=rollout_keys(5, [i])[0],
        ).metrics  # fmt: skip
        for k in ("max_ez_rows_m", "cross_track_rmse_m", "released_l", "time_s", "liquid_l"):
            np.testing.assert_allclose(float(r[k]), alone[k], rtol=1e-5, atol=1e-7, err_msg=k)
        assert r["diverged"] == str(alone["diverged"]).lower()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--n", "2"], r"--n draws the mean wind: give --conditions with a \[wind\]"),
        (["--n", "2", "--conditions", "field", "--refill"], r"--n with --refill"),
        (["--n", "2", "--conditions", "field", "--fill-min", "1.5"], r"--fill-min must be in"),
        (["--n", "2", "--conditions", "field", "--wind-max", "40"], r"--wind-max must be in"),
        (["--n", "0"], r"--n"),
        (["--resume"], r"--resume is for a Monte-Carlo run: give --n"),
    ],
)
def test_bad_monte_carlo_input_exits_2_and_writes_nothing(tmp_path, capsys, extra, message):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        sys.exit(main([*FIELD, *extra, "--out", str(out)]))
    assert exc.value.code == 2
    assert re.search(message, capsys.readouterr().err)
    assert not out.exists()


def test_a_resume_with_other_draws_is_refused(tmp_path, capsys):
    """A stored run's manifest names the option that differs (no rollout is flown)."""
    from agriuav_jax.ensemble import campaign as store
    from agriuav_jax.mission.spray_campaign import SprayCampaign

    c = SprayCampaign(
        n=2, seed=0, wind_max=6.0, fill_min=0.5, chunk=1, mission={}, gains="", conditions={},
        vehicle={},
    )  # fmt: skip
    store.prepare(tmp_path / "run", c, 1, resume=False, force=False)
    other = dataclasses.replace(c, wind_max=3.0)
    with pytest.raises(ValueError, match=r"wind_max=6.0, not 3.0 \(SprayCampaign.wind_max\)"):
        store.prepare(tmp_path / "run", other, 1, resume=True, force=False)
    assert jax.process_count() == 1


def test_a_fill_on_the_planned_route_is_the_sortie_planned_with_that_fill():
    """``sortie_with_fill`` (what each draw uses: the route planned once) equals
    ``plan_field`` with that fill, dry or not."""
    from agriuav_jax.mission import rectangle_field
    from agriuav_jax.mission.spraying import FieldMission, plan_field, sortie_with_fill
    from agriuav_jax.model.vehicle import load_vehicle

    vehicle = load_vehicle("heavy-sprayer")
    mission = FieldMission(polygon=rectangle_field(200.0, 100.0))
    plan = plan_field(vehicle, mission)
    for fill in (1.0, 0.6):  # 0.6 runs dry: the field needs 86 % of the tank
        want = plan_field(vehicle, dataclasses.replace(mission, fill=fill)).sortie
        got = sortie_with_fill(vehicle, mission, plan, fill)
        np.testing.assert_array_equal(got.profile.times, want.profile.times)
        np.testing.assert_array_equal(got.profile.masses, want.profile.masses)
        assert (got.end, got.dry, got.volume) == (want.end, want.dry, want.volume)
    assert got.dry and not plan.sortie.dry
