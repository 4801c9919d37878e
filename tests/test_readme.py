"""The README's Python example runs as written (on a shorter horizon)."""

import re
from pathlib import Path


def test_readme_python_example_runs(capsys):
    text = (Path(__file__).parents[1] / "README.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    assert "T=20.0" in code
    exec(compile(code.replace("T=20.0", "T=0.5"), "README.md", "exec"), {})
    out = capsys.readouterr().out
    assert "optimal" in out and "'xyz'" in out
