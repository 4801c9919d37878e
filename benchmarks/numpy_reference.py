"""An independent NumPy implementation of the closed loop, vectorised over the batch.

This is what a careful user would write without JAX: the 12-state Euler model of SPEC §2,
the PID position loop and the T-S fuzzy PDC attitude loop of SPEC §6, RK4 with zero-order
hold, all as NumPy array code over a batch of B vehicles (arrays (n, B)). It shares no code
with ``agriuav_jax`` beyond the parameter values, so it serves two purposes:

- a correctness cross-check of the JAX rollout (``tests/test_numpy_reference.py``);
- the NumPy baseline of ``benchmarks/throughput.py``.

Only what the benchmark needs is here: constant-or-piecewise-linear masses given as
breakpoints (B, K), the helix reference, no divergence handling.
"""

from __future__ import annotations

import math

import numpy as np


def helix(t: float, radius=2.0, omega=2 * math.pi / 20, z0=1.0, vz=0.1):
    """SPEC §5 helix: p, v, a (3,) at time t [s]."""
    c, s = math.cos(omega * t), math.sin(omega * t)
    p = np.array([radius * c, radius * s, z0 + vz * t])
    v = np.array([-radius * omega * s, radius * omega * c, vz])
    a = np.array([-radius * omega**2 * c, -radius * omega**2 * s, 0.0])
    return p, v, a


def mass_at(times: np.ndarray, masses: np.ndarray, t: float) -> np.ndarray:
    """Piecewise-linear, right-continuous mass (B,) of breakpoints (B, K) at t [s]."""
    out = masses[:, 0].copy()
    for k in range(times.shape[1] - 1):
        t0, t1 = times[:, k], times[:, k + 1]
        span = t1 - t0
        with np.errstate(divide="ignore", invalid="ignore"):
            ramp = np.where(
                span > 0,
                np.clip((t - t0) / np.where(span > 0, span, 1.0), 0, 1),
                (t >= t0).astype(float),
            )
        out += (masses[:, k + 1] - masses[:, k]) * ramp
    return out


