"""The compiled programs a command keeps for the next run: JAX's persistent compilation
cache in the user's cache folder.

A command's programs (the closed loop a certificate linearises, a rollout, a tuner's loss)
take most of a cold run to compile: ``agriuav certify`` of a sprayer set on 9 masses spends
about two of its three minutes compiling (docs/performance.md, "The commands' compile
cache"). The same command on the same controller, vehicle and conditions compiles the same
programs, so the second run reads them from disk instead (JAX's cache is keyed by the
program and the jaxlib, so a changed program or an upgraded jaxlib compiles afresh).

Where: ``$AGRIUAV_CACHE_DIR``, else ``$XDG_CACHE_HOME/agriuav-jax/xla``, else
``~/.cache/agriuav-jax/xla``. ``AGRIUAV_CACHE_DIR=off`` turns it off; a cache the user gave
JAX (``JAX_COMPILATION_CACHE_DIR``) wins. Programs that compile in under a second are not
kept (JAX's default), and a folder that cannot be made leaves the run uncached.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["cache_dir", "use_compile_cache"]


def cache_dir() -> Path | None:
    """The folder the commands keep compiled programs in, or None (turned off)."""
    given = os.environ.get("AGRIUAV_CACHE_DIR")
    if given is not None:
        return None if given.strip().lower() in ("", "off", "0", "none") else Path(given)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "agriuav-jax" / "xla"


def use_compile_cache() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`cache_dir` unless the user gave
    JAX one (or turned ours off); **returns** the folder in use, or None."""
    import jax

    if os.environ.get("JAX_COMPILATION_CACHE_DIR") or jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir or os.environ["JAX_COMPILATION_CACHE_DIR"])
    path = cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: run uncached rather than fail
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    return path
