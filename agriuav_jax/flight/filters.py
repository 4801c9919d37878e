"""Discrete filters the flight software runs (batch last): PX4's second-order Butterworth
low-pass (``LowPassFilter2p``: the bilinear transform with pre-warping, direct form II), a
second-order notch (as PX4's ``NotchFilter`` for its gyro's ``IMU_GYRO_NF0_FRQ``) and a
first-order low-pass. Cut-offs and periods are static floats; states are arrays.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jax import Array

__all__ = ["butterworth2", "notch2", "biquad_init", "biquad", "lowpass_alpha"]


def butterworth2(cutoff_hz: float, dt: float):
    """The coefficients ``(b0, b1, b2, a1, a2)`` of a second-order Butterworth low-pass at
    ``cutoff_hz`` [Hz] sampled every ``dt`` [s] (PX4's ``LowPassFilter2p``); ``None`` (no
    filter) for a cut-off ≤ 0 or at or above the Nyquist frequency."""
    fs = 1.0 / dt
    if cutoff_hz <= 0.0 or cutoff_hz >= fs / 2:
        return None
    ohm = math.tan(math.pi * cutoff_hz / fs)
    c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
    b0 = ohm * ohm / c
    a1 = 2.0 * (ohm * ohm - 1.0) / c
    a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c
    return b0, 2.0 * b0, b0, a1, a2


def notch2(freq_hz: float, bandwidth_hz: float, dt: float):
    """The coefficients ``(b0, b1, b2, a1, a2)`` of a second-order notch at ``freq_hz``
    [Hz], ``bandwidth_hz`` [Hz] wide between its −3 dB points, sampled every ``dt`` [s]:
    the bilinear transform of ``(s² + ω₀²) / (s² + B s + ω₀²)`` with the centre and the
    width pre-warped, ``α = tan(π B dt)``, ``β = −cos(2π f₀ dt)``, ``b = (1, 2β, 1) / (1 + α)``,
    ``a = (2β, 1 − α) / (1 + α)`` (the form of PX4's ``NotchFilter::setParameters``): unity at
    0 and at Nyquist, zero at ``freq_hz``. ``None`` (no filter) for a frequency ≤ 0."""
    if freq_hz <= 0.0:
        return None
    fs = 1.0 / dt
    if not (freq_hz < fs / 2 and 0.0 < bandwidth_hz < fs / 2):
        raise ValueError(
            f"notch: frequency {freq_hz} Hz and bandwidth {bandwidth_hz} Hz must lie in "
            f"(0, {fs / 2:g}) Hz, the Nyquist frequency of the {dt} s period"
        )
    alpha = math.tan(math.pi * bandwidth_hz / fs)
    beta = -math.cos(2.0 * math.pi * freq_hz / fs)
    k = 1.0 / (1.0 + alpha)
    return k, 2.0 * beta * k, k, 2.0 * beta * k, (1.0 - alpha) * k


def biquad_init(x0: Array) -> Array:
    """The state (4, *shape) of a filter settled on the constant ``x0``: the last two inputs
    and outputs all ``x0`` (unit DC gain), whatever the coefficients."""
    x0 = jnp.asarray(x0)
    return jnp.stack([x0, x0, x0, x0])


def biquad(coef, state: Array, x: Array) -> tuple[Array, Array]:
    """One sample ``x`` (*shape) through the filter, direct form I: ``state`` (4, *shape) the
    last two inputs and outputs ``(x₁, x₂, y₁, y₂)``; ``y = b0 x + b1 x₁ + b2 x₂ − a1 y₁ −
    a2 y₂`` (PX4's direct form II has the same transfer function). **Returns**
    ``(output, new state)`` (``x`` itself, the state unchanged, without a filter)."""
    if coef is None:
        return x, state
    b0, b1, b2, a1, a2 = coef
    y = b0 * x + b1 * state[0] + b2 * state[1] - a1 * state[2] - a2 * state[3]
    return y, jnp.stack([x, state[0], y, state[2]])


def lowpass_alpha(cutoff_hz: float, dt: float) -> float:
    """The weight of a first-order low-pass ``y += α (x − y)`` at ``cutoff_hz`` [Hz] sampled
    every ``dt`` [s] (1: no filter, for a cut-off ≤ 0)."""
    if cutoff_hz <= 0.0:
        return 1.0
    rc = 1.0 / (2.0 * math.pi * cutoff_hz)
    return dt / (dt + rc)
