"""Tuning recipes: TOML files (``tuning/*.toml``) read into validated settings.

Every section and key is checked: an unknown key, a wrong type or an out-of-range value is
refused with a ``ValueError`` that names ``section.key``. The schema, with defaults, is
:data:`SCHEMA`; ``tuning/paper_robust.toml`` is the documented example.

A recipe may start from another: a top-level ``base = "other.toml"`` (a path relative to
the file) takes that recipe's tables and lays this file's keys over them, section by section
and key by key, so a variant names only what it changes (``tuning/px4_field.toml``). The
merged recipe is what is validated, and what a checkpoint's digest covers.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

from ..field.conditions import conditions_from_dict, conditions_to_dict
from ..io import as_number, in_own_words, read_text_file, user_file
from ..model.families import FamilyConfig
from .deposit_task import DepositConfig

__all__ = ["SCHEMA", "load_recipe", "validate_recipe"]

#: section -> key -> (type, default). ``float`` accepts integers too.
SCHEMA: dict[str, dict[str, tuple[type, object]]] = {
    "sim": {"T": (float, 20.0), "dt": (float, 0.001), "trajectory": (str, "helix")},
    "train": {
        "family": (str, "mixed"),
        "batch": (int, 32),
        "steps": (int, 80),
        "seed": (int, 0),
        "curriculum": (list, []),
    },
    "heldout": {
        "family": (str, "mixed"),
        "n": (int, 256),
        "seed": (int, 10_000),
        "eval_every": (int, 10),
        "T": (float, 0.0),  # held-out horizon [s]; 0: the training horizon
    },
    "evaluate": {"n": (int, 1024), "seed": (int, 20_000), "T": (float, 50.0)},
    "loss": {
        "effort_weight": (float, 0.0),
        "premise_weight": (float, 0.0),
        "cvar_alpha": (float, 0.0),
    },
    "params": {
        "mode": (str, "pid9"),
        "tune_ts_scale": (bool, False),
        "ts_axis_scales": (bool, False),
        "tune_estimator": (bool, False),
        "log_bound": (float, 1.6),
    },
    "optimizer": {"learning_rate": (float, 0.05), "clip_norm": (float, 1.0)},
    "run": {"checkpoint_every": (int, 10), "grad_mode": (str, "auto")},
    "baseline": {"popsize": (int, 8), "sigma": (float, 0.3), "budget_multiple": (float, 1.0)},
    # min-max tuning (agriuav_jax.tuning.adversary): starts 0 = off
    "adversary": {
        "family": (str, "ramp"),
        "starts": (int, 0),
        "ascent_steps": (int, 2),
        "weight": (float, 0.5),
        "step": (float, 0.1),
        "seed": (int, 0),
        "airframe_min": (float, 0.0),  # [kg]; 0: the airframe is m̂ (not searched)
    },
    # closed-loop constraints kept at every accepted step (0: off; mass_range [] = [m̂, 3 kg])
    "constraints": {
        "min_decay_rate": (float, 0.0),
        "min_gain_margin_db": (float, 0.0),
        "mass_range": (list, []),
        "n_masses": (int, 5),
        # phase 1: an infeasible seed first climbs into the feasible set (gradient ascent on
        # the smallest slack, tuning.constraints.restore); false: an infeasible seed exits 3
        "restore": (bool, True),
        "restore_target": (float, 0.01),  # smallest slack phase 1 ends at (1/s, or relative)
        # the certificate's common Lyapunov matrix too (a yes/no check at every step)
        "lyapunov": (bool, False),
        # with a payload part that moves: each payload mode's decay at least this fraction
        # of the part's own on a held vehicle; min_decay_rate then binds the other modes
        "min_payload_damping": (float, 0.5),
    },
    # tuning for the deposit of a field's sorties (agriuav_jax.tuning.deposit_task): width and
    # length 0 = off; its keys, defaults and ranges are DepositConfig's (one check)
    "deposit": {f.name: (type(f.default), f.default) for f in dataclasses.fields(DepositConfig)},
}

_CHOICES = {
    ("sim", "trajectory"): ("helix", "hover", "lawnmower"),
    ("train", "family"): ("step", "ramp", "spray", "drop", "mixed"),
    ("heldout", "family"): ("step", "ramp", "spray", "drop", "mixed"),
    ("params", "mode"): ("pid9", "full", "log"),
    ("run", "grad_mode"): ("auto", "reverse", "forward"),
    ("adversary", "family"): ("step", "ramp", "spray", "drop"),
}
_POSITIVE = {
    ("sim", "T"),
    ("sim", "dt"),
    ("train", "batch"),
    ("train", "steps"),
    ("heldout", "n"),
    ("heldout", "eval_every"),
    ("evaluate", "n"),
    ("evaluate", "T"),
    ("params", "log_bound"),
    ("optimizer", "learning_rate"),
    ("optimizer", "clip_norm"),
    ("run", "checkpoint_every"),
    ("baseline", "popsize"),
    ("baseline", "sigma"),
    ("baseline", "budget_multiple"),
}
_NONNEG = {
    ("train", "seed"),
    ("heldout", "seed"),
    ("heldout", "T"),
    ("evaluate", "seed"),
    ("loss", "effort_weight"),
    ("loss", "premise_weight"),
    ("loss", "cvar_alpha"),
    ("constraints", "min_decay_rate"),
    ("constraints", "min_gain_margin_db"),
    ("constraints", "restore_target"),
    ("constraints", "min_payload_damping"),
    ("adversary", "starts"),
    ("adversary", "seed"),
}


def _check_type(where: str, value, kind: type):
    if kind is float:
        return as_number(value, f"recipe: {where}")
    if kind is int and (isinstance(value, bool) or not isinstance(value, int)):
        raise ValueError(f"recipe: {where} must be an integer, got {value!r}")
    if kind is not int and not isinstance(value, kind):
        raise ValueError(f"recipe: {where} must be a {kind.__name__}, got {value!r}")
    return value


def validate_recipe(raw: dict, m_hat: float | None = None) -> dict:
    """A complete recipe (defaults filled in) from a parsed TOML table, for an airframe of
    mass ``m_hat`` [kg] (the bound of ``adversary.airframe_min``; default the paper's).

    **Raises:** ``ValueError`` naming ``section.key`` for an unknown section or key, a wrong
    type, or a value out of range.
    """
    if not isinstance(raw, dict):
        raise ValueError("recipe: expected a TOML table")
    raw = dict(raw)
    conditions = raw.pop("conditions", "ideal")
    out: dict[str, dict] = {}
    for section in raw:
        if section not in SCHEMA:
            raise ValueError(f"recipe: unknown section [{section}] (allowed: {sorted(SCHEMA)})")
        if not isinstance(raw[section], dict):
            raise ValueError(f"recipe: [{section}] must be a table")
        for key in raw[section]:
            if key not in SCHEMA[section]:
                raise ValueError(
                    f"recipe: unknown key {section}.{key} (allowed: {sorted(SCHEMA[section])})"
                )
    for section, keys in SCHEMA.items():
        out[section] = {}
        for key, (kind, default) in keys.items():
            where = f"{section}.{key}"
            value = raw.get(section, {}).get(key, default)
            value = _check_type(where, value, kind)
            choices = _CHOICES.get((section, key))
            if choices is not None and value not in choices:
                raise ValueError(f"recipe: {where} must be one of {list(choices)}, got {value!r}")
            if (section, key) in _POSITIVE and not value > 0:
                raise ValueError(f"recipe: {where} must be > 0, got {value!r}")
            if (section, key) in _NONNEG and not value >= 0:
                raise ValueError(f"recipe: {where} must be >= 0, got {value!r}")
            out[section][key] = value
    a = out["adversary"]
    if not a["ascent_steps"] >= 1:
        raise ValueError(f"recipe: adversary.ascent_steps must be >= 1, got {a['ascent_steps']}")
    if not 0.0 < a["weight"] < 1.0:
        raise ValueError(f"recipe: adversary.weight must lie in (0, 1), got {a['weight']}")
    if not 0.0 < a["step"] <= 1.0:
        raise ValueError(f"recipe: adversary.step must lie in (0, 1], got {a['step']}")
    if m_hat is None:
        m_hat = FamilyConfig().m_hat  # the paper's controller mass m̂ (SPEC §3)
    if a["airframe_min"] != 0.0 and not 0.0 < a["airframe_min"] <= m_hat:
        raise ValueError(
            f"recipe: adversary.airframe_min must be 0 (off) or lie in (0, {m_hat:g}] kg, "
            f"got {a['airframe_min']}"
        )
    if not out["loss"]["cvar_alpha"] < 1.0:
        raise ValueError(f"recipe: loss.cvar_alpha must be < 1, got {out['loss']['cvar_alpha']}")
    curriculum = []
    for item in out["train"]["curriculum"]:
        if not (isinstance(item, list) and len(item) == 2):
            raise ValueError("recipe: train.curriculum must be a list of [step, T] pairs")
        step = _check_type("train.curriculum step", item[0], int)
        T = _check_type("train.curriculum T", item[1], float)
        if step < 0 or T <= 0:
            raise ValueError("recipe: train.curriculum needs step >= 0 and T > 0")
        curriculum.append([step, T])
    out["train"]["curriculum"] = curriculum
    mr = out["constraints"]["mass_range"]
    if mr:
        if not (
            len(mr) == 2
            and all(isinstance(x, int | float) and not isinstance(x, bool) for x in mr)
            and 0 < mr[0] < mr[1]
        ):
            raise ValueError(
                f"recipe: constraints.mass_range must be [lo, hi] with 0 < lo < hi [kg], got {mr!r}"
            )
        out["constraints"]["mass_range"] = [float(x) for x in mr]
    if out["constraints"]["n_masses"] < 2:
        raise ValueError("recipe: constraints.n_masses must be >= 2")
    _check_deposit(out["deposit"])
    out["conditions"] = _conditions(conditions)
    return out


def _check_deposit(d: dict) -> None:
    """The ``[deposit]`` checked as :meth:`DepositConfig.check` checks it, its messages
    naming the recipe's keys. **Raises:** ``ValueError``."""
    names = {f"{owner}.{key}": f"deposit.{key}" for key in d
             for owner in ("DepositConfig", "FieldMission", "SprayWeather")}  # fmt: skip
    try:
        DepositConfig(**d).check()
    except ValueError as exc:
        raise ValueError(f"recipe: {in_own_words(exc, names)}") from None


def _conditions(value) -> dict:
    """A recipe's ``conditions``: a preset name (``conditions = "field"``) or a table in the
    conditions-file format (``[conditions]`` with ``preset`` and sections as sub-tables),
    validated and written out in full (what the recipe's digest covers)."""
    if isinstance(value, str):
        value = {"preset": value}
    if not isinstance(value, dict):
        raise ValueError("recipe: conditions must be a preset name or a [conditions] table")
    try:
        return conditions_to_dict(conditions_from_dict(value))
    except ValueError as exc:
        raise ValueError(f"recipe: {exc}".replace("conditions: ", "[conditions] ", 1)) from None


@user_file("recipe")
def load_recipe(path: str | Path, m_hat: float | None = None) -> dict:
    """Read and validate a TOML recipe for an airframe of mass ``m_hat`` [kg] (default the
    paper's; :func:`validate_recipe`). **Raises:** ``ValueError`` (file, syntax or content)."""
    return validate_recipe(_read_tables(Path(path), ()), m_hat)


def _read_tables(path: Path, children: tuple[Path, ...]) -> dict:
    """The tables of the recipe at ``path`` with those of its ``base`` recipe (a path
    relative to it) beneath them: the base's tables, then this file's keys over them, key by
    key within a section. ``children`` are the files that named this one as their base (a
    cycle is refused)."""
    try:
        raw = tomllib.loads(read_text_file(path, "recipe"))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"recipe {path} is not valid TOML: {exc}") from None
    if "base" not in raw:
        return raw
    base = raw.pop("base")
    if not isinstance(base, str) or not base:
        raise ValueError(f"recipe {path}: base must be the path of a recipe, got {base!r}")
    base_path = path.parent / base
    seen = (*children, path.resolve())
    if base_path.resolve() in seen:
        raise ValueError(f"recipe {path}: base {base!r} makes a cycle of recipes")
    return _merged(_read_tables(base_path, seen), raw)


def _merged(base: dict, over: dict) -> dict:
    """``base`` with ``over``'s keys over it, tables merged key by key, at every depth."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            value = _merged(out[key], value)
        out[key] = value
    return out
