"""The loader of gains and parameter files: a controller's parameters to and from JSON, and
QGroundControl ``.params`` files for ``px4`` (:mod:`agriuav_jax.gains.autopilot`).

It sits above the controllers (:mod:`agriuav_jax.flight`, whose registry names the
controller of a file) and the vehicles (:mod:`agriuav_jax.model.vehicle`, the airframe a file
was made for), and below everything that loads gains (the simulator's callers, the tuner,
the CLI). The file basement it writes and reads through is :mod:`agriuav_jax.io`.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from ..flight import CONTROLLERS, DEFAULT, controller_of, get_controller
from ..flight.allocation import ALLOCATIONS
from ..io import read_json, user_file, write_json
from ..model.vehicle import PRESETS as VEHICLE_PRESETS
from ..model.vehicle import load_vehicle
from .autopilot import read_px4_params

__all__ = ["GAINS_METADATA", "gains_to_dict", "save_gains", "load_gains", "gains_vehicle"]


#: Keys of a gains file that are not parameters: the controller's name and what tools add.
GAINS_METADATA = ("controller", "certificate", "closed_loop_certificate", "tuning", "vehicle")


def gains_to_dict(gains, certificates: dict | None = None, vehicle=None) -> dict:
    """``{"controller": NAME, <its fields>, "certificate": {...}, "vehicle": {name,
    digest}}`` as nested lists (SI units): for ``paper`` the fields are ``K_pid`` (3×9) and
    ``K_ts`` (8×3×9); every controller's are in ``docs/controllers.md``; ``vehicle``
    (:class:`~agriuav_jax.model.vehicle.Vehicle`, optional) the airframe they were made for."""
    fsw = controller_of(gains)
    out = {"controller": fsw.name, **fsw.to_dict(gains)}
    if getattr(gains, "allocation", None) is not None:  # written only when it overrides
        out["allocation"] = gains.allocation
    if vehicle is not None:
        out["vehicle"] = vehicle.record()
    if certificates is not None:
        out["certificate"] = {
            k: (v.to_dict() if hasattr(v, "to_dict") else v) for k, v in certificates.items()
        }
    return out


def save_gains(
    path: str | os.PathLike, gains, certificates: dict | None = None, vehicle=None
) -> None:
    """Write gains (their certificates, the vehicle they were made for) in the ``agriuav
    synthesize`` JSON format."""
    write_json(path, gains_to_dict(gains, certificates, vehicle))


def gains_vehicle(path: str | os.PathLike) -> dict:
    """``{"name", "digest"}`` of the vehicle a gains file was made for: its ``vehicle``
    field, or the paper's airframe for a file without one (every file written before
    vehicles) and for a ``.params`` file. **Raises:** ``ValueError`` for a malformed
    field, or a preset's name with another airframe's digest."""
    default = load_vehicle("paper").record()
    path = Path(path)
    if path.suffix == ".params":
        return default
    data = read_json(path, "gains file")
    rec = data.get("vehicle", default) if isinstance(data, dict) else default
    if not (
        isinstance(rec, dict)
        and isinstance(rec.get("name"), str)
        and isinstance(rec.get("digest"), str)
    ):
        raise ValueError(f"gains file {path}: field 'vehicle' must be {{name, digest}} strings")
    if rec["name"] in VEHICLE_PRESETS:  # a preset's name is that airframe
        preset = load_vehicle(rec["name"]).digest()
        if rec["digest"] != preset:
            raise ValueError(
                f"gains file {path}: field 'vehicle' names preset {rec['name']!r} but its "
                f"digest {rec['digest']} is not that preset's ({preset})"
            )
    return {"name": rec["name"], "digest": rec["digest"]}


@user_file("gains file")
def load_gains(path: str | os.PathLike):
    """Read a gains JSON file written by :func:`save_gains` (or by hand): the parameters of
    the controller its ``"controller"`` field names (default ``"paper"``, as in every file
    written before the registry), e.g. :class:`~agriuav_jax.flight.laws.Gains`; or a
    QGroundControl ``.params`` file, the ``px4`` controller's parameters
    (:func:`agriuav_jax.gains.autopilot.read_px4_params`). An ``"allocation"`` field (``"clip"``
    or ``"px4"``, docs/controllers.md "Control allocation") replaces the allocation the
    controller's stack uses.

    **Raises:** ``ValueError`` naming the field when the file is not JSON, names an unknown
    controller or allocation, or a field is missing, extra, of the wrong shape, non-finite
    or out of range.
    """
    path = Path(path)
    if path.suffix == ".params":  # a QGroundControl parameter file: px4's parameters
        return read_px4_params(path)
    data = read_json(path, "gains file")
    where = f"gains file {path}"
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected a JSON object with 'K_pid' and 'K_ts'")
    name = data.get("controller", DEFAULT)
    if not isinstance(name, str) or name not in CONTROLLERS:
        raise ValueError(
            f"{where}: field 'controller' = {name!r} is not a registered controller "
            f"({', '.join(sorted(CONTROLLERS))})"
        )
    fields = {k: v for k, v in data.items() if k not in GAINS_METADATA + ("allocation",)}
    gains = get_controller(name).from_dict(fields, where)
    if "allocation" not in data:
        return gains
    allocation = data["allocation"]
    if allocation not in ALLOCATIONS:
        raise ValueError(
            f"{where}: field 'allocation' = {allocation!r} is not an allocation "
            f"({', '.join(ALLOCATIONS)}; absent: the controller's own)"
        )
    return dataclasses.replace(gains, allocation=allocation)
