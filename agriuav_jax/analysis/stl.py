"""Requirements in Signal Temporal Logic over a rollout's signals, with exact and smooth
quantitative robustness (issue 10, item 1).

A requirement is a string in this grammar (whitespace free, keywords lower case)::

    formula   := disj
    disj      := conj ("or" conj)*
    conj      := unary ("and" unary)*
    unary     := "not" unary | temporal | "(" formula ")" | predicate
    temporal  := ("always" | "eventually") [ "[" time "," time "]" ] unary
    time      := number | "T"                      (seconds; T: the end of the trace)
    predicate := term ("<=" | "<" | ">=" | ">") number [unit]
    term      := signal | "|" signal "|"

Signals (SI units unless a unit is given on the bound): ``e_x``, ``e_y``, ``e_z`` position
error (position − reference) [m], ``e_xyz`` its norm [m]; ``x``, ``y``, ``z`` [m]; ``roll``,
``pitch``, ``yaw`` [rad], ``tilt`` (the angle between the body z axis and the vertical,
``acos(cos φ cos θ)``) [rad]; ``p``, ``q``, ``r`` body rates [rad/s]; ``mass`` [kg];
``saturation``: the largest rotor speed over the rotor limit, minus one (> 0: saturated)
[-]. Units on a bound: ``m``, ``kg``, ``s``, ``deg`` (angles), ``deg/s`` (rates), ``rad``,
``rad/s``. Examples: ``always[2,T] |e_z| <= 0.5``, ``always tilt <= 35 deg``,
``always[0,T] (|e_z| <= 0.5 and tilt <= 35 deg)``.

Semantics (discrete time, on the rollout's uniform samples t_k = k h): the robustness of a
predicate ``s <= c`` is ``c − s_k``; ``not``: negation; ``and``/``or``: min/max;
``always[a,b] φ`` at k: the min of φ over samples ``k + a/h .. k + b/h``, the window clipped at
the end of the trace (as rtamt's discrete-time offline monitor does), ``eventually``: the
max; without an interval the window is ``[0, T]``. The requirement's robustness is its
value at t = 0: positive when the rollout satisfies it, negative when it violates it, in the
units of the tightest predicate.

:func:`robustness` is exact. :func:`smooth_robustness` replaces every min and max by a
log-sum-exp of temperature τ (in the predicates' units): differentiable everywhere, within
``τ log n`` of the exact value for an operator over n values, and equal to it as τ → 0
(tested), so a falsifier can climb its gradient.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import jax.numpy as jnp
from jax import lax
from jax.scipy.special import logsumexp

from ..model.params import UAVParams

__all__ = ["Requirement", "parse", "signals", "robustness", "smooth_robustness", "SIGNALS"]

#: Signal name -> what it is (units).
SIGNALS = {
    "e_x": "position error x [m]",
    "e_y": "position error y [m]",
    "e_z": "position error z [m]",
    "e_xyz": "position error norm [m]",
    "x": "position x [m]",
    "y": "position y [m]",
    "z": "position z [m]",
    "roll": "roll angle [rad]",
    "pitch": "pitch angle [rad]",
    "yaw": "yaw angle [rad]",
    "tilt": "tilt from the vertical [rad]",
    "p": "body roll rate [rad/s]",
    "q": "body pitch rate [rad/s]",
    "r": "body yaw rate [rad/s]",
    "mass": "true mass [kg]",
    "mass_est": "the mass the flight software believes [kg] (its online estimate, or m_hat)",
    "saturation": "largest rotor speed / rotor limit - 1 [-]",
}

_UNITS = {
    "m": 1.0,
    "kg": 1.0,
    "s": 1.0,
    "rad": 1.0,
    "rad/s": 1.0,
    "deg": math.pi / 180.0,
    "deg/s": math.pi / 180.0,
}
_ANGLES = {"roll", "pitch", "yaw", "tilt"}
_RATES = {"p", "q", "r"}


@dataclass(frozen=True)
class Pred:
    signal: str
    absolute: bool
    op: str  # "<=" or ">="
    bound: float


@dataclass(frozen=True)
class Not:
    arg: object


@dataclass(frozen=True)
class And:
    args: tuple


@dataclass(frozen=True)
class Or:
    args: tuple


@dataclass(frozen=True)
class Temporal:
    kind: str  # "always" or "eventually"
    lo: float
    hi: float | None  # None: the end of the trace
    arg: object


@dataclass(frozen=True)
class Requirement:
    """A parsed requirement: ``text`` as given and its syntax tree ``tree``."""

    text: str
    tree: object


_TOKEN = re.compile(
    r"\s*(?:(?P<num>\d+\.?\d*(?:[eE][+-]?\d+)?|\.\d+(?:[eE][+-]?\d+)?)"
    r"|(?P<op><=|>=|<|>)|(?P<punct>[()\[\],|])"
    r"|(?P<word>deg/s|rad/s|[A-Za-z_][A-Za-z_0-9]*))"
)


def _tokens(text: str) -> list[str]:
    out, pos = [], 0
    text = text.strip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m or m.end() == pos:
            raise ValueError(
                f"requirement: unexpected character {text[pos]!r} at {pos} in {text!r}"
            )
        out.append(m.group().strip())
        pos = m.end()
        while pos < len(text) and text[pos].isspace():
            pos += 1
    return out


class _Parser:
    def __init__(self, text: str):
        self.text = text
        self.toks = _tokens(text)
        self.i = 0

    def peek(self):
        return self.toks[self.i] if self.i < len(self.toks) else None

    def take(self, want=None):
        tok = self.peek()
        if tok is None or (want is not None and tok != want):
            got = "the end" if tok is None else repr(tok)
            raise ValueError(
                f"requirement: expected {want or 'more'} but found {got} in {self.text!r}"
            )
        self.i += 1
        return tok

    def formula(self):
        args = [self.conj()]
        while self.peek() == "or":
            self.take()
            args.append(self.conj())
        return args[0] if len(args) == 1 else Or(tuple(args))

    def conj(self):
        args = [self.unary()]
        while self.peek() == "and":
            self.take()
            args.append(self.unary())
        return args[0] if len(args) == 1 else And(tuple(args))

    def unary(self):
        tok = self.peek()
        if tok == "not":
            self.take()
            return Not(self.unary())
        if tok in ("always", "eventually"):
            self.take()
            lo, hi = 0.0, None
            if self.peek() == "[":
                self.take("[")
                lo = self.time()
                self.take(",")
                hi = self.time()
                self.take("]")
                if lo is None or lo < 0 or (hi is not None and hi < lo):
                    raise ValueError(
                        f"requirement: interval [{lo}, {hi}] must satisfy 0 <= a <= b "
                        f"in {self.text!r}"
                    )
            return Temporal(tok, lo, hi, self.unary())
        if tok == "(":
            self.take("(")
            f = self.formula()
            self.take(")")
            return f
        return self.predicate()

    def time(self):
        tok = self.take()
        if tok == "T":
            return None
        try:
            return float(tok)
        except ValueError:
            raise ValueError(
                f"requirement: a time must be a number of seconds or T, got {tok!r} in "
                f"{self.text!r}"
            ) from None

    def predicate(self):
        absolute = self.peek() == "|"
        if absolute:
            self.take("|")
        name = self.take()
        if name not in SIGNALS:
            raise ValueError(
                f"requirement: unknown signal {name!r} in {self.text!r}; signals: "
                f"{', '.join(SIGNALS)}"
            )
        if absolute:
            self.take("|")
        op = self.take()
        if op not in ("<=", "<", ">=", ">"):
            raise ValueError(
                f"requirement: expected a comparison (<=, <, >=, >) after {name!r}, got "
                f"{op!r} in {self.text!r}"
            )
        num = self.take()
        try:
            bound = float(num)
        except ValueError:
            raise ValueError(
                f"requirement: the bound of {name!r} must be a number, got {num!r} in {self.text!r}"
            ) from None
        if self.peek() in _UNITS:
            unit = self.take()
            if unit in ("deg", "rad") and name not in _ANGLES:
                raise ValueError(f"requirement: {unit} on {name!r}, which is not an angle")
            if unit in ("deg/s", "rad/s") and name not in _RATES:
                raise ValueError(f"requirement: {unit} on {name!r}, which is not a rate")
            bound *= _UNITS[unit]
        return Pred(name, absolute, "<=" if op in ("<=", "<") else ">=", bound)


def parse(text: str) -> Requirement:
    """Parse a requirement (module docstring). **Raises:** ``ValueError`` naming the
    problem (unknown signal, bad interval, missing bound, trailing text)."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError("requirement: empty")
    p = _Parser(text)
    tree = p.formula()
    if p.peek() is not None:
        raise ValueError(
            f"requirement: unexpected {p.peek()!r} after a complete formula in {text!r}"
        )
    return Requirement(text, tree)


