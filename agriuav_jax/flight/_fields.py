"""Checking a gains file's fields: every controller's ``from_dict`` and ``check`` use these."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..io import as_number

__all__ = ["array_field", "check_keys", "check_shape", "allocation_field"]


def allocation_field():
    """Every parameter class's last field, ``allocation``: ``None`` (the allocation the
    controller's stack uses, :meth:`~agriuav_jax.flight.Controller.allocation_of`) or the
    name of one of :data:`~agriuav_jax.flight.allocation.ALLOCATIONS` that a gains file's
    ``"allocation"`` puts in its place. Static: part of the compiled program."""
    return dataclasses.field(default=None, metadata=dict(static=True))


def array_field(data: dict, key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    """``data[key]`` as a float array of ``shape``; ``ValueError`` naming the field and
    ``where`` when it is missing, not numbers, of another shape or not finite."""
    if key not in data:
        raise ValueError(f"{where}: missing field {key!r} (shape {shape})")
    numbers = _numbers(data[key], f"{where}: field {key!r}")
    try:
        arr = np.asarray(numbers, dtype=float)
    except ValueError:  # ragged nesting
        raise ValueError(f"{where}: field {key!r} must be numbers of shape {shape}") from None
    if arr.shape != shape:
        raise ValueError(f"{where}: field {key!r} must have shape {shape}, got {arr.shape}")
    return arr


def _numbers(value, where: str):
    """Nested lists of finite numbers (:func:`~agriuav_jax.io.as_number`: no strings, no
    booleans, nothing a float cannot hold), their structure kept."""
    if isinstance(value, list | tuple):
        return [_numbers(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if not isinstance(value, int | float | str) and hasattr(value, "__array__"):
        value = np.asarray(value)  # a Python caller's (NumPy or JAX) array
    if isinstance(value, np.ndarray):  # its dtype is checked
        if not (np.issubdtype(value.dtype, np.integer) or np.issubdtype(value.dtype, np.floating)):
            raise ValueError(f"{where} must be numbers, got an array of {value.dtype}")
        if not np.all(np.isfinite(value)):
            raise ValueError(f"{where} has non-finite entries")
        return value
    return as_number(value, where)


def check_keys(data: dict, allowed: set[str], where: str, controller: str) -> None:
    """``ValueError`` naming the first field of ``data`` that ``controller`` does not have."""
    extra = sorted(set(data) - allowed)
    if extra:
        raise ValueError(
            f"{where}: field {extra[0]!r} is not a parameter of controller {controller!r} "
            f"(its fields: {', '.join(sorted(allowed))})"
        )


def check_shape(name: str, value, shape: tuple[int, ...]) -> None:
    """``ValueError`` naming ``name`` unless ``value`` has ``shape``."""
    if np.shape(value) != shape:
        raise ValueError(f"{name} must have shape {shape}, got {np.shape(value)}")


def read_fields(data, names, where: str, kind: str) -> dict:
    """The finite numbers ``data[name]`` for each of ``names`` (an estimator's fields), with
    ``"kind"`` allowed besides; ``ValueError`` naming ``estimator.NAME`` otherwise."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: field 'estimator' must be an object with {sorted(names)}")
    check_keys(data, set(names) | {"kind"}, f"{where}: estimator", f"estimator {kind}")
    return {n: float(array_field(data, n, (), f"{where}: estimator")) for n in names}
