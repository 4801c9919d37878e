"""The file basement: reading input files and writing results, atomically, without pickle.

Every writer goes to a temporary path beside the target and renames it when complete, so
an interrupted run leaves either the old result or the new one, never half of one. Every
reader turns a missing, unreadable, binary or malformed file into a ``ValueError`` naming
what the file is and its path; :func:`as_number` is what a number in a user's file must be,
and :func:`user_file` wraps each loader so that nothing a file holds reaches the user as a
traceback. An output directory is claimed by one process at a time (:func:`claim_output`).

This module imports nothing of the package: it is the lowest layer (``pyproject.toml``'s
import-linter contract), below everything that reads or writes files. The loader of gains
and parameter files, which must know the controllers and vehicles, is
:mod:`agriuav_jax.gains.files`, above them.
"""

from __future__ import annotations

import atexit
import contextlib
import csv
import functools
import io
import json
import math
import numbers
import os
import shutil
import socket
import tempfile
import tomllib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

__all__ = [
    "atomic_write",
    "write_json",
    "write_npz",
    "write_npy",
    "check_output_dir",
    "check_output_file",
    "claim_output",
    "release_outputs",
    "as_number",
    "as_numbers",
    "short_repr",
    "user_file",
    "read_text_file",
    "check_input_file",
    "MAX_INPUT_BYTES",
    "read_json",
    "read_tables",
    "load_settings",
    "write_csv",
    "output_dir",
]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike, write) -> None:
    """Call ``write(f)`` on a binary file beside ``path`` and rename it to ``path`` when it
    returns: an interrupted write leaves the old file (or none), never half of a new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; results are for sharing
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _finite(obj):
    """Replace non-finite floats by None so the JSON stays standard."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def write_json(path: str | os.PathLike, obj) -> None:
    """Write ``obj`` as indented, standard JSON (non-finite floats become null), atomically."""
    text = json.dumps(_finite(obj), indent=2, allow_nan=False) + "\n"
    atomic_write(Path(path), lambda f: f.write(text.encode()))


def write_npz(path: str | os.PathLike, **arrays) -> None:
    """Write plain numeric arrays to an ``.npz`` atomically (readable without pickle)."""
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    atomic_write(Path(path), lambda f: np.savez(f, **arrays))


def write_npy(path: str | os.PathLike, array) -> None:
    """Write one array to a ``.npy`` atomically (memory-mappable with ``np.load(mmap_mode=)``)."""
    arr = np.ascontiguousarray(np.asarray(array))
    atomic_write(Path(path), lambda f: np.save(f, arr, allow_pickle=False))


def write_csv(path: str | os.PathLike, header: list[str], rows) -> None:
    """Write a CSV (header + rows of str/int/float/bool/None) atomically, row by row.

    ``rows`` may be any iterable (a generator streams: memory does not grow with its length).
    Floats are written with 9 significant digits (exact for float32), ``None`` as empty.
    """

    def cell(v) -> str:
        if v is None:
            return ""
        if isinstance(v, bool | np.bool_):
            return "true" if v else "false"
        if isinstance(v, float | np.floating):
            return f"{float(v):.9g}"
        return str(v)

    def write(f):
        text = io.TextIOWrapper(f, encoding="utf-8", newline="")
        w = csv.writer(text, lineterminator="\n")
        w.writerow(header)
        for row in rows:
            w.writerow([cell(v) for v in row])
        text.flush()
        text.detach()

    atomic_write(Path(path), write)


