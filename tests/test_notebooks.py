"""The notebooks run top to bottom (short horizons) and are saved with their outputs."""

import importlib.util
import json
from pathlib import Path

import pytest

NOTEBOOKS = sorted((Path(__file__).parents[1] / "notebooks").glob("*.ipynb"))


def _runner():
    spec = importlib.util.spec_from_file_location(
        "run_notebooks", Path(__file__).parents[1] / "notebooks" / "run_notebooks.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_runs_short(path):
    nb = _runner().execute(path, short=True, timeout=300)
    errors = [
        o
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if o.get("output_type") == "error"
    ]
    assert not errors


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.name)
def test_notebook_is_saved_with_outputs(path):
    cells = [c for c in json.loads(path.read_text())["cells"] if c["cell_type"] == "code"]
    assert cells and all(c.get("outputs") for c in cells), "re-run: make notebooks"
    assert any("image/png" in o.get("data", {}) for c in cells for o in c["outputs"])


def test_there_is_a_paper_notebook():
    assert any(p.name == "01_paper_scenarios.ipynb" for p in NOTEBOOKS)
