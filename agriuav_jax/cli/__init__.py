"""Command-line interface: ``agriuav COMMAND``, one module per command.

Every command validates its input before any work and exits with status 2 and a message
naming the field on bad input; outputs are written to a temporary directory and renamed
into place when complete. Each module has ``add_parser(sub)`` (its arguments) and
``run(args) -> int`` (its work); ``_common`` holds what they share.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..io import in_own_words, release_outputs
from . import (
    certify,
    export_params,
    falsify,
    montecarlo,
    plan,
    recertify,
    reproduce,
    simulate,
    spray,
    synthesize,
    tune,
)
from ._cache import use_compile_cache
from ._common import flag_names, sim_config_of

__all__ = ["main", "build_parser", "COMMANDS"]

#: The sub-commands in the order ``agriuav --help`` lists them.
_MODULES = (
    synthesize,
    simulate,
    reproduce,
    montecarlo,
    certify,
    recertify,
    falsify,
    tune,
    spray,
    plan,
    export_params,
)

#: name -> ``run(args) -> int``.
COMMANDS = {m.__name__.rsplit(".", 1)[-1].replace("_", "-"): m.run for m in _MODULES}


def build_parser() -> argparse.ArgumentParser:
    """The ``agriuav`` argument parser (one sub-command per task)."""
    p = argparse.ArgumentParser(
        prog="agriuav",
        description="Differentiable simulator of a load-carrying agricultural UAV: T-S fuzzy "
        "PDC attitude control with LMI gains and a PID position loop (SI units throughout).",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for m in _MODULES:
        m.add_parser(sub)
    return p


def _kept(args) -> str:
    """What a stopped ``montecarlo``, ``spray --n`` or ``tune`` leaves to resume from ("" for
    none)."""
    out = getattr(args, "out", None)
    if out is None:
        return ""
    if args.command == "montecarlo" or (
        args.command == "spray" and getattr(args, "n", None) and (Path(out) / "chunks").exists()
    ):
        return f"finished chunks are in {out}/chunks (--resume finishes)"
    if args.command == "tune" and (Path(out) / "checkpoint.npz").exists():
        return f"the last complete checkpoint is {out}/checkpoint.npz (--resume continues)"
    return ""


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``agriuav`` console script. Returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if (
        args.command in ("montecarlo", "tune")
        or getattr(args, "n", None)
        and args.command == "spray"
    ):
        from ..ensemble.montecarlo import use_every_cpu_core

        use_every_cpu_core()
    import matplotlib

    matplotlib.use("Agg")  # files only: no display needed
    use_compile_cache()  # the next run of the same programs reads them from disk
    try:
        if hasattr(args, "T"):
            sim_config_of(args)  # validate T, dt, save_every before any work
        return COMMANDS[args.command](args)
    except ValueError as exc:  # bad input, infeasible LMI, failed certificate
        exc = in_own_words(exc, flag_names())  # the library's names said as the flags
        print(f"agriuav {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file system failure that no check foresaw (disk full ...)
        where = f" ({exc.filename})" if exc.filename else ""
        kept = _kept(args)
        kept = f"; {kept}" if kept else ""
        print(f"agriuav {args.command}: error: {exc.strerror or exc}{where}{kept}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        msg = f"interrupted; {_kept(args) or 'nothing was written'}"
        print(f"agriuav {args.command}: {msg}", file=sys.stderr)
        return 130
    finally:
        release_outputs()  # the --out this command claimed (agriuav_jax.io.claim_output)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