class NumpyClosedLoop:
    """Batched closed loop in NumPy. ``p`` is a dict of SPEC §3 parameters (SI units)."""

    def __init__(
        self,
        p: dict,
        k_pid: np.ndarray,
        k_ts: np.ndarray,
        dtype=np.float64,
        tilt_max=math.radians(35.0),
        premise=(-2.0, 2.0),
        pos_lim=20.0,
        att_lim=0.5,
    ):
        self.p, self.dtype = p, dtype
        self.k_pid = np.asarray(k_pid, dtype)
        self.k_ts = np.asarray(k_ts, dtype)
        self.tilt_max, self.premise = tilt_max, premise
        self.pos_lim, self.att_lim = pos_lim, att_lim
        b, lb, d = p["b"], p["arm"] * p["b"], p["d"]
        mix = np.array([[b, b, b, b], [0, lb, 0, -lb], [-lb, 0, lb, 0], [-d, d, -d, d]])
        self.mix, self.mix_inv = mix, np.linalg.inv(mix)

    def deriv(self, x, w2, m):
        p = self.p
        v, (phi, th, psi), (pr, qr, rr) = x[3:6], x[6:9], x[9:12]
        wrench = self.mix @ w2
        thrust, tau = wrench[0], wrench[1:]
        cf, sf, ct, st, cp, sp = (
            np.cos(phi),
            np.sin(phi),
            np.cos(th),
            np.sin(th),
            np.cos(psi),
            np.sin(psi),
        )
        re3 = np.stack([cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct])
        area = np.array([p["Sx"], p["Sy"], p["Sz"]])[:, None]
        drag = 0.5 * p["rho"] * p["drag_coeff"] * area * v * np.abs(v)
        vdot = thrust * re3 / m - drag / m
        vdot[2] -= p["g"]
        tt = st / ct
        edot = np.stack(
            [pr + sf * tt * qr + cf * tt * rr, cf * qr - sf * rr, (sf * qr + cf * rr) / ct]
        )
        w = np.sqrt(w2)
        omr = w[0] - w[1] + w[2] - w[3]
        ixx, iyy, izz = p["Ixx"], p["Iyy"], p["Izz"]
        wdot = np.stack(
            [
                ((iyy - izz) * qr * rr - p["J_rp"] * omr * qr + tau[0]) / ixx,
                ((izz - ixx) * pr * rr + p["J_rp"] * omr * pr + tau[1]) / iyy,
                ((ixx - iyy) * pr * qr + tau[2]) / izz,
            ]
        )
        return np.concatenate([v, vdot, edot, wdot])

    def control(self, x, ref, ipos, iatt):
        p = self.p
        pref, vref, aref = ref
        e, ed = x[0:3] - pref[:, None], x[3:6] - vref[:, None]
        xi = np.stack([e[0], ed[0], e[1], ed[1], e[2], ed[2], ipos[0], ipos[1], ipos[2]])
        a = aref[:, None] + self.k_pid @ xi
        azg = np.maximum(a[2] + p["g"], 0.2 * 9.81)
        u1 = p["m_hat"] * np.sqrt(a[0] ** 2 + a[1] ** 2 + azg**2)
        sl = math.sin(self.tilt_max)
        phi_r = np.arcsin(np.clip(p["m_hat"] * (-a[1]) / u1, -sl, sl))
        th_r = np.clip(np.arctan2(a[0], azg), -self.tilt_max, self.tilt_max)
        phi, th, psi = x[6], x[7], x[8]
        pr, qr, rr = x[9], x[10], x[11]
        cf, sf, ct = np.cos(phi), np.sin(phi), np.cos(th)
        tt = np.sin(th) / ct
        rates = np.stack(
            [pr + sf * tt * qr + cf * tt * rr, cf * qr - sf * rr, (sf * qr + cf * rr) / ct]
        )
        err = np.stack([phi - phi_r, th - th_r, (psi + math.pi) % (2 * math.pi) - math.pi])
        xe = np.stack(
            [err[0], rates[0], err[1], rates[1], err[2], rates[2], iatt[0], iatt[1], iatt[2]]
        )
        lo, hi = self.premise
        w1 = (np.clip(rates, lo, hi) - lo) / (hi - lo)
        w = np.stack([1 - w1, w1])  # (2, 3, B)
        torque = np.zeros_like(xe[:3])
        for i in range(8):
            bits = [(i >> 2) & 1, (i >> 1) & 1, i & 1]
            h = w[bits[0], 0] * w[bits[1], 1] * w[bits[2], 2]
            torque += h * (self.k_ts[i] @ xe)
        wrench = np.concatenate([u1[None], torque])
        w2 = np.clip(self.mix_inv @ wrench, 0.0, p["omega_max"] ** 2)
        return w2, e, err

    def rollout(self, times, masses, T, dt):
        """Final states (12, B) and RMSE (3, B) of B rollouts from rest at p_ref(0)."""
        B = times.shape[0]
        n = round(T / dt)
        x = np.zeros((12, B), self.dtype)
        x[0:3] = helix(0.0)[0][:, None]
        ipos = np.zeros((3, B), self.dtype)
        iatt = np.zeros((3, B), self.dtype)
        sq = np.zeros((3, B))
        for k in range(n):
            t = k * dt
            ref = helix(t)
            m = mass_at(times, masses, t)
            w2, e, err = self.control(x, ref, ipos, iatt)
            sq += e * e
            ipos = np.clip(ipos + e * dt, -self.pos_lim, self.pos_lim)
            iatt = np.clip(iatt + err * dt, -self.att_lim, self.att_lim)
            k1 = self.deriv(x, w2, m)
            k2 = self.deriv(x + 0.5 * dt * k1, w2, m)
            k3 = self.deriv(x + 0.5 * dt * k2, w2, m)
            k4 = self.deriv(x + dt * k3, w2, m)
            x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x, np.sqrt(sq / n)
