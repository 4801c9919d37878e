"""Families of payload histories (SPEC §4): their parameter ranges and a seeded sampler.

:func:`sample_profiles` draws N mass profiles of a family (``step``, ``ramp``, ``spray``,
``drop``, ``mixed``) from a seed into one batched :class:`~agriuav_jax.model.mass.MassProfile` of
fixed width :data:`K_MAX`, and records each profile's parameters. Profile ``i`` depends only
on ``(seed, i)``, so a run of N profiles is a prefix of a run of more. A basic module (NumPy
only, below the plant): vehicles scale :class:`FamilyConfig`, :mod:`agriuav_jax.ensemble.montecarlo`
and the tuner draw from it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .mass import MassProfile

__all__ = [
    "FAMILIES",
    "K_MAX",
    "FamilyConfig",
    "sample_profiles",
    "SampledProfiles",
    "HeldProfiles",
    "profile_source",
]

#: Families of mass profiles; ``mixed`` draws one of the others per profile.
FAMILIES = ("step", "ramp", "spray", "drop", "mixed")
_BASE_FAMILIES = FAMILIES[:-1]

#: Breakpoints per sampled profile (the spray family with a refill needs 6; padded to 8).
K_MAX = 8


@dataclasses.dataclass(frozen=True)
class FamilyConfig:
    """Ranges of the family parameters (SI units) and the declared valid mass range.

    - ``m_hat`` [kg]: airframe mass, the lowest mass of every profile.
    - ``m_max`` [kg]: the highest total mass; the valid range is ``[m_hat, m_max]``.
    - ``min_payload`` [kg]: smallest payload or step size.
    - ``spray_rate`` [kg/s]: range of the tank's flow rate.
    - ``refill_probability``, ``refill_pause`` [s]: chance of a refill pause and its length.
    """

    m_hat: float = 1.121
    m_max: float = 3.0
    min_payload: float = 0.2
    spray_rate: tuple[float, float] = (0.01, 0.08)
    refill_probability: float = 0.5
    refill_pause: tuple[float, float] = (2.0, 6.0)

    def __post_init__(self):
        if not (math.isfinite(self.m_hat) and self.m_hat > 0):
            raise ValueError(f"FamilyConfig.m_hat must be > 0 kg, got {self.m_hat}")
        if not self.m_max >= self.m_hat + self.min_payload:
            raise ValueError(
                f"FamilyConfig.m_max must be >= m_hat + min_payload = "
                f"{self.m_hat + self.min_payload} kg, got {self.m_max}"
            )
        lo, hi = self.spray_rate
        if not 0 < lo <= hi:
            raise ValueError(
                f"FamilyConfig.spray_rate must satisfy 0 < lo <= hi, got {self.spray_rate}"
            )
        if not 0.0 <= self.refill_probability <= 1.0:
            raise ValueError("FamilyConfig.refill_probability must lie in [0, 1]")

    @property
    def mass_range(self) -> tuple[float, float]:
        """The declared valid range of every sampled mass [kg]."""
        return (self.m_hat, self.m_max)


def _step(rng, T, fc):
    t = rng.uniform(0.1, 0.7) * T
    size = rng.uniform(fc.min_payload, fc.m_max - fc.m_hat)
    up = bool(rng.integers(2))
    m0, m1 = (fc.m_hat, fc.m_hat + size) if up else (fc.m_hat + size, fc.m_hat)
    params = {"step_time": t, "step_size": size, "step_up": up}
    return [0.0, t, t], [m0, m0, m1], params


def _ramp(rng, T, fc):
    t1 = rng.uniform(0.05, 0.3) * T
    rise, hold, fall = (rng.uniform(0.05, 0.2) * T for _ in range(3))
    peak = rng.uniform(fc.m_hat + fc.min_payload, fc.m_max)
    times = np.cumsum([0.0, t1, rise, hold, fall]).tolist()
    params = {
        "ramp_start": t1,
        "ramp_rise": rise,
        "ramp_hold": hold,
        "ramp_fall": fall,
        "ramp_peak": peak,
    }
    return times, [fc.m_hat, fc.m_hat, peak, peak, fc.m_hat], params


def _spray(rng, T, fc):
    fill = rng.uniform(fc.min_payload, fc.m_max - fc.m_hat)
    rate = rng.uniform(*fc.spray_rate)
    t0 = rng.uniform(0.0, 0.1) * T
    full = fc.m_hat + fill
    t_empty = t0 + fill / rate
    refill = bool(rng.uniform() < fc.refill_probability)
    params = {"spray_fill": fill, "spray_rate": rate, "spray_start": t0, "spray_refill": refill}
    if not refill:
        return [0.0, t0, t_empty], [full, full, fc.m_hat], params
    # the UAV stops spraying, lands and refills, then sprays the full tank again
    t_pause = t0 + rng.uniform(0.2, 0.8) * (t_empty - t0)
    pause = rng.uniform(*fc.refill_pause)
    m_pause = full - rate * (t_pause - t0)
    t_back = t_pause + pause
    params.update(refill_time=t_pause, refill_pause=pause)
    return (
        [0.0, t0, t_pause, t_back, t_back, t_back + fill / rate],
        [full, full, m_pause, m_pause, full, fc.m_hat],
        params,
    )


def _drop(rng, T, fc):
    payload = rng.uniform(fc.min_payload, fc.m_max - fc.m_hat)
    t = rng.uniform(0.1, 0.8) * T
    params = {"drop_time": t, "drop_payload": payload}
    return [0.0, t, t], [fc.m_hat + payload] * 2 + [fc.m_hat], params


_SAMPLERS = {"step": _step, "ramp": _ramp, "spray": _spray, "drop": _drop}


def sample_profiles(
    family: str,
    n: int,
    seed: int,
    *,
    T: float = 50.0,
    config: FamilyConfig = FamilyConfig(),
    start: int = 0,
) -> tuple[MassProfile, list[dict]]:
    """Draw ``n`` mass profiles of ``family`` (SPEC §4) from ``seed``: profiles ``start``
    to ``start + n − 1`` of the run (profile i depends on ``(seed, i)`` only, so a chunk
    drawn on its own equals the same rows of all N drawn at once).

    **Arguments:** ``family`` in :data:`FAMILIES`; ``n`` >= 1; ``seed`` an integer >= 0;
    ``T`` [s] the horizon the event times are scaled to; ``config`` the parameter ranges;
    ``start`` >= 0 the index of the first profile.

    **Returns:** ``(profiles, params)``: a validated :class:`MassProfile` of shape
    (n, :data:`K_MAX`) whose masses all lie in ``config.mass_range``, and one dict per
    profile with ``family`` and its parameters (SI units).
    """
    if family not in FAMILIES:
        raise ValueError(f"family must be one of {list(FAMILIES)}, got {family!r}")
    if not (isinstance(n, int | np.integer) and n >= 1):
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if not (isinstance(seed, int | np.integer) and seed >= 0):
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if not (math.isfinite(T) and T > 0):
        raise ValueError(f"T must be finite and > 0 s, got {T!r}")
    if not (isinstance(start, int | np.integer) and start >= 0):
        raise ValueError(f"start must be an integer >= 0, got {start!r}")
    times = np.empty((n, K_MAX))
    masses = np.empty((n, K_MAX))
    records = []
    for i in range(n):
        rng = np.random.default_rng([seed, start + i])
        fam = _BASE_FAMILIES[rng.integers(len(_BASE_FAMILIES))] if family == "mixed" else family
        t, m, params = _SAMPLERS[fam](rng, T, config)
        k = len(t)
        times[i, :k], masses[i, :k] = t, m
        times[i, k:], masses[i, k:] = t[-1], m[-1]
        records.append({"family": fam, **params})
    profiles = MassProfile.from_breakpoints(times, masses, valid_range=config.mass_range)
    return profiles, records


@dataclasses.dataclass(frozen=True)
class SampledProfiles:
    """The ``n`` profiles of ``family`` from ``seed`` (horizon ``T`` [s], ranges
    ``config``), drawn when a chunk needs them (:meth:`take`): a run's memory then holds one
    chunk of profiles, not N, and every host of a multi-process run draws only what it
    simulates. Equal to :func:`sample_profiles` of all N, row for row."""

    family: str
    n: int
    seed: int
    T: float = 50.0
    config: FamilyConfig = FamilyConfig()

    def __post_init__(self):
        sample_profiles(self.family, 1, self.seed, T=self.T, config=self.config)  # checks

    def take(self, lo: int, hi: int) -> tuple[MassProfile, list[dict]]:
        """Profiles ``lo`` to ``hi − 1`` and their records."""
        return sample_profiles(
            self.family, hi - lo, self.seed, T=self.T, config=self.config, start=lo
        )


@dataclasses.dataclass(frozen=True)
class HeldProfiles:
    """Profiles already in memory (a batched :class:`MassProfile` (N, K) and its records,
    or none) behind :class:`SampledProfiles`' interface."""

    profiles: MassProfile
    records: list | None = None

    @property
    def n(self) -> int:
        return int(np.shape(self.profiles.times)[0])

    def take(self, lo: int, hi: int) -> tuple[MassProfile, list[dict] | None]:
        sub = MassProfile(
            np.asarray(self.profiles.times)[lo:hi], np.asarray(self.profiles.masses)[lo:hi]
        )
        return sub, None if self.records is None else self.records[lo:hi]


def profile_source(profiles, records=None):
    """``profiles`` as a source with ``n`` and ``take(lo, hi)``: a :class:`SampledProfiles`
    as it is, a batched :class:`MassProfile` (with its ``records``) held in memory."""
    if isinstance(profiles, SampledProfiles | HeldProfiles):
        return profiles
    return HeldProfiles(profiles, records)