def as_number(value, where: str) -> float:
    """``value`` of a user's file as a finite float; ``ValueError`` naming ``where`` unless
    it is a real number (``int``, ``float``, a NumPy scalar; a string or a boolean is not)
    that is finite and within a float's range (an integer of 400 digits is not)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{where} must be a number, got {short_repr(value)}")
    try:
        v = float(value)
    except OverflowError:
        digits = len(str(abs(value)))
        raise ValueError(
            f"{where} must be a number within a float's range (|x| < 1.8e308), got an "
            f"integer of {digits} digits"
        ) from None
    if not math.isfinite(v):
        raise ValueError(f"{where} must be finite, got {value!r}")
    return v


def as_numbers(values, where: str) -> list[float]:
    """A flat list of :func:`as_number`; ``ValueError`` naming ``where`` (and the index)
    unless ``values`` is a list of numbers."""
    if not isinstance(values, list):
        raise ValueError(f"{where} must be a list of numbers, got {short_repr(values)}")
    return [as_number(v, f"{where}[{i}]") for i, v in enumerate(values)]


def short_repr(value) -> str:
    """``repr(value)``, cut to 60 characters (a user's 400-digit number or long table)."""
    text = repr(value) if not isinstance(value, int) or abs(value) < 10**60 else "a long integer"
    return text if len(text) <= 60 else text[:57] + "..."


def user_file(what: str):
    """Decorator of a loader whose first argument is a user's file: a ``TypeError``,
    ``OverflowError`` or ``RecursionError`` its checks did not foresee (a table where a
    number belongs, a number a float cannot hold, a nesting too deep) becomes a
    ``ValueError`` naming ``what`` and the file, which the CLI turns into exit 2. Wraps the
    loaders only: a bug in the simulator keeps its traceback."""

    def wrap(load):
        @functools.wraps(load)
        def checked(path, *args, **kwargs):
            try:
                return load(path, *args, **kwargs)
            except (TypeError, OverflowError, RecursionError) as exc:
                raise ValueError(
                    f"{what} {path}: cannot be read ({type(exc).__name__}: {short_repr(str(exc))})"
                ) from exc

        return checked

    return wrap


#: The largest input file read [bytes] (64 MiB: a plan of 100 000 items is under 40 MiB).
MAX_INPUT_BYTES = 64 * 2**20


def check_input_file(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a ``Path``, or a ``ValueError`` naming ``what`` and the path unless it is
    a regular file (not a device such as ``/dev/zero``, a pipe or a directory) of at most
    :data:`MAX_INPUT_BYTES`; links are followed."""
    import stat

    path = Path(path)
    try:
        st = path.stat()
    except FileNotFoundError:
        raise ValueError(f"{what} {path} does not exist") from None
    except OSError as exc:
        raise ValueError(f"{what} {path} cannot be read: {exc.strerror}") from None
    if stat.S_ISDIR(st.st_mode):
        raise ValueError(f"{what} {path} is a directory, not a file")
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{what} {path} is not a regular file (a device, a pipe or a socket)")
    if st.st_size > MAX_INPUT_BYTES:
        raise ValueError(
            f"{what} {path} is {st.st_size / 2**20:.1f} MiB, over the {MAX_INPUT_BYTES // 2**20} "
            "MiB an input file may be"
        )
    return path


def read_text_file(path: str | os.PathLike, what: str) -> str:
    """The UTF-8 text of an input file ``path``, or a ``ValueError`` naming ``what`` and the
    path when it is missing, a directory, not a regular file, over
    :data:`MAX_INPUT_BYTES`, unreadable or not text (a binary file)."""
    path = check_input_file(path, what)
    try:
        # utf-8-sig: a leading byte-order mark (as Windows editors save UTF-8) is dropped
        with open(path, "rb") as f:
            data = f.read(MAX_INPUT_BYTES + 1)
        if len(data) > MAX_INPUT_BYTES:  # grown since it was looked at
            raise ValueError(f"{what} {path} is over the {MAX_INPUT_BYTES // 2**20} MiB an input "
                             "file may be")  # fmt: skip
        return data.decode("utf-8-sig")
    except FileNotFoundError:
        raise ValueError(f"{what} {path} does not exist") from None
    except IsADirectoryError:
        raise ValueError(f"{what} {path} is a directory, not a file") from None
    except UnicodeDecodeError as exc:
        raise ValueError(
            f"{what} {path} is not a text file (byte {exc.start} is not UTF-8)"
        ) from None
    except OSError as exc:
        raise ValueError(f"{what} {path} cannot be read: {exc.strerror}") from None


def read_tables(path: str | os.PathLike, what: str, presets) -> dict:
    """The tables of a settings file (a conditions or a vehicle file): TOML, or JSON for a
    ``.json`` path. ``ValueError`` naming ``what`` and the path when it is missing (nor one
    of ``presets``), unreadable, malformed or not a table of tables."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"{what} {path} does not exist (nor is it a preset: {', '.join(presets)})")
    text = read_text_file(path, what)
    if path.suffix == ".json":
        try:
            raw = json.loads(text, object_pairs_hook=_unique_keys)
        except json.JSONDecodeError as exc:
            raise ValueError(f"{what} {path} is not valid JSON: {exc}") from None
        except _DuplicateKey as exc:
            raise ValueError(f"{what} {path}: {exc}") from None
    else:
        try:
            raw = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{what} {path} is not valid TOML: {exc}") from None
    if not isinstance(raw, dict):
        raise ValueError(f"{what} {path}: expected a JSON object of tables")
    return raw


@user_file("settings file")
def load_settings(name_or_path, kind: type, presets, from_dict, what: str):
    """``name_or_path`` as a ``kind`` (returned as is), a preset name (``from_dict({"preset":
    name})``) or a file of tables (:func:`read_tables`) read by ``from_dict``, its
    ``ValueError`` prefixed with the path: what conditions and vehicle files share."""
    if isinstance(name_or_path, kind):
        return name_or_path
    if isinstance(name_or_path, str) and name_or_path in presets:
        return from_dict({"preset": name_or_path})
    path = Path(name_or_path)
    raw = read_tables(path, what, presets)
    try:
        return from_dict(raw)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def read_json(path: str | os.PathLike, what: str):
    """Parsed JSON of ``path``; ``ValueError`` naming ``what`` and the path when it is
    missing, a directory, binary, truncated or otherwise malformed."""
    path = Path(path)
    text = read_text_file(path, what)
    try:
        return json.loads(text, object_pairs_hook=_unique_keys)
    except json.JSONDecodeError as exc:
        hint = " (truncated?)" if exc.pos >= len(text.rstrip()) else ""
        raise ValueError(f"{what} {path} is not valid JSON{hint}: {exc}") from None
    except _DuplicateKey as exc:
        raise ValueError(f"{what} {path}: {exc}") from None


class _DuplicateKey(ValueError):
    """A JSON object that holds one key twice (JSON's parsers keep the last silently)."""


def _unique_keys(pairs: list) -> dict:
    """``json``'s ``object_pairs_hook``: the object, or :class:`_DuplicateKey` naming the
    key that appears twice and the object it is in."""
    out = {}
    for key, value in pairs:
        if key in out:
            others = ", ".join(repr(k) for k in list(out)[:4])
            raise _DuplicateKey(
                f"the key {key!r} appears twice in one object (with {others}): JSON keeps the "
                "last one silently, so say which you mean"
            )
        out[key] = value
    return out


def _check_creatable(path: Path, what: str) -> None:
    """``ValueError`` naming ``path`` unless it could be created: its nearest existing
    ancestor is a directory in which a file can really be made (a probe, removed at once:
    permission bits do not stop root, a read-only or virtual file system does)."""
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{what} {path} cannot be created: {parent} is not a directory")
    try:
        probe = tempfile.mkdtemp(prefix=".agriuav-probe-", dir=parent)
    except OSError as exc:
        raise ValueError(
            f"{what} {path} cannot be created or written: {exc.strerror} in {parent}"
        ) from None
    os.rmdir(probe)


def check_output_dir(path: str | os.PathLike, force: bool) -> Path:
    """Refuse an output directory ``path`` before any work: an existing file, a non-empty
    directory (unless ``force``: no accidental overwrite), or a path that cannot be created
    or written. **Raises:** ``ValueError`` naming the path. Creates nothing."""
    path = Path(path)
    what = "output directory"
    if path.exists() and not path.is_dir():
        raise ValueError(f"{what} {path} is an existing file, not a directory")
    if path.is_dir():
        if any(path.iterdir()) and not force:
            raise ValueError(
                f"{what} {path} exists and is not empty (use force=True to replace it)"
            )
        if not os.access(path, os.W_OK | os.X_OK):
            raise ValueError(f"{what} {path} cannot be written")
        _check_creatable(path / "probe", what)
    else:
        _check_creatable(path, what)
    claim_output(path)
    return path


#: The outputs this process has claimed: path -> its lock file (:func:`claim_output`).
_CLAIMED: dict[Path, Path] = {}


def claim_output(path: str | os.PathLike) -> None:
    """Claim output directory ``path`` for this process (two writers, one output): an
    exclusive lock file ``.NAME.lock`` beside it holding this process's id and host, taken
    by :func:`check_output_dir` and held until :func:`release_outputs` (the CLI's end of a
    command) or the process's exit. A stale lock, whose process is gone, is taken over.
    Claims nothing while the parent directory does not exist (nor in a directory it cannot
    write: the output checks name that). Re-entrant. **Raises:** ``ValueError`` naming the
    lock when another running process (of this host, or of another whose processes cannot
    be checked) holds it."""
    path = Path(path).absolute()
    if path in _CLAIMED or not path.parent.is_dir():
        return
    lock = path.parent / f".{path.name}.lock"
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666 & ~_umask())
        except FileExistsError:
            holder = _lock_holder(lock)
            if holder is None:  # stale: its process is gone
                with contextlib.suppress(OSError):
                    left = lock.read_text().split()
                    if left and left[0] != str(os.getpid()):  # said once, on a line of its own
                        import sys

                        by = f"process {left[0]}" + (f" on {left[1]}" if len(left) > 1 else "")
                        print(f"taking over the stale lock {lock}: {by} is gone", file=sys.stderr)
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(lock)
                continue
            raise ValueError(
                f"output directory {path} is being written by {holder} (lock {lock}): wait "
                "for it to finish, or remove the lock if no such run is active"
            ) from None
        except OSError:
            return
        with os.fdopen(fd, "w") as f:
            f.write(f"{os.getpid()} {socket.gethostname()}\n")
        _CLAIMED[path] = lock
        return
    raise ValueError(f"output directory {path}: its lock {lock} keeps coming back")


def _lock_holder(lock: Path) -> str | None:
    """Who holds ``lock`` ("process P on HOST"), or ``None`` when it is stale (its process
    gone, or unreadable)."""
    try:
        pid_text, host = lock.read_text().split()
        pid = int(pid_text)
    except (OSError, ValueError):
        return None
    if host == socket.gethostname():
        if pid == os.getpid():
            return None  # ours, left by an earlier claim of this process
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return None
        except PermissionError:
            pass  # alive, another user's
    return f"process {pid} on {host}"


def release_outputs(path: str | os.PathLike | None = None) -> None:
    """Remove the lock file of output ``path`` (default: of every output) this process
    claimed."""
    only = None if path is None else Path(path).absolute()
    for claimed, lock in list(_CLAIMED.items()):
        if only is not None and claimed != only:
            continue
        with contextlib.suppress(OSError):
            if lock.read_text().split()[0] == str(os.getpid()):
                lock.unlink()
        del _CLAIMED[claimed]


atexit.register(release_outputs)


def check_output_file(path: str | os.PathLike, force: bool = False) -> Path:
    """Refuse an output file ``path`` that is a directory, that exists (unless ``force``)
    or that cannot be created or written. **Raises:** ``ValueError`` naming the path.
    Creates nothing."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"output file {path} is a directory")
    if path.exists() and not force:
        raise ValueError(f"output file {path} exists (use force=True to replace it)")
    _check_creatable(path, "output file")
    return path


@contextlib.contextmanager
def output_dir(path: str | os.PathLike, force: bool = False) -> Iterator[Path]:
    """Yield a temporary directory that replaces ``path`` only when the block completes.

    On any exception (Ctrl-C included) the temporary directory is removed and ``path`` is
    untouched. ``path`` is claimed (:func:`claim_output`) while the block runs and released
    when it ends, however it ends.
    """
    path = check_output_dir(path, force)
    path.parent.mkdir(parents=True, exist_ok=True)
    claim_output(path)  # now that its parent exists
    try:
        yield from _replace_when_complete(path)
    finally:
        release_outputs(path)


def _replace_when_complete(path: Path) -> Iterator[Path]:
    """:func:`output_dir`'s body: the temporary directory, renamed to ``path`` at the end."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if path.exists():
        old = path.with_name(f".{path.name}.old-{os.getpid()}")
        os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, path)