def signals(sol, params: UAVParams = UAVParams(), h: float | None = None) -> dict:
    """The requirement signals of a :class:`~agriuav_jax.sim.rollout.Solution` (or a batch of
    them: leading axes kept), each (..., S), and the sample step ``h`` [s] (read from
    ``sol.t`` unless given: give it under a transformation, ``save_every · dt``)."""
    st = jnp.asarray(sol.state)
    e = st[..., 0:3] - jnp.asarray(sol.ref)
    roll, pitch = st[..., 6], st[..., 7]
    t = jnp.asarray(sol.t)
    out = {
        "e_x": e[..., 0],
        "e_y": e[..., 1],
        "e_z": e[..., 2],
        "e_xyz": jnp.sqrt(jnp.sum(e**2, axis=-1) + 1e-30),
        "x": st[..., 0],
        "y": st[..., 1],
        "z": st[..., 2],
        "roll": roll,
        "pitch": pitch,
        "yaw": st[..., 8],
        "tilt": jnp.arccos(jnp.clip(jnp.cos(roll) * jnp.cos(pitch), -1.0, 1.0)),
        "p": st[..., 9],
        "q": st[..., 10],
        "r": st[..., 11],
        "mass": jnp.asarray(sol.mass),
        "mass_est": jnp.asarray(sol.mass_estimate),
        "saturation": jnp.max(jnp.asarray(sol.rotor_speeds), axis=-1) / params.omega_max - 1.0,
    }
    if h is None:
        flat = t.reshape(-1, t.shape[-1])
        h = float(flat[0, 1] - flat[0, 0])
    return {"h": float(h), **out}


