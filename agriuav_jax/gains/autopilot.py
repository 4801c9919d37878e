"""Parameter files a real autopilot loads: QGroundControl's ``.params`` format for PX4
(docs/controllers.md, "Parameters a real autopilot loads").

A file is text, one parameter per line, tab-separated ``vehicle-id component-id NAME VALUE
TYPE`` (TYPE 9: MAVLink's ``MAV_PARAM_TYPE_REAL32``; 6, ``INT32``, for ``MPC_USE_HTE``),
comment lines starting with ``#``; it
is what QGroundControl's *Parameters → Tools → Save to file* writes and *Load from file*
reads. The ``px4`` controller's parameters are PX4's by name and unit
(:mod:`agriuav_jax.flight.px4`), so writing one is a rename-free dump; values are written
with Python's shortest round-trip repr, so reading back gives the same float64 numbers.
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path

from ..flight.px4 import INT_PARAMS, PX4_RANGES, Px4Gains, check_range, from_values, resolved
from ..io import atomic_write, read_text_file, user_file
from ..model.params import UAVParams

__all__ = ["write_px4_params", "read_px4_params", "px4_params_text"]

_REAL32 = 9  # MAV_PARAM_TYPE_REAL32
_INT32 = 6  # MAV_PARAM_TYPE_INT32


def px4_params_text(gains: Px4Gains, uav: UAVParams = UAVParams(), *, where: str = "gains") -> str:
    """The ``.params`` text of ``gains`` (every ``px4`` parameter, the hover thrust resolved
    for ``uav``); ``ValueError`` naming a parameter outside PX4's documented range."""
    values = resolved(gains, uav)
    for name, v in values.items():
        check_range(name, v, where)
    out = io.StringIO()
    out.write("# Onboard parameters for Vehicle 1\n#\n# Stack: PX4 Pro\n")
    out.write("# Vehicle: Multi-Rotor\n# Written by agriuav export-params (agriuav-jax)\n#\n")
    out.write("# Vehicle-Id Component-Id Name Value Type\n")
    for name in sorted(values):
        kind = _INT32 if name in INT_PARAMS else _REAL32
        out.write(f"1\t1\t{name}\t{values[name]!r}\t{kind}\n")
    return out.getvalue()


def write_px4_params(path: str | os.PathLike, gains: Px4Gains, uav: UAVParams = UAVParams()):
    """Write :func:`px4_params_text` to ``path`` atomically (a temporary file renamed)."""
    text = px4_params_text(gains, uav).encode("utf-8")
    atomic_write(path, lambda f: f.write(text))


@user_file("parameter file")
def read_px4_params(path: str | os.PathLike) -> Px4Gains:
    """The ``px4`` parameters of a ``.params`` file. **Raises:** ``ValueError`` naming the
    line and the parameter for a malformed line, a vehicle or component id that is not
    MAVLink's (an integer 1–255), an unknown or repeated name, a type other than REAL32, a
    non-number, or a value outside PX4's documented range. A leading UTF-8 byte-order mark
    (Windows editors) is dropped."""
    path = Path(path)
    text = read_text_file(path, "parameter file")
    values: dict[str, float] = {}
    for n, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        where = f"parameter file {path}, line {n}"
        parts = line.split()
        if len(parts) != 5:
            raise ValueError(
                f"{where}: expected 'vehicle-id component-id NAME VALUE TYPE', got {line!r}"
            )
        sys_id, comp_id, name, value, kind = parts
        for label, ident in (("vehicle id", sys_id), ("component id", comp_id)):
            if not (ident.isdigit() and 1 <= int(ident) <= 255):  # MAVLink's ids
                raise ValueError(f"{where}: the {label} must be an integer 1-255, got {ident!r}")
        if name not in PX4_RANGES:
            raise ValueError(
                f"{where}: {name} is not a parameter of controller 'px4' (its parameters: "
                f"{', '.join(sorted(PX4_RANGES))})"
            )
        if name in values:
            raise ValueError(f"{where}: {name} is given twice")
        want = _INT32 if name in INT_PARAMS else _REAL32
        if kind != str(want):
            label = "INT32" if want == _INT32 else "REAL32"
            raise ValueError(f"{where}: {name} has type {kind}, expected {want} ({label})")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"{where}: {name} = {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"{where}: {name} = {value!r} is not finite")
        check_range(name, v, where)
        values[name] = v
    if not values:
        raise ValueError(f"parameter file {path}: no parameters (is it a .params file?)")
    return from_values(values, f"parameter file {path}")
