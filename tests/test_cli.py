"""The command line: outputs in open formats, and bad input refused with exit 2, nothing written."""

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest

from agriuav_jax.cli import main
from agriuav_jax.gains.files import load_gains, save_gains


@pytest.fixture(scope="module")
def gains_file(tmp_path_factory, lmi_gains):
    path = tmp_path_factory.mktemp("gains") / "gains.json"
    save_gains(path, *lmi_gains)
    return path


def test_synthesize_writes_gains_and_certificate(tmp_path):
    out = tmp_path / "g.json"
    assert main(["synthesize", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert np.asarray(data["K_pid"]).shape == (3, 9)
    assert np.asarray(data["K_ts"]).shape == (8, 3, 9)
    cert = data["certificate"]["attitude"]
    assert cert["ok"] and cert["status"] == "optimal" and len(cert["vertex_decay_rates"]) == 8
    assert {"mu", "lambda_min_X", "lyapunov_residuals", "solve_time_s"} <= set(cert)
    load_gains(out)  # round trip


def test_simulate_writes_metrics_npz_and_figures(tmp_path, gains_file):
    out = tmp_path / "run"
    rc = main(
        [
            "simulate",
            "--scenario",
            "small-step",
            "--T",
            "0.5",
            "--gains",
            str(gains_file),
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("rmse", "max_abs_error"):
        assert set(m[key]) == {"x", "y", "z", "xyz"}
    assert set(m["final_error"]) == {"x", "y", "z"}
    assert set(m["attitude_after_settle_deg"]) == {"roll", "pitch", "yaw"}
    assert m["diverged"] is False
    assert 0.0 <= m["saturation_fraction"] <= 1.0
    assert 0.0 <= m["premise_out_of_bounds_fraction"] <= 1.0
    with np.load(out / "trajectory.npz", allow_pickle=False) as z:
        n = z["t"].shape[0]
        assert n == 51 and z["state"].shape == (n, 12) and z["ref"].shape == (n, 3)
        assert z["mass"].shape == (n,) and z["rotor_speeds"].shape == (n, 4)
    for stem in ("trajectory3d", "position", "attitude", "mass"):
        assert (out / f"{stem}.png").stat().st_size > 1000
    # a second run into the same directory is refused without --force ...
    assert (
        main(
            [
                "simulate",
                "--scenario",
                "small-step",
                "--T",
                "0.5",
                "--gains",
                str(gains_file),
                "--out",
                str(out),
            ]
        )
        == 2
    )
    # ... and replaces it with --force
    assert (
        main(
            [
                "simulate",
                "--scenario",
                "constant",
                "--T",
                "0.5",
                "--gains",
                str(gains_file),
                "--out",
                str(out),
                "--force",
            ]
        )
        == 0
    )


def _bad_gains(tmp_path, **change):
    g = json.loads(
        json.dumps({"K_pid": np.zeros((3, 9)).tolist(), "K_ts": np.zeros((8, 3, 9)).tolist()})
    )
    g.update(change)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(g))
    return str(path)


@pytest.mark.parametrize(
    "make_args, message",
    [
        (lambda p: ["simulate", "--scenario", "huge"], "invalid choice"),
        (lambda p: ["simulate", "--scenario", "ramp", "--trajectory", "circle"], "invalid choice"),
        (lambda p: ["simulate", "--scenario", "ramp", "--dt", "0"], "--dt must be finite and > 0"),
        (lambda p: ["simulate", "--scenario", "ramp", "--dt", "-1e-3"], "--dt"),
        (lambda p: ["simulate", "--scenario", "ramp", "--T", "nan"], "--T must be finite"),
        (lambda p: ["simulate", "--scenario", "ramp", "--T", "0.0015"], "multiple of dt"),
        (
            lambda p: [
                "simulate",
                "--scenario",
                "ramp",
                "--T",
                "1",
                "--gains",
                _bad_gains(p, K_pid=np.zeros((3, 8)).tolist()),
            ],
            "'K_pid' must have shape \\(3, 9\\)",
        ),
        (
            lambda p: [
                "simulate",
                "--scenario",
                "ramp",
                "--T",
                "1",
                "--gains",
                _bad_gains(p, K_ts=np.zeros((8, 3)).tolist()),
            ],
            "'K_ts'",
        ),
        (
            lambda p: [
                "simulate",
                "--scenario",
                "ramp",
                "--T",
                "1",
                "--gains",
                _bad_gains(p, K_pid=[[float("nan")] * 9] * 3),
            ],
            r"field .K_pid.\[0\]\[0\] must be finite",
        ),
        (
            lambda p: [
                "simulate",
                "--scenario",
                "ramp",
                "--T",
                "1",
                "--gains",
                str(p / "none.json"),
            ],
            "does not exist",
        ),
        (lambda p: ["synthesize", "--eta", "-1", "--out", str(p / "g.json")], "--eta"),
        (lambda p: ["synthesize", "--eta", "1e6", "--out", str(p / "g.json")], "LMI"),
    ],
)
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, make_args, message):
    work = tmp_path / "work"
    work.mkdir()
    args = make_args(work)
    if args[0] == "simulate":
        args += ["--out", str(tmp_path / "out")]
    before = set(work.iterdir())
    with pytest.raises(SystemExit) as exc:
        sys.exit(main(args))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert re.search(message, err), err
    assert not (tmp_path / "out").exists()
    assert set(work.iterdir()) == before
    assert not (work / "g.json").exists()


@pytest.mark.parametrize(
    "profile, message",
    [
        ({"times": [0, 1], "masses": [1.1, -2.0]}, "masses"),
        ({"times": [0, 1], "masses": [1.1, float("inf")]}, "masses"),
        ({"times": [0, 2, 1], "masses": [1.1, 1.2, 1.3]}, "non-decreasing"),
        ({"times": [0, 1], "mass": [1.1, 1.2]}, "expected exactly"),
    ],
)
def test_bad_mass_file_exits_2(tmp_path, capsys, profile, message):
    path = tmp_path / "m.json"
    path.write_text(json.dumps(profile))
    rc = main(["simulate", "--mass-file", str(path), "--T", "1", "--out", str(tmp_path / "out")])
    assert rc == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_console_script_help():
    res = subprocess.run(
        [sys.executable, "-m", "agriuav_jax.cli", "simulate", "--help"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert "--scenario" in res.stdout and "[s]" in res.stdout


def test_a_command_keeps_its_compiled_programs_for_the_next_run(tmp_path, monkeypatch):
    """``agriuav`` points JAX's persistent compilation cache at ``AGRIUAV_CACHE_DIR`` (when
    the user gave JAX none): the first run writes its programs there, the second compiles
    nothing new (every program read back); ``off`` turns it off; the default folder is
    under ``XDG_CACHE_HOME``."""
    from agriuav_jax.cli._cache import cache_dir

    cache = tmp_path / "cache"
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env.update(AGRIUAV_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0")
    argv = [sys.executable, "-m", "agriuav_jax.cli", "simulate", "--scenario", "constant"]
    argv += ["--T", "0.02", "--save-every", "10"]
    kept = []
    for run in range(2):
        out = str(tmp_path / f"out{run}")
        subprocess.run(argv + ["--out", out], env=env, check=True, capture_output=True)
        kept.append(sorted(p.name for p in cache.rglob("*") if p.is_file()))
    assert kept[0] and kept[1] == kept[0]
    monkeypatch.setenv("AGRIUAV_CACHE_DIR", "off")
    assert cache_dir() is None
    monkeypatch.delenv("AGRIUAV_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "agriuav-jax" / "xla"