def _reduce(x, reduce: str, tau: float | None, axis: int = -1):
    """min or max of ``x`` along ``axis``; smooth (log-sum-exp of temperature ``tau``) when
    ``tau`` is given."""
    if tau is None:
        return jnp.min(x, axis=axis) if reduce == "min" else jnp.max(x, axis=axis)
    sign = 1.0 if reduce == "max" else -1.0
    return sign * tau * logsumexp(sign * x / tau, axis=axis)


def _window(x, lo: int, hi: int | None, reduce: str, tau: float | None):
    """For every sample k, the min/max of ``x`` over samples ``k + lo .. k + hi`` (clipped
    at the end of the trace; an empty window keeps the last sample). Smooth when ``tau`` is
    given: ``M_k + τ log Σ exp((x_j − M_k)/τ)`` with the exact window extremum ``M_k`` (no
    overflow or underflow whatever the spread of the values)."""
    n = x.shape[-1]
    hi = lo + n - 1 if hi is None else min(hi, lo + n - 1)
    width = hi - lo + 1
    sign = 1.0 if reduce == "max" else -1.0
    pad = [(0, 0, 0)] * (x.ndim - 1) + [(0, lo + width - 1, 0)]
    y = lax.pad(sign * x, jnp.asarray(-jnp.inf, x.dtype), pad)[..., lo:]
    dims, strides = (1,) * (x.ndim - 1) + (width,), (1,) * x.ndim
    top = lax.reduce_window(y, -jnp.inf, lax.max, dims, strides, "VALID")[..., :n]
    empty = ~jnp.isfinite(top)
    if tau is None:
        out = top
    else:
        # each window shifted by its own extremum (y_j − M_k ≤ 0, the sum ≥ 1): a gather of
        # (S, width) values, so meant for the short windows of nested operators
        m = lax.stop_gradient(jnp.where(empty, 0.0, top))
        idx = jnp.arange(n)[:, None] + jnp.arange(width)[None, :]  # (n, width)
        yw = jnp.take(y, jnp.clip(idx, 0, y.shape[-1] - 1), axis=-1)  # (..., n, width)
        ex = jnp.exp((yw - m[..., None]) / tau)
        out = m + tau * jnp.log(jnp.sum(ex, axis=-1))
    last = sign * x[..., -1:]
    return sign * jnp.where(empty, last, out)


def _rho(node, sig: dict, tau: float | None, at0: bool):
    """Robustness of ``node``: the whole signal (..., S), or only its value at t = 0
    (``at0``; a top-level temporal operator is then one reduction over its window)."""
    h = sig["h"]
    if isinstance(node, Pred):
        s = sig[node.signal]
        s = jnp.abs(s) if node.absolute else s
        r = node.bound - s if node.op == "<=" else s - node.bound
        return r[..., 0] if at0 else r
    if isinstance(node, Not):
        return -_rho(node.arg, sig, tau, at0)
    if isinstance(node, And | Or):
        xs = jnp.stack([_rho(a, sig, tau, at0) for a in node.args], axis=0)
        return _reduce(xs, "min" if isinstance(node, And) else "max", tau, axis=0)
    if isinstance(node, Temporal):
        inner = _rho(node.arg, sig, tau, False)
        n = inner.shape[-1]
        lo = int(round(node.lo / h))
        hi = n - 1 if node.hi is None else int(round(node.hi / h))
        kind = "min" if node.kind == "always" else "max"
        if at0:
            if lo > n - 1:
                return inner[..., -1]
            return _reduce(inner[..., lo : min(hi, n - 1) + 1], kind, tau)
        return _window(inner, lo, None if node.hi is None else hi, kind, tau)
    raise TypeError(node)


def robustness(req: Requirement | str, sig: dict):
    """Exact robustness at t = 0 of ``req`` on the signals ``sig`` (:func:`signals`):
    shape ``(...)`` for signals ``(..., S)``; > 0 satisfied, < 0 violated."""
    req = parse(req) if isinstance(req, str) else req
    return _rho(req.tree, sig, None, True)


def smooth_robustness(req: Requirement | str, sig: dict, tau: float = 0.01):
    """The robustness with every min/max a log-sum-exp of temperature ``tau`` > 0 (units of
    the predicates): differentiable; → :func:`robustness` as ``tau`` → 0."""
    if not tau > 0:
        raise ValueError(f"smooth_robustness: tau must be > 0, got {tau!r}")
    req = parse(req) if isinstance(req, str) else req
    return _rho(req.tree, sig, float(tau), True)
