"""Monte-Carlo runs on disk: resume after an interruption or a kill -9, two processes."""

import errno
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import agriuav_jax as ag
from agriuav_jax.cli import main
from agriuav_jax.ensemble import campaign as cp
from agriuav_jax.ensemble import montecarlo as mc
from agriuav_jax.gains.files import save_gains

# 48 profiles of 0.4 s in chunks of at least 4: quick, and enough chunks (12 on one device)
# that a kill lands between them.
ARGS = ["--n", "48", "--T", "0.4", "--seed", "5", "--chunk", "4", "--block", "4"]


@pytest.fixture(scope="module")
def gains_file(tmp_path_factory, lmi_gains):
    path = tmp_path_factory.mktemp("gains") / "gains.json"
    save_gains(path, *lmi_gains)
    return path


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, gains_file):
    out = tmp_path_factory.mktemp("mc") / "whole"
    assert main(["montecarlo", *ARGS, "--gains", str(gains_file), "--out", str(out)]) == 0
    return out


def _same_results(a: Path, b: Path):
    for name in ("summary.json", "profiles.csv"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    with np.load(a / "z_error_percentiles.npz") as za, np.load(b / "z_error_percentiles.npz") as zb:
        np.testing.assert_array_equal(za["z_error"], zb["z_error"])


def _campaign(lmi_gains, n=48, chunk=4):
    gains, _ = lmi_gains
    campaign = cp.Campaign(
        family="mixed",
        n=n,
        seed=5,
        T=0.4,
        dt=0.001,
        save_every=100,
        trajectory="helix",
        chunk=chunk,
        block=4,
        x64=False,  # as the CLI's reference run (which conftest runs in float64 all the same)
        gains=cp.gains_digest(gains),
    )
    profiles, records = mc.sample_profiles("mixed", n, 5, T=0.4)
    return campaign, gains, profiles, records


def test_a_full_disk_exits_2_keeps_the_finished_chunks_and_resume_finishes(
    tmp_path, gains_file, uninterrupted, monkeypatch, capsys, disk_full_at
):
    """ENOSPC while the third chunk is written (issue 31 §4): exit 2 with the system's
    message and where the finished chunks are, no partial file, the two finished chunks
    kept; ``--resume`` then gives the uninterrupted run's results."""
    out = tmp_path / "mc"
    real = cp.write_npz
    written = disk_full_at(cp, 3, where=lambda path: Path(path).parent.name == "chunks")
    argv = ["montecarlo", *ARGS, "--gains", str(gains_file), "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert os.strerror(errno.ENOSPC) in err and "--resume finishes" in err, err
    assert not list(tmp_path.rglob("*.tmp")), "a partial file was left"
    chunks = sorted((out / "chunks").glob("*.npz"))
    assert [c.name for c in chunks] == [Path(p).name for p in written[:2]]
    for c in chunks:
        with np.load(c) as z:  # complete, readable
            assert int(z["hi"]) > int(z["lo"])
    monkeypatch.setattr(cp, "write_npz", real)
    assert main([*argv, "--resume"]) == 0
    _same_results(uninterrupted, out)


def test_interrupted_run_resumes_to_the_same_result(tmp_path, lmi_gains, uninterrupted):
    campaign, gains, profiles, records = _campaign(lmi_gains)
    out = tmp_path / "mc"
    finished = []

    def stop_after_two(k):
        finished.append(k)
        if len(finished) == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cp.run_campaign(
            out, campaign, gains, profiles, records, ag.Helix(), progress=stop_after_two
        )
    chunks = sorted(p.name for p in (out / "chunks").iterdir())
    assert chunks == ["000000.npz", "000000.z.npy", "000001.npz", "000001.z.npy", "manifest.json"]
    assert not (out / "summary.json").exists()  # no result before the run is complete
    # what a kill in the middle of writing chunk 2 leaves: its z error without its commit,
    # and a temporary file
    np.save(out / "chunks" / "000002.z.npy", np.full((16, 5), np.nan))
    (out / "chunks" / ".000002.npz.abc.tmp").write_bytes(b"PK\x03")
    started = []
    summary, run = cp.run_campaign(
        out,
        campaign,
        gains,
        profiles,
        records,
        ag.Helix(),
        resume=True,
        on_start=lambda done, total: started.append((done, total)),
    )
    # 4 devices here (conftest): chunks of 16
    assert started == [(32, 48)] and run["chunks_resumed"] == 2
    assert run["rollouts_this_session"] == 16
    assert not (out / "chunks").exists()  # removed once every result is written
    assert summary["n"] == 48
    _same_results(uninterrupted, out)


def test_resume_with_other_arguments_is_refused(tmp_path, lmi_gains, gains_file, capsys):
    campaign, gains, profiles, records = _campaign(lmi_gains)
    out = tmp_path / "mc"

    def stop(k):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cp.run_campaign(out, campaign, gains, profiles, records, ag.Helix(), progress=stop)
    before = sorted(p.name for p in (out / "chunks").iterdir())
    base = list(ARGS)
    cases = [
        (["--seed", "6"], "seed=5, not 6"),
        (["--T", "0.5"], "T=0.4, not 0.5"),
        (["--family", "spray"], "family='mixed', not 'spray'"),
        (["--chunk", "8"], "chunk=4, not 8"),
    ]
    for change, message in cases:
        args = list(base)
        i = args.index(change[0]) if change[0] in args else None
        if i is None:
            args += change
        else:
            args[i + 1] = change[1]
        rc = main(["montecarlo", *args, "--gains", str(gains_file), "--out", str(out), "--resume"])
        assert rc == 2, change
        assert message in capsys.readouterr().err, change
    # other gains (x64 run: the CLI's --x64 flag is part of the run too)
    other = tmp_path / "other.json"
    save_gains(other, ag.Gains(K_pid=np.asarray(gains.K_pid) * 1.01, K_ts=gains.K_ts))
    assert main(["montecarlo", *ARGS, "--gains", str(other), "--out", str(out), "--resume"]) == 2
    assert "--gains" in capsys.readouterr().err
    assert sorted(p.name for p in (out / "chunks").iterdir()) == before  # nothing touched
    # nothing to resume: an empty directory, or a finished run
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["montecarlo", *ARGS, "--out", str(empty), "--resume"]) == 2
    assert "holds no unfinished run" in capsys.readouterr().err


def test_refused_resume_leaves_a_running_directory_alone(tmp_path, gains_file, capsys):
    """A new run into the directory of an unfinished one needs --force (or --resume)."""
    out = tmp_path / "mc"
    (out / "chunks").mkdir(parents=True)
    (out / "chunks" / "manifest.json").write_text("{}")
    assert main(["montecarlo", *ARGS, "--gains", str(gains_file), "--out", str(out)]) == 2
    assert "exists and is not empty" in capsys.readouterr().err
    assert (out / "chunks" / "manifest.json").read_text() == "{}"


def _cli(*args, env_extra=None):
    # one device; conftest's compile flags without its four devices
    flags = os.environ.get("AGRIUAV_TEST_XLA_FLAGS", "").split()
    flags = [f for f in flags if "device_count" not in f]
    flags = ["--xla_force_host_platform_device_count=1", *flags]
    env = {**os.environ, "XLA_FLAGS": " ".join(flags)}
    env.update(env_extra or {})
    cmd = [sys.executable, "-m", "agriuav_jax.cli", "montecarlo", *args]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def test_kill_9_then_resume_equals_uninterrupted(tmp_path, gains_file, uninterrupted):
    out = tmp_path / "mc"
    # chunks of 4 on one device, float64 as the in-process reference run (conftest's x64)
    args = [*ARGS, "--x64", "--gains", str(gains_file), "--out", str(out)]
    proc = _cli(*args)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / "chunks").exists() and any((out / "chunks").glob("*.npz")):
            break
        time.sleep(0.01)
    assert proc.poll() is None, proc.communicate()[1].decode()[-2000:]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "summary.json").exists()
    done = sorted(p.name for p in (out / "chunks").glob("*.npz"))
    assert 1 <= len(done) < 12
    res = _cli(*args, "--resume")
    stdout, err = res.communicate(timeout=300)
    assert res.returncode == 0, err.decode()[-2000:]
    assert f"resuming: {4 * len(done)} of 48 rollouts already done" in stdout.decode()
    # the reference ran with --x64 unset but under conftest's float64: compare the numbers
    a = json.loads((uninterrupted / "summary.json").read_text())
    b = json.loads((out / "summary.json").read_text())
    assert b.pop("x64") is True and a.pop("x64") is False
    assert a == b
    assert (uninterrupted / "profiles.csv").read_bytes() == (out / "profiles.csv").read_bytes()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_equal_one(tmp_path, gains_file, uninterrupted):
    """Two processes on localhost, one CPU device each, gloo collectives: process 0 writes
    the same summary and profiles as a single-process run; process 1 writes nothing."""
    out = tmp_path / "mc2"
    coord = f"127.0.0.1:{_free_port()}"
    common = [*ARGS, "--x64", "--gains", str(gains_file), "--out", str(out)]
    procs = [
        _cli(*common, "--coordinator", coord, "--num-processes", "2", "--process-id", str(i))
        for i in (0, 1)
    ]
    errs = []
    for p in procs:
        _, err = p.communicate(timeout=300)
        errs.append(err.decode())
    assert [p.returncode for p in procs] == [0, 0], [e[-2000:] for e in errs]
    run = json.loads((out / "run.json").read_text())
    assert run["processes"] == 2 and run["devices"] == 2
    a = json.loads((uninterrupted / "summary.json").read_text())
    b = json.loads((out / "summary.json").read_text())
    assert b.pop("x64") is True and a.pop("x64") is False
    assert a == b
    assert (uninterrupted / "profiles.csv").read_bytes() == (out / "profiles.csv").read_bytes()
    assert "wrote" not in errs[1]


def test_partial_distributed_arguments_are_refused(tmp_path, capsys):
    out = tmp_path / "mc"
    rc = main(["montecarlo", *ARGS, "--coordinator", "127.0.0.1:1234", "--out", str(out)])
    assert rc == 2
    assert "go together" in capsys.readouterr().err
    rc = main(
        [
            "montecarlo",
            *ARGS,
            "--coordinator",
            "localhost",
            "--num-processes",
            "2",
            "--process-id",
            "0",
            "--out",
            str(out),
        ]
    )
    assert rc == 2 and "HOST:PORT" in capsys.readouterr().err
    rc = main(
        [
            "montecarlo",
            *ARGS,
            "--coordinator",
            "localhost:1234",
            "--num-processes",
            "2",
            "--process-id",
            "2",
            "--out",
            str(out),
        ]
    )
    assert rc == 2 and "--process-id must lie in [0, 1]" in capsys.readouterr().err
    assert not out.exists()
