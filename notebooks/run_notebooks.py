"""Execute the notebooks with nbclient; optionally save them with their outputs.

Usage::

    python notebooks/run_notebooks.py [--save] [--short] [NOTEBOOK ...]

``--short`` sets ``AGRIUAV_NB_SHORT=1``, which the notebooks read to shorten their horizons
and batches (the tests use it to stay under a minute). ``--save`` writes the executed
notebook back in place, atomically.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent


def execute(path: Path, short: bool, timeout: int = 600) -> nbformat.NotebookNode:
    """Run every cell of ``path`` in a fresh kernel (cwd = the notebooks folder)."""
    nb = nbformat.read(path, as_version=4)
    env_before = os.environ.get("AGRIUAV_NB_SHORT")
    os.environ["AGRIUAV_NB_SHORT"] = "1" if short else "0"
    try:
        NotebookClient(
            nb,
            timeout=timeout,
            kernel_name="python3",
            resources={"metadata": {"path": str(path.parent)}},
        ).execute()
    finally:
        if env_before is None:
            os.environ.pop("AGRIUAV_NB_SHORT", None)
        else:
            os.environ["AGRIUAV_NB_SHORT"] = env_before
    return nb


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("notebooks", nargs="*", type=Path, help="default: every notebooks/*.ipynb")
    ap.add_argument("--save", action="store_true", help="write outputs back into the notebook")
    ap.add_argument("--short", action="store_true", help="short horizons (AGRIUAV_NB_SHORT=1)")
    args = ap.parse_args(argv)
    paths = args.notebooks or sorted(HERE.glob("*.ipynb"))
    for path in paths:
        nb = execute(path, args.short)
        print(f"ran {path}")
        if args.save:
            fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".ipynb.tmp")
            with os.fdopen(fd, "w") as f:
                nbformat.write(nb, f)
            os.chmod(tmp, 0o644)
            os.replace(tmp, path)
            print(f"saved {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
