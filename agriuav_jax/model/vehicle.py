"""Vehicles: the airframe a command flies, from a preset or a TOML file (issue 21 §1–2).

A vehicle is the airframe's :class:`~agriuav_jax.model.params.UAVParams` (mass, inertia, arm,
rotor coefficients and limits, drag areas), its maximum take-off mass and, for a sprayer,
its pump's flow rate and spraying height and speed. ``docs/vehicles.md`` gives every preset
number with its source or derivation. TOML files name only what differs from a preset, as
conditions files do::

    preset = "heavy-sprayer"   # optional: "paper" (default) or "heavy-sprayer"
    name = "my-t40"            # optional: recorded in the gains synthesized for it

    [airframe]                 # any UAVParams field [SI], and max_takeoff_mass [kg]
    m_hat = 48.0
    max_takeoff_mass = 88.0

    [spray]
    flow_rate = 20.0           # [L/min]
    height = 3.0               # [m]
    speed = 6.0                # [m/s]

    [slung]                    # part of the payload hangs on a cable
    length = 2.0               # [m]
    fraction = 1.0             # [-] of the payload (default 1; < 1 with a sloshing tank,
                               #  whose liquid is then the rest)
    hinge = 0.0                # [m] the attachment below the centre of gravity

    [tank]                     # the payload (less a slung load's part) is the tank's liquid
    shape = "cylinder"         # or "box" with length (body x) and width (body y) [m]
    radius = 0.22              # [m]
    height = 0.35              # [m] inside: it must hold the largest payload's liquid
    baffled = true             # or damping_ratio = 0.01 (default bare wall: 0.002)
    slosh = true               # simulate its first slosh mode (default true; presets false)

    [limits]                   # its flight envelope: not the dynamics (not in the digest)
    ceiling = 120.0            # [m] the highest above home it may be planned (default 120)
    speed = 12.0               # [m/s] the fastest ground speed (default 12; T40-class 10)

:func:`load_vehicle` reads a preset name or a file; every key is checked (unknown section or
key, a wrong type, a non-finite or non-physical value: a ``ValueError`` naming
``section.key``). ``paper`` is today's model unchanged: ``UAVParams()`` and the Monte-Carlo's
[m̂, 3 kg] range. A vehicle's :meth:`Vehicle.digest` is what gains files record, so gains
synthesized for one airframe are not flown on another by mistake.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path

from ..io import as_number, load_settings
from .families import FamilyConfig
from .mass import DEFAULT_MASS_RANGE
from .params import UAVParams
from .payload import BAFFLED_DAMPING, BARE_DAMPING, Parts, Slung, Tank, split_parts

__all__ = [
    "Limits",
    "Spray",
    "Vehicle",
    "PRESETS",
    "LIQUID_DENSITY",
    "vehicle_from_dict",
    "vehicle_to_dict",
    "load_vehicle",
]

#: Density of the spray liquid (water-based mixtures) [kg/L].
LIQUID_DENSITY = 1.0


#: The default ceiling above home [m]: the open category's 120 m (EU 2019/947, and the
#: FAA's 400 ft of 14 CFR 107.51), where agricultural multicopters are flown.
CEILING = 120.0
#: The default fastest ground speed [m/s]: PX4's ``MPC_XY_VEL_MAX``.
SPEED_MAX = 12.0


@dataclasses.dataclass(frozen=True)
class Limits:
    """A vehicle's flight envelope (``[limits]``, issue 51 §2): ``ceiling`` [m] the highest
    above home a path may take it, ``speed`` [m/s] its fastest ground speed. What a plan is
    checked against before it is flown (:func:`~agriuav_jax.mission.budget.within_limits`):
    a height over the ceiling is refused, a leg faster than ``speed`` capped with a
    warning. Not part of the airframe's dynamics, so not of its :meth:`Vehicle.digest`:
    gains synthesized for an airframe hold whatever its envelope."""

    ceiling: float = CEILING
    speed: float = SPEED_MAX


@dataclasses.dataclass(frozen=True)
class Spray:
    """A sprayer's pump and mission (``[spray]``).

    - ``flow_rate`` [L/min]: the pump's largest flow (the tank's drain rate while spraying).
    - ``height`` [m]: spraying height above the crop; ``speed`` [m/s]: ground speed.
    - Optional (``None``: ``agriuav spray``'s defaults, docs/spraying.md): ``rate`` [L/ha]
      the application rate, ``swath`` [m] the row spacing, and the ground pattern of
      :class:`~agriuav_jax.mission.Pattern`: ``spread`` [-] (cross-track σ per metre of
      height), ``along`` [m] (along-track σ), ``settling`` [m/s] (the droplets' settling
      speed); ``height_min``, ``height_max`` [m]: the spraying heights the sprayer is
      flown within (its nozzles' and its label's), which bound ``agriuav plan``'s height
      (an operating limit like ``[limits]``, left out of the vehicle's digest).
    """

    flow_rate: float
    height: float
    speed: float
    rate: float | None = None
    swath: float | None = None
    spread: float | None = None
    along: float | None = None
    settling: float | None = None
    height_min: float | None = None
    height_max: float | None = None

    @property
    def drain_rate(self) -> float:
        """The largest liquid mass flow [kg/s] (``LIQUID_DENSITY`` kg/L)."""
        return self.flow_rate * LIQUID_DENSITY / 60.0


@dataclasses.dataclass(frozen=True)
class Vehicle:
    """An airframe: ``params`` (:class:`UAVParams`, SI), ``max_takeoff_mass`` [kg] (the
    heaviest total mass it flies: the top of its Monte-Carlo families, its falsifier boxes
    and its certificate range), an optional :class:`Spray`, an optional ``tank``
    (:class:`~agriuav_jax.model.payload.Tank`, whose slosh is simulated when ``params.payload`` is
    it: ``[tank] slosh = false`` keeps the payload rigid), its flight envelope ``limits``
    (:class:`Limits`) and its ``name``."""

    name: str
    params: UAVParams
    max_takeoff_mass: float
    spray: Spray | None = None
    tank: object = None  # payload.Tank: the payload is its liquid (params.payload when sloshing)
    limits: Limits = Limits()

    @property
    def mass_range(self) -> tuple[float, float]:
        """[airframe mass m̂, maximum take-off mass] [kg]."""
        return (float(self.params.m_hat), float(self.max_takeoff_mass))

    @property
    def profile_range(self) -> tuple[float, float]:
        """The masses a payload history may hold for this airframe [kg]: the paper's
        ``DEFAULT_MASS_RANGE`` (0.5–5 kg) for the paper, ``[m̂ / 2, 5/3 · MTOW]`` (the same
        proportions) for another, its top no higher than a full tank
        (``m̂ +`` :attr:`largest_payload`)."""
        if self.is_paper:
            return DEFAULT_MASS_RANGE
        m_hat = float(self.params.m_hat)
        top = min(5.0 / 3.0 * float(self.max_takeoff_mass), m_hat + self.largest_payload)
        return (0.5 * m_hat, top)

    @property
    def largest_payload(self) -> float:
        """The heaviest payload its tank allows [kg]: the tank's :attr:`~Tank.capacity`,
        plus a slung load's part of the payload (``capacity / (1 − fraction)``); ``inf``
        without a tank, or when the slung load takes all of it."""
        if self.tank is None:
            return math.inf
        fraction = sum(p.fraction for p in split_parts(self.params.payload) if isinstance(p, Slung))
        return self.tank.capacity / (1.0 - fraction) if fraction < 1.0 else math.inf

    def check_masses(self, lo: float, hi: float, what: str, default: str) -> None:
        """``ValueError`` naming ``what`` unless ``lo < hi`` lie in :attr:`profile_range`
        [kg]; ``default`` says where the command's default range comes from."""
        lo_v, hi_v = self.profile_range
        if not lo_v <= lo < hi <= hi_v:
            raise ValueError(
                f"{what} [kg] must lie in vehicle {self.name!r}'s masses [{lo_v:g}, {hi_v:g}] "
                f"kg ({default} its [airframe, maximum take-off mass], {list(self.mass_range)})"
            )

    def family_config(self):
        """The Monte-Carlo families' ranges for this vehicle
        (:class:`~agriuav_jax.model.families.FamilyConfig`): ``paper``'s own for the paper;
        otherwise its mass range, the smallest payload and the spray rates scaled by the
        payload range's ratio to the paper's (a sprayer's rates: its pump's flow / 8 to
        its flow)."""
        base = FamilyConfig()
        lo, hi = self.mass_range
        if (lo, hi) == base.mass_range and self.spray is None:
            return base
        scale = (hi - lo) / (base.m_max - base.m_hat)
        rates = (
            (self.spray.drain_rate / 8.0, self.spray.drain_rate)
            if self.spray is not None
            else tuple(r * scale for r in base.spray_rate)
        )
        return FamilyConfig(
            m_hat=lo, m_max=hi, min_payload=base.min_payload * scale, spray_rate=rates
        )

    def paper_mass(self, m):
        """The paper's mass ``m`` [kg] mapped onto this vehicle's range (the scaling of
        ``agriuav reproduce --vehicle``, docs/vehicles.md): the paper's [m̂ = 1.121, 3] kg
        linearly onto [airframe, maximum take-off mass]; the identity for the paper."""
        lo0, hi0 = load_vehicle("paper").mass_range
        if self.is_paper:
            return m
        lo, hi = self.mass_range
        return lo + (m - lo0) * ((hi - lo) / (hi0 - lo0))

    @property
    def is_paper(self) -> bool:
        """Whether this is the paper's airframe (whatever its name)."""
        return self.digest() == load_vehicle("paper").digest()

    def record(self) -> dict:
        """``{"name", "digest"}``: what gains files and run manifests record of it."""
        return {"name": self.name, "digest": self.digest()}

    def digest(self) -> str:
        """16 hex digits of the SHA-256 of :func:`vehicle_to_dict` without the name and the
        ``[limits]`` (the envelope, not the airframe): two files of the same airframe have
        the same digest."""
        d = vehicle_to_dict(self)
        d.pop("name")
        d.pop("limits")
        for key in _SPRAY_LIMITS:  # the spraying heights' range: an envelope too
            d.get("spray", {}).pop(key, None)
        text = json.dumps(d, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]


# --- presets ---------------------------------------------------------------------------------

_PAPER = {"name": "paper", "airframe": {"max_takeoff_mass": 3.0}}

#: A DJI Agras T40-class sprayer as a '+' quadrotor equivalent (docs/vehicles.md: each number's
#: source or derivation).
_HEAVY = {
    "name": "heavy-sprayer",
    "airframe": {
        "m_hat": 50.0,  # T40 with its battery (DJI specification)
        "max_takeoff_mass": 90.0,  # T40 spraying, sea level (DJI specification)
        "arm": 1.092,  # half the 2184 mm diagonal wheelbase
        "Ixx": 10.3,  # 4 rotor pods of 3 kg at the arm + a 38 kg 0.8×0.8×0.6 m body
        "Iyy": 10.3,
        "Izz": 18.4,
        "Sx": 0.8,  # frontal area, arms unfolded [m²]
        "Sy": 0.8,
        "Sz": 3.0,  # plan area [m²]
        "b": 8.2e-3,  # 4 b ω_max² = 1.8 × 90 kg × g
        "d": 7.2e-4,  # d / b = 0.088 m: Q/T = C_P D / (2π C_T) for a 54-inch propeller
        "J_rp": 0.094,  # a 0.6 kg, 1.37 m propeller as a rod
        "omega_max": 220.0,  # 2100 rpm: 151 m/s tip speed
    },
    "spray": {"flow_rate": 24.0, "height": 2.5, "speed": 7.0},  # 40 L in 100 s
    # a 0.45 × 0.35 × 0.30 m bare-walled box (47 L; 40 L fill 0.25 m); slosh off unless
    # asked (new effects default to off): [tank] slosh = true
    "tank": {"shape": "box", "length": 0.45, "width": 0.35, "height": 0.30, "slosh": False},
    "limits": {"speed": 10.0},  # T40's largest operating speed (DJI specification)
}

PRESETS: dict[str, dict] = {"paper": _PAPER, "heavy-sprayer": _HEAVY}

_PARAM_FIELDS = tuple(
    f.name
    for f in dataclasses.fields(UAVParams)
    if not f.metadata.get("static") and f.name != "payload"  # [tank], [slung]
)
# Physical bounds of each key [SI]: wide enough for a 30 g micro to a 500 kg heavy lifter.
_AIRFRAME = {
    **{k: (0.0, 1e4) for k in _PARAM_FIELDS},
    "m_hat": (0.01, 500.0),
    "max_takeoff_mass": (0.01, 1000.0),
    "drag_coeff": (0.0, 5.0),
    "rho": (0.5, 1.5),
    "g": (9.7, 9.9),
    "omega_max": (1.0, 1e5),
    # a smallest real airframe (a 10 g micro quadrotor: ~1e-6 kg m², 1 cm arms); a
    # degenerate inertia would otherwise fail inside synthesis' eigen-solver
    **{k: (1e-6, 1e4) for k in ("Ixx", "Iyy", "Izz")},
    "arm": (0.01, 50.0),
}
_SPRAY = {"flow_rate": (0.0, 200.0), "height": (0.0, 100.0), "speed": (0.0, 50.0)}
#: ``[spray]``'s optional keys (the application and the ground pattern).
_SPRAY_OPTIONAL = {
    "rate": (0.0, 1000.0),
    "swath": (0.0, 100.0),
    "spread": (0.0, 10.0),
    "along": (0.0, 50.0),
    "settling": (0.0, 20.0),
    "height_min": (0.0, 100.0),
    "height_max": (0.0, 100.0),
}
#: ``[spray]``'s keys that are an operating envelope, not the airframe (out of the digest).
_SPRAY_LIMITS = ("height_min", "height_max")
_TANK_NUM = {
    "radius": (0.0, 10.0),
    "length": (0.0, 20.0),
    "width": (0.0, 20.0),
    "height": (0.0, 20.0),
    "density": (100.0, 3000.0),
    "damping_ratio": (-1e-300, 0.999),  # 0 allowed (an undamped mode)
}
_TANK = {**_TANK_NUM, "shape": None, "baffled": None, "slosh": None}
_TANK_DIMS = ("radius", "length", "width", "height")
_SLUNG = {"length": (0.0, 100.0), "fraction": (0.0, 1.0), "hinge": (-1e-300, 10.0)}
_LIMITS = {"ceiling": (0.0, 10_000.0), "speed": (0.0, 100.0)}
_SCHEMA = {
    "airframe": _AIRFRAME,
    "spray": {**_SPRAY, **_SPRAY_OPTIONAL},
    "tank": _TANK,
    "slung": _SLUNG,
    "limits": _LIMITS,
}
_TOP = ("preset", "name", *_SCHEMA)


def _number(where: str, value, lo: float, hi: float) -> float:
    v = as_number(value, f"vehicle: {where}")
    if not lo < v <= hi:
        raise ValueError(f"vehicle: {where} must be > {lo:g} and <= {hi:g}, got {value!r}")
    return v


def vehicle_from_dict(raw: dict) -> Vehicle:
    """A :class:`Vehicle` from a parsed TOML table (or a dict of the same shape).

    ``preset`` (default ``"paper"``) starts from that preset; sections and keys left out keep
    its values. **Raises:** ``ValueError`` naming ``section.key`` for an unknown preset,
    section or key, a wrong type, a non-finite or non-physical value, a maximum take-off mass
    not above the airframe's, or a rotor set that cannot lift the maximum take-off mass.
    """
    if not isinstance(raw, dict):
        raise ValueError("vehicle: expected a table of sections")
    unknown = [k for k in raw if k not in _TOP]
    if unknown:
        raise ValueError(f"vehicle: unknown key or section {unknown[0]!r} (allowed: {_TOP})")
    preset = raw.get("preset", "paper")
    if not isinstance(preset, str) or preset not in PRESETS:
        raise ValueError(f"vehicle: preset must be one of {sorted(PRESETS)}, got {preset!r}")
    base = PRESETS[preset]
    changed = any(section in raw for section in _SCHEMA)
    # a preset with changes is another airframe: it does not keep the preset's name
    name = raw.get("name", f"{base['name']}-modified" if changed else base["name"])
    if not (isinstance(name, str) and name.strip() and len(name) <= 64):
        raise ValueError(
            f"vehicle: name must be a non-empty string of <= 64 characters, got {name!r}"
        )
    merged: dict[str, dict] = {s: dict(base.get(s, {})) for s in _SCHEMA}
    for section in _SCHEMA:
        if section not in raw:
            continue
        keys = raw[section]
        if not isinstance(keys, dict):
            raise ValueError(f"vehicle: [{section}] must be a table")
        shape = merged["tank"].get("shape", "cylinder")
        if section == "tank" and keys.get("shape", shape) != shape:
            # another shape: the preset's dimensions are not this tank's
            merged["tank"] = {k: v for k, v in merged["tank"].items() if k not in _TANK_DIMS}
        for key, value in keys.items():
            if key not in _SCHEMA[section]:
                raise ValueError(
                    f"vehicle: unknown key {section}.{key} (allowed: {sorted(_SCHEMA[section])})"
                )
            merged[section][key] = value
    af = {k: _number(f"airframe.{k}", v, *_AIRFRAME[k]) for k, v in merged["airframe"].items()}
    mtow = af.pop("max_takeoff_mass")
    params = UAVParams(**af)
    if not mtow > params.m_hat:
        raise ValueError(
            f"vehicle: airframe.max_takeoff_mass ({mtow:g} kg) must exceed airframe.m_hat "
            f"({params.m_hat:g} kg)"
        )
    lift = 4.0 * params.b * params.omega_max**2
    if not lift > mtow * params.g:
        raise ValueError(
            f"vehicle: the rotors' largest thrust 4 b omega_max² = {lift:.4g} N cannot lift "
            f"airframe.max_takeoff_mass = {mtow:g} kg ({mtow * params.g:.4g} N): raise "
            "airframe.b or airframe.omega_max"
        )
    tank, slosh = _tank(merged["tank"]) if merged["tank"] else (None, False)
    parts = [tank] if slosh else []
    if merged["slung"]:
        if "length" not in merged["slung"]:
            raise ValueError("vehicle: [slung] needs slung.length [m]")
        sl = {k: _number(f"slung.{k}", v, *_SLUNG[k]) for k, v in merged["slung"].items()}
        slung = Slung(**sl)
        if slosh and not slung.fraction < 1.0:
            raise ValueError(
                "vehicle: with a sloshing [tank], slung.fraction must be < 1 (the slung load "
                "takes that part of the payload, the tank's liquid the rest), got "
                f"{slung.fraction:g}"
            )
        parts.insert(0, slung)  # the load takes its fraction first, the liquid the rest
    if len(parts) == 1:
        params = dataclasses.replace(params, payload=parts[0])
    elif parts:
        params = dataclasses.replace(params, payload=Parts(tuple(parts)))
    spray = None
    if merged["spray"]:
        missing = sorted(set(_SPRAY) - set(merged["spray"]))
        if missing:
            raise ValueError(f"vehicle: [spray] needs spray.{missing[0]}")
        bounds = _SCHEMA["spray"]
        spray = Spray(
            **{k: _number(f"spray.{k}", v, *bounds[k]) for k, v in merged["spray"].items()}
        )
    limits = _limits(merged["limits"], spray)
    vehicle = Vehicle(name=name, params=params, max_takeoff_mass=mtow, spray=spray, tank=tank,
                      limits=limits)  # fmt: skip
    payload = mtow - params.m_hat
    if not payload <= vehicle.largest_payload * (1.0 + 1e-12):
        need = tank.height * payload / vehicle.largest_payload
        raise ValueError(
            f"vehicle: the tank (tank.height = {tank.height:g} m) holds "
            f"{tank.capacity:.4g} kg of liquid, less than the largest payload's "
            f"(airframe.max_takeoff_mass - airframe.m_hat = {payload:.4g} kg): give "
            f"tank.height >= {need:.4g} m, a wider tank, or a lower max_takeoff_mass"
        )
    if changed and name in PRESETS and vehicle.digest() != load_vehicle(name).digest():
        raise ValueError(
            f"vehicle: name {name!r} is a preset's, and this airframe is not that preset: "
            "give it a name of its own"
        )
    return vehicle


def _limits(keys: dict, spray: Spray | None) -> Limits:
    """The :class:`Limits` of a ``[limits]`` table, which the ``[spray]``'s speed and height
    must lie within (``ValueError`` naming ``limits.key`` or ``spray.key``)."""
    limits = Limits(**{k: _number(f"limits.{k}", v, *_LIMITS[k]) for k, v in keys.items()})
    if spray is not None and spray.speed > limits.speed:
        raise ValueError(
            f"vehicle: spray.speed {spray.speed:g} m/s is over limits.speed {limits.speed:g} m/s"
        )
    if spray is not None and spray.height > limits.ceiling:
        raise ValueError(
            f"vehicle: spray.height {spray.height:g} m is over limits.ceiling {limits.ceiling:g} m"
        )
    if spray is not None:
        lo = spray.height if spray.height_min is None else spray.height_min
        hi = spray.height if spray.height_max is None else spray.height_max
        if not lo <= spray.height <= hi:
            raise ValueError(
                f"vehicle: spray.height {spray.height:g} m must lie within spray.height_min "
                f"and spray.height_max ({lo:g} ... {hi:g} m)"
            )
        if hi > limits.ceiling:
            raise ValueError(
                f"vehicle: spray.height_max {hi:g} m is over limits.ceiling {limits.ceiling:g} m"
            )
    return limits


def _tank(keys: dict):
    """``(Tank, slosh)`` of a ``[tank]`` table (``ValueError`` naming ``tank.key``)."""
    shape = keys.get("shape", "cylinder")
    if shape not in ("cylinder", "box"):
        raise ValueError(f"vehicle: tank.shape must be 'cylinder' or 'box', got {shape!r}")
    for flag in ("baffled", "slosh"):
        if flag in keys and not isinstance(keys[flag], bool):
            raise ValueError(f"vehicle: tank.{flag} must be true or false, got {keys[flag]!r}")
    need = ("radius", "height") if shape == "cylinder" else ("length", "width", "height")
    for k in need:
        if k not in keys:
            raise ValueError(f"vehicle: a {shape} tank needs tank.{k} [m]")
    extra = sorted(set(keys) & ({"length", "width"} if shape == "cylinder" else {"radius"}))
    if extra:
        raise ValueError(f"vehicle: tank.{extra[0]} is not a dimension of a {shape} tank")
    if keys.get("baffled") and "damping_ratio" in keys:
        raise ValueError("vehicle: give tank.damping_ratio or tank.baffled = true, not both")
    num = {k: _number(f"tank.{k}", v, *_TANK_NUM[k]) for k, v in keys.items() if k in _TANK_NUM}
    num.setdefault("damping_ratio", BAFFLED_DAMPING if keys.get("baffled") else BARE_DAMPING)
    num.setdefault("density", 1000.0)
    return Tank(shape=shape, **num), bool(keys.get("slosh", True))


def vehicle_to_dict(v: Vehicle) -> dict:
    """The TOML-shaped dict of ``v`` (every airframe key written), which
    :func:`vehicle_from_dict` reads back to an equal vehicle."""
    parts = split_parts(v.params.payload)
    af = {k: float(getattr(v.params, k)) for k in _PARAM_FIELDS}
    out = {"name": v.name, "airframe": {**af, "max_takeoff_mass": float(v.max_takeoff_mass)}}
    if v.spray is not None:  # the optional keys only when given: the digest stays
        out["spray"] = {k: x for k, x in dataclasses.asdict(v.spray).items() if x is not None}
    if v.tank is not None:
        t = v.tank
        dims = (
            {"radius": t.radius}
            if t.shape == "cylinder"
            else {"length": t.length, "width": t.width}
        )
        dims["height"] = t.height
        out["tank"] = {
            "shape": t.shape,
            **{k: float(x) for k, x in dims.items()},
            "density": float(t.density),
            "damping_ratio": float(t.damping_ratio),
            "slosh": any(isinstance(p, Tank) for p in parts),
        }
    for p in parts:
        if isinstance(p, Slung):
            out["slung"] = {k: float(x) for k, x in dataclasses.asdict(p).items()}
    out["limits"] = {k: float(x) for k, x in dataclasses.asdict(v.limits).items()}
    return out


def load_vehicle(name_or_path: str | Path | Vehicle) -> Vehicle:
    """A preset (``"paper"``, ``"heavy-sprayer"``) or a TOML vehicle file (a ``.json`` file
    of the same tables, as :func:`vehicle_to_dict` writes them, too), validated.

    **Raises:** ``ValueError`` naming the file and ``section.key``.
    """
    return load_settings(name_or_path, Vehicle, PRESETS, vehicle_from_dict, "vehicle file")
