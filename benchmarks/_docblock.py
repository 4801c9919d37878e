"""What every benchmark shares: its argument parser (description from its docstring, and
``--no-doc``), and the rewrite of one measured block of a Markdown file in place (between
HTML-comment markers)."""

from __future__ import annotations

import argparse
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


def bench_parser(doc: str) -> argparse.ArgumentParser:
    """The argument parser a benchmark starts from: its module docstring ``doc`` as the
    help's description (verbatim: the usage lines in it keep their layout) and ``--no-doc``
    (print the figures only; leave ``docs/`` alone). The benchmark adds its own options."""
    ap = argparse.ArgumentParser(
        description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--no-doc", action="store_true", help="print only; leave the docs alone")
    return ap


def publish(args, lines: list[str], path: Path, name: str, title: str | None = None) -> str:
    """Print a benchmark's result ``lines`` (joined, with a final newline) and, unless
    ``args.no_doc``, write them as block ``name`` of the Markdown file ``path`` (under
    ``title`` when the block is new). **Returns:** the text."""
    text = "\n".join(lines)
    if not text.endswith("\n"):
        text += "\n"
    print(text)
    if not args.no_doc:
        write_block(path, name, text, title)
    return text
