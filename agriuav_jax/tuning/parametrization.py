"""The tuned parameters θ and the gains they give (:class:`GainParametrization`)."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..flight.laws import Gains

__all__ = ["GainParametrization"]


@dataclasses.dataclass(frozen=True)
class GainParametrization:
    """``K_pid = K_seed ⊙ exp(θ)`` around the seed gains, with ``|θ| <= log_bound``.

    - ``mode``: ``"pid9"`` (θ (9,): k_p, k_d, k_i of x, y, z; the other entries of K_pid stay
      zero) or ``"full"`` (θ (27,), one per entry of K_pid: a nonzero seed entry is scaled by
      ``exp(θ)`` as in ``pid9``; an entry that is zero in the seed (below 1e-6 of its column's
      largest: the cross-axis couplings of the per-axis LMI seed) becomes
      ``θ · max_i |K_seed[i, j]|``, an additive coupling in units of its column's seed gain,
      of either sign, zero at θ = 0).
    - ``tune_ts_scale``: append one θ that scales all of K_ts by ``exp(θ)``.
    - ``ts_axis_scales``: instead, append three θ that scale the roll, pitch and yaw torque
      rows of K_ts (``K_ts[:, j, :]``, every rule) by ``exp(θ_j)``: the attitude loop tuned
      per axis.
    - ``tune_estimator``: append two θ that scale the mass estimator's ``process_noise`` and
      ``accel_noise`` by ``exp(θ)`` (log scale; seeds of ``paper-adaptive`` only,
      :mod:`agriuav_jax.flight.mass_estimator`).
    - ``log_bound``: bound on every θ (``exp(±log_bound)`` times the seed; a coupling of
      ``full`` at most ``log_bound`` times its column's seed gain).
    - ``mode = "log"``: any controller's parameters, every entry of every array field of the
      seed scaled by ``exp(θ)`` (``se3``'s gains, ``lqr``'s weights; a zero entry stays
      zero, an absent optional field absent), and the fields a nested part declares in
      its ``LOG_FIELDS`` (``lqr``'s slosh design: ``slosh.q``, ``slosh.process``,
      ``slosh.noise``); ``layout`` the seed's ``(field, size)`` pairs, from
      :meth:`for_seed`. The ``ts_*`` and ``tune_estimator`` options are for the paper's
      loops only.
    """

    mode: str = "pid9"
    tune_ts_scale: bool = False
    log_bound: float = 1.6
    ts_axis_scales: bool = False
    tune_estimator: bool = False
    layout: tuple[tuple[str, int], ...] = ()

    @classmethod
    def for_seed(cls, seed, mode: str = "pid9", *args, **kwargs) -> GainParametrization:
        """The parametrization of ``mode`` for the seed ``seed`` (its layout under "log");
        ``ValueError`` when the mode does not fit the seed's controller."""
        if mode == "log":
            # the numeric leaves (not the static settings, not a nested estimator)
            fields = [
                (f.name, int(np.size(getattr(seed, f.name))))
                for f in dataclasses.fields(seed)
                if not f.metadata.get("static")
                and isinstance(getattr(seed, f.name), jax.Array | np.ndarray | float | int)
            ]
            # a nested design that declares its weights for the log scale (lqr's ``slosh``)
            for f in dataclasses.fields(seed):
                part = getattr(seed, f.name)
                for n in getattr(type(part), "LOG_FIELDS", ()):
                    fields.append((f"{f.name}.{n}", int(np.size(getattr(part, n)))))
            p = cls(mode, *args, layout=tuple(fields), **kwargs)
            if p.tune_estimator:  # the nested estimator's declared fields too
                p = dataclasses.replace(p, layout=p.layout + tuple(_estimator_fields(seed)))
            return p
        if not hasattr(seed, "K_pid"):
            raise ValueError(
                f"params.mode = {mode!r} tunes K_pid, which controller "
                f"{type(seed).__name__} does not have: use params.mode = 'log'"
            )
        return cls(mode, *args, **kwargs)

    def __post_init__(self):
        if self.mode not in ("pid9", "full", "log"):
            raise ValueError(f"mode must be 'pid9', 'full' or 'log', got {self.mode!r}")
        if self.mode == "log" and (self.tune_ts_scale or self.ts_axis_scales):
            raise ValueError(
                "params.mode = 'log' scales every parameter already: tune_ts_scale and "
                "ts_axis_scales are for the paper's loops (pid9, full)"
            )
        if self.mode == "log" and not self.layout:
            raise ValueError("mode 'log' needs the seed's layout: GainParametrization.for_seed")
        if self.tune_ts_scale and self.ts_axis_scales:
            raise ValueError("tune_ts_scale and ts_axis_scales exclude each other: pick one")
        if not (math.isfinite(self.log_bound) and self.log_bound > 0):
            raise ValueError(f"log_bound must be finite and > 0, got {self.log_bound!r}")

    @property
    def size(self) -> int:
        """Number of tuned parameters."""
        if self.mode == "log":
            return sum(n for _, n in self.layout)
        return (
            (9 if self.mode == "pid9" else 27)
            + int(self.tune_ts_scale)
            + 3 * int(self.ts_axis_scales)
            + 2 * int(self.tune_estimator)
        )

    def init(self) -> jax.Array:
        """θ = 0: the seed gains."""
        return jnp.zeros(self.size)

    def clip(self, theta: jax.Array) -> jax.Array:
        """θ projected into the bounds."""
        return jnp.clip(theta, -self.log_bound, self.log_bound)

    def gains(self, seed: Gains, theta: jax.Array) -> Gains:
        """The gains at ``theta`` (clipped), for the seed gains ``seed``."""
        theta = self.clip(theta)
        if self.mode == "log":
            out, nested, i = {}, {}, 0
            for name, n in self.layout:
                outer, _, inner = name.partition(".")
                v = jnp.asarray(
                    getattr(getattr(seed, outer), inner) if inner else getattr(seed, name)
                )
                scaled = v * jnp.exp(theta[i : i + n]).reshape(v.shape)
                if inner:  # a nested part's field: the estimator's, a slosh design's
                    nested.setdefault(outer, {})[inner] = scaled
                else:
                    out[name] = scaled
                i += n
            for outer, fields in nested.items():
                out[outer] = dataclasses.replace(getattr(seed, outer), **fields)
            return dataclasses.replace(seed, **out)
        k_seed = jnp.asarray(seed.K_pid)
        if self.mode == "pid9":
            scale = jnp.ones((3, 9), theta.dtype)
            for j in range(3):
                scale = scale.at[j, 2 * j].set(jnp.exp(theta[3 * j]))
                scale = scale.at[j, 2 * j + 1].set(jnp.exp(theta[3 * j + 1]))
                scale = scale.at[j, 6 + j].set(jnp.exp(theta[3 * j + 2]))
            mask = jnp.zeros((3, 9)).at[jnp.arange(3), 2 * jnp.arange(3)].set(1.0)
            mask = mask.at[jnp.arange(3), 2 * jnp.arange(3) + 1].set(1.0)
            mask = mask.at[jnp.arange(3), 6 + jnp.arange(3)].set(1.0)
            k_pid = k_seed * mask * scale
        else:
            th = theta[:27].reshape(3, 9)
            col = jnp.max(jnp.abs(k_seed), axis=0, keepdims=True)  # (1, 9) column scale
            # the LMI's structural zeros come out as ~1e-17, not 0: judge them relatively
            coupling = jnp.abs(k_seed) <= 1e-6 * col
            k_pid = jnp.where(coupling, th * col, k_seed * jnp.exp(th))
        k_ts = jnp.asarray(seed.K_ts)
        i = 9 if self.mode == "pid9" else 27
        if self.tune_ts_scale:
            k_ts = k_ts * jnp.exp(theta[i])
            i += 1
        if self.ts_axis_scales:
            k_ts = k_ts * jnp.exp(theta[i : i + 3])[None, :, None]
            i += 3
        # the seed's own class (any controller with K_pid and K_ts): its other fields kept
        out = dataclasses.replace(seed, K_pid=k_pid, K_ts=k_ts)
        if self.tune_estimator:
            est = getattr(seed, "estimator", None)
            if est is None:
                raise ValueError(
                    "params.tune_estimator needs seed gains with a mass estimator "
                    "(controller paper-adaptive)"
                )
            est = dataclasses.replace(
                est,
                process_noise=est.process_noise * jnp.exp(theta[i]),
                accel_noise=est.accel_noise * jnp.exp(theta[i + 1]),
            )
            out = dataclasses.replace(out, estimator=est)
        return out

    def names(self) -> list[str]:
        """Labels of the θ entries (for ``history.csv``)."""
        if self.mode == "log":
            return [
                f"log_{name.replace('.', '_')}_{'xyz'[i] if n == 3 else i}"
                for name, n in self.layout
                for i in range(n)
            ]
        if self.mode == "pid9":
            out = [f"{g}_{a}" for a in "xyz" for g in ("kp", "kd", "ki")]
        else:
            out = [f"K_pid_{i}_{j}" for i in range(3) for j in range(9)]
        if self.ts_axis_scales:
            out = out + ["ts_scale_roll", "ts_scale_pitch", "ts_scale_yaw"]
        out = out + (["ts_scale"] if self.tune_ts_scale else [])
        return out + (["log_process_noise", "log_accel_noise"] if self.tune_estimator else [])


def _estimator_fields(seed) -> list[tuple[str, int]]:
    """``("estimator.NAME", size)`` for the fields the seed's estimator declares tunable
    (``TUNABLE``: PX4's ``HTE_HT_NOISE``, whose hover-thrust estimate is px4's slowest mode
    near its bound); ``ValueError`` for a seed without one."""
    est = getattr(seed, "estimator", None)
    names = getattr(type(est), "TUNABLE", ()) if est is not None else ()
    if not names:
        raise ValueError(
            f"params.tune_estimator with mode 'log': {type(seed).__name__}'s estimator "
            f"({type(est).__name__}) declares no tunable parameters"
        )
    return [(f"estimator.{n}", int(np.size(getattr(est, n)))) for n in names]
