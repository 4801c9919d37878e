"""Every file argument of every command, and every output path, refused with exit 2 and the
path named: missing, a directory, binary or truncated inputs; outputs that are existing
files, that cannot be created or cannot be written. Never a traceback, nothing written."""

import json
from pathlib import Path

import pytest

from agriuav_jax.cli import main
from agriuav_jax.gains.files import save_gains

RECIPE = Path(__file__).parents[1] / "tuning" / "paper_robust.toml"
SIM = ["--T", "0.1"]


def _inputs(root: Path, lmi_gains) -> dict[str, Path]:
    """Good and bad input files under ``root``."""
    good_gains = root / "gains.json"
    save_gains(good_gains, *lmi_gains)
    mass = root / "mass.json"
    mass.write_text(json.dumps({"times": [0, 1], "masses": [1.2, 1.2]}))
    (root / "dir").mkdir()
    (root / "binary.bin").write_bytes(b"\x89PNG\r\n\x1a\n\x00\xff\xfe" * 8)
    text = good_gains.read_text()
    (root / "truncated.json").write_text(text[: len(text) // 2])
    toml = RECIPE.read_text()
    (root / "truncated.toml").write_text(toml[: toml.index("=") + 1])
    (root / "file.txt").write_text("a file, not a directory")
    return {"gains": good_gains, "mass": mass}


# (command, the file flag under test, the other arguments that make the command valid)
FILE_ARGS = [
    ("simulate", "--gains", lambda g: ["--scenario", "constant", *SIM]),
    ("simulate", "--mass-file", lambda g: ["--gains", str(g["gains"]), *SIM]),
    ("reproduce", "--gains", lambda g: SIM),
    ("montecarlo", "--gains", lambda g: ["--n", "2", *SIM]),
    ("tune", "--gains", lambda g: ["--config", str(RECIPE)]),
    ("tune", "--config", lambda g: ["--gains", str(g["gains"])]),
    (
        "simulate",
        "--conditions",
        lambda g: ["--scenario", "constant", "--gains", str(g["gains"]), *SIM],
    ),
    ("reproduce", "--conditions", lambda g: ["--gains", str(g["gains"]), *SIM]),
    ("montecarlo", "--conditions", lambda g: ["--n", "2", "--gains", str(g["gains"]), *SIM]),
    ("tune", "--conditions", lambda g: ["--config", str(RECIPE), "--gains", str(g["gains"])]),
    ("certify", "--gains", lambda g: ["--masses", "2"]),
    ("certify", "--conditions", lambda g: ["--gains", str(g["gains"]), "--masses", "2"]),
]
BAD_FILES = [
    ("missing.json", "does not exist"),
    ("dir", "is a directory"),
    ("binary.bin", "is not a text file"),
    ("truncated.json", "not valid JSON (truncated?)"),
]


@pytest.mark.parametrize("bad, message", BAD_FILES, ids=[b for b, _ in BAD_FILES])
@pytest.mark.parametrize(
    "command, flag, others", FILE_ARGS, ids=[f"{c}{f}" for c, f, _ in FILE_ARGS]
)
def test_bad_input_file(tmp_path, capsys, lmi_gains, command, flag, others, bad, message):
    inputs = _inputs(tmp_path, lmi_gains)
    if flag in ("--config", "--conditions") and bad == "truncated.json":
        bad, message = "truncated.toml", "is not valid TOML"
    path = tmp_path / bad
    before = sorted(p.name for p in tmp_path.iterdir())
    out = tmp_path / "out"
    rc = main([command, *others(inputs), flag, str(path), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert str(path) in err and message in err, err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


OUT_ARGS = [
    ("synthesize", lambda g: []),
    ("simulate", lambda g: ["--scenario", "constant", "--gains", str(g["gains"]), *SIM]),
    ("reproduce", lambda g: ["--gains", str(g["gains"]), *SIM]),
    ("montecarlo", lambda g: ["--n", "2", "--gains", str(g["gains"]), *SIM]),
    ("tune", lambda g: ["--config", str(RECIPE), "--gains", str(g["gains"])]),
    ("certify", lambda g: ["--gains", str(g["gains"]), "--masses", "2"]),
]
BAD_OUTS = [
    # an --out that is an existing file (for synthesize, whose --out is a file: a directory)
    (lambda root, cmd: root / ("dir" if cmd == "synthesize" else "file.txt"), "is a"),
    (lambda root, cmd: root / "file.txt" / "sub", "cannot be created"),
    # /proc accepts no new entries, not even from root
    (lambda root, cmd: Path("/proc/agriuav-no-such-dir/out"), "cannot be created or written"),
]


@pytest.mark.parametrize("make_out, message", BAD_OUTS, ids=["existing", "under-file", "proc"])
@pytest.mark.parametrize("command, others", OUT_ARGS, ids=[c for c, _ in OUT_ARGS])
def test_bad_output_path(tmp_path, capsys, lmi_gains, command, others, make_out, message):
    inputs = _inputs(tmp_path, lmi_gains)
    out = make_out(tmp_path, command)
    before = sorted(p.name for p in tmp_path.iterdir())
    content = (tmp_path / "file.txt").read_text()
    rc = main([command, *others(inputs), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert str(out) in err and message in err, err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    assert (tmp_path / "file.txt").read_text() == content
    assert list((tmp_path / "dir").iterdir()) == []
