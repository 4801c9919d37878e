"""Rewrite one measured block of a Markdown file in place (between HTML-comment markers)."""

from __future__ import annotations

import os
import re
from pathlib import Path


def write_block(path: Path, name: str, text: str, title: str | None = None) -> None:
    """Replace the text between ``<!-- name:begin -->`` and ``<!-- name:end -->`` in ``path``
    (appending the block, under ``title`` if given, when the markers are missing); atomic."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    block = f"{begin}\n{text}{end}"
    old = path.read_text() if path.exists() else ""
    if begin in old:
        new = re.sub(re.escape(begin) + ".*?" + re.escape(end), lambda _: block, old, flags=re.S)
    else:
        head = f"\n\n{title}\n\n" if title else "\n\n"
        new = old.rstrip() + head + block + "\n"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(new)
    os.replace(tmp, path)
