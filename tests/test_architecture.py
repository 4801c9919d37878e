"""The architecture as checks: imports point one way (import-linter's contract in
``pyproject.toml``), and no function is longer than a reader can hold (docs/architecture.md).
"""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "agriuav_jax"
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")  # the dev extra's import-linter

#: The longest function body the package may hold [lines, decorators to last line].
MAX_FUNCTION_LINES = 120


def _lint(cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(LINT_IMPORTS), "--config", str(cwd / "pyproject.toml"), "--no-cache"],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_import_contract_is_kept():
    """Every contract of pyproject.toml holds on the package as it is."""
    out = _lint(ROOT)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert "0 broken" in out.stdout


@pytest.mark.parametrize(
    ("module", "line", "broken"),
    [
        # a function-level import from the basement to the CLI: the cycle a lazy import hides
        (
            "io/files.py",
            "def _probe():\n    from .. import cli\n",
            "agriuav_jax.io is not allowed to import",
        ),
        # one controller reaching into another
        ("flight/se3.py", "from . import px4\n", "Controllers do not import one another"),
        # a module in no layer
        ("newcomer.py", "", "agriuav_jax.newcomer"),
        # a floor of a folder reaching up: the dose map importing the sortie that lays it
        ("mission/dose.py", "from . import spraying\n", "agriuav_jax.mission.dose is not allowed"),
        # the plant reaching into the flight software
        ("model/dynamics.py", "from ..flight import laws\n", "agriuav_jax.model is not allowed"),
    ],
)
def test_import_contract_catches_a_violation(tmp_path, module, line, broken):
    """The checker is not vacuous: a copy of the package with one wrong import fails it."""
    shutil.copytree(PACKAGE, tmp_path / "agriuav_jax", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    target = tmp_path / "agriuav_jax" / module
    target.write_text((target.read_text() if target.exists() else '"""New."""\n') + line)
    out = _lint(tmp_path)
    assert out.returncode != 0, out.stdout[-3000:]
    text = " ".join(out.stdout.split())
    assert "BROKEN" in text and " ".join(broken.split()) in text, text[-3000:]


def test_the_package_root_holds_folders_only():
    """``agriuav_jax/`` is its face (``__init__``), ``__main__`` and the folders of its layers
    (docs/architecture.md): a new module goes into the folder of its layer, and every folder
    is a layer of the contract."""
    files = sorted(p.name for p in PACKAGE.glob("*.py"))
    assert files == ["__init__.py", "__main__.py"], files
    folders = sorted(p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists())
    text = (ROOT / "pyproject.toml").read_text()
    layers = text[text.index("layers = [") : text.index("]", text.index("layers = ["))]
    named = sorted(w for ln in layers.split("\n")[1:] for w in ln.strip(' ",').split(" | ") if w)
    assert folders == sorted(n for n in named if n != "__main__"), (folders, named)


#: The public face (docs/architecture.md, "The public face"): a change here is a change of API.
PUBLIC = {
    "rollouts": "simulate simulate_batch initial_state SimConfig Solution Metrics MetricsConfig "
    "metrics_to_dict",
    "plant": "UAVParams Vehicle load_vehicle MassProfile SCENARIOS scenario stack_profiles "
    "load_mass_profile FamilyConfig sample_profiles Helix Hover Lawnmower TRAJECTORIES "
    "make_reference",
    "field": "Conditions IDEAL load_conditions conditions_from_dict conditions_to_dict sample_wind",
    "controllers": "CONTROLLERS Controller get_controller controller_of ControllerConfig Gains "
    "AdaptiveGains SE3Gains LQRGains Px4Gains IndiGains MassEstimatorParams",
    "design": "synthesize Certificate LMIError certify Requirements tune load_gains save_gains",
    "ensembles": "monte_carlo MonteCarloResult run_campaign Campaign fly_field FieldMission "
    "run_spray_campaign SprayCampaign",
}


def test_the_public_face_is_what_the_docs_list():
    import agriuav_jax as ag

    want = sorted(n for names in PUBLIC.values() for n in names.split())
    assert sorted(ag.__all__) == want
    public = sorted(n for n in vars(ag) if not n.startswith("_"))
    # besides __all__, only the layers' folders (submodules imported on the way)
    extra = set(public) - set(want)
    assert all((PACKAGE / n / "__init__.py").exists() for n in extra), extra
    # every controller of the registry has its parameter type in the face
    face = [getattr(ag, n) for n in want]
    assert all(any(c.params_type is x for x in face) for c in ag.CONTROLLERS.values())
    # certify, synthesize and tune are functions, not modules
    assert all(callable(getattr(ag, n)) for n in ("certify", "synthesize", "tune", "simulate"))


def long_functions(root: Path = PACKAGE, limit: int = MAX_FUNCTION_LINES) -> list[str]:
    """``path:line name (n lines)`` of every function in ``root`` longer than ``limit``."""
    out = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                first = min([node.lineno] + [d.lineno for d in node.decorator_list])
                n = node.end_lineno - first + 1
                if n > limit:
                    out.append(f"{path.relative_to(root.parent)}:{node.lineno} {node.name} ({n})")
    return out


def test_no_function_longer_than_a_reader_can_hold():
    assert long_functions() == []


def test_long_function_rule_is_not_vacuous(tmp_path):
    body = "".join(f"    x{i} = {i}\n" for i in range(MAX_FUNCTION_LINES))
    (tmp_path / "m.py").write_text(f"def short():\n    return 1\n\n\ndef long():\n{body}")
    assert long_functions(tmp_path) == [f"{tmp_path.name}/m.py:5 long ({MAX_FUNCTION_LINES + 1})"]


def test_the_step_reads_as_a_short_pipeline():
    """``make_stepper``'s step is a few lines that call the stages of
    ``agriuav_jax/sim/pipeline/`` in order, not a function holding their work."""
    tree = ast.parse((PACKAGE / "sim" / "rollout.py").read_text())
    maker = next(n for n in ast.walk(tree) if getattr(n, "name", None) == "make_stepper")
    step = next(n for n in ast.walk(maker) if getattr(n, "name", None) == "step")
    assert step.end_lineno - step.lineno + 1 <= 60
    nodes = [
        n
        for n in ast.walk(step)
        if isinstance(n, ast.Call)
        and isinstance(n.func, ast.Attribute)
        and isinstance(n.func.value, ast.Name)
    ]
    nodes.sort(key=lambda n: (n.lineno, n.col_offset))
    calls = [f"{n.func.value.id}.{n.func.attr}" for n in nodes]
    order = ["environment.step", "flight.step", "record.accumulate", "actuators.ode"]
    order += ["plant.advance", "record.judge"]
    assert [c for c in calls if c in order] == order, calls
