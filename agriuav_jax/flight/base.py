"""The flight-software interface: what a controller is to the simulator (docs/controllers.md).

Everything the vehicle's computer does between its sensors and the mixer is one stage of
the step (:func:`agriuav_jax.sim.rollout.make_stepper`): the state estimate of the conditions
(GNSS, IMU, Kalman filter) feeds a :class:`Controller`, whose two updates run at the
conditions' loop rates, and the mixer turns its wanted wrench into rotor commands.

- A controller's **parameters** are a pytree (a frozen, registered dataclass) whose class
  names the controller: the simulator looks the controller up from the parameters' type
  (:func:`agriuav_jax.flight.controller_of`), so every function that takes ``gains`` runs
  any registered controller, and ``jax.grad``/``vmap`` over the parameters just work.
- Its **state** is a pytree of arrays (integrals, estimators), batch last.
- ``position(...)`` runs at the position-loop rate and returns a **setpoint** pytree (held
  until the next position update); ``attitude(...)`` runs at the attitude-loop rate and
  returns the wanted wrench ``(U1, τx, τy, τz)`` (4, *batch) [N, N m].

What a controller reads is what the vehicle has (:class:`PositionInput`,
:class:`AttitudeInput`): under ``ideal`` the true state (the paper's setting), under
``field`` the estimator's position and velocity and the IMU's attitude and rates, never
the true state. Its own commands it knows.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import NamedTuple

from jax import Array

from .allocation import CLIP, Allocation

__all__ = [
    "LoopTiming",
    "PositionInput",
    "AttitudeInput",
    "Controller",
    "MassMeasurement",
    "MassEstimator",
]


class LoopTiming(NamedTuple):
    """The loops' timing, for a controller's trim guess: ``position_period`` [s] and
    ``attitude_per_position``, the attitude updates in one position period (1 under ideal)."""

    position_period: float
    attitude_per_position: int


class PositionInput(NamedTuple):
    """What the position loop reads at its update (batch last).

    - ``pos`` (3, *batch) [m], ``vel`` (3, *batch) [m/s]: the estimated position and
      velocity in {E} (the true ones under ``ideal``).
    - ``accel`` (3, *batch) [m/s²] or ``None``: the measured inertial acceleration, gravity
      removed (specific force minus ``g e3``): under ``field`` the accelerometer's mean since
      the previous position update, under ``ideal`` the exact acceleration at the update with
      the rotor commands held over the last step. Only for controllers with
      ``needs_accel = True`` (``None`` otherwise, so that the others pay nothing).
    """

    pos: Array
    vel: Array
    accel: Array | None = None


class AttitudeInput(NamedTuple):
    """What the attitude loop reads at its update (batch last): ``ang`` (3, *batch) Euler
    angles [rad], ``rates`` (3, *batch) body rates [rad/s], ``ang_rate`` (3, *batch) Euler
    rates ``W(Θ) ω`` [rad/s] (the T-S premises), measured by the IMU under ``field``."""

    ang: Array
    rates: Array
    ang_rate: Array


#: Hooks a controller module may define without the leading underscore.
_PUBLIC_HOOKS = ("hover_setpoint",)


def _setpoint_attitude(sp):
    """The Euler attitude (3, *batch) [rad] a setpoint with an ``attitude`` field asks for."""
    return sp.attitude


@dataclasses.dataclass(frozen=True, eq=False)
class Controller:
    """A controller: its parameter class and pure functions (hashable, static; identity
    equality: one instance per registered controller).

    - ``name``: the registry name (``"paper"``, ``"paper-adaptive"`` ...), written in gains
      files as ``"controller"``.
    - ``params_type``: the class of its parameter pytree.
    - ``init(gains, uav, batch_shape, dtype) -> state``: the state at t = 0.
    - ``hover_setpoint(gains, uav, mass, batch_shape, dtype) -> setpoint``: the setpoint of
      a hover with ``mass`` [kg] (held before the first position update; the trim guess).
    - ``position(gains, uav, cfg, state, inp: PositionInput, ref, dt) -> (state, setpoint)``:
      ``ref = (p_ref, v_ref, a_ref)`` each (3, *batch); ``dt`` [s] the loop's period.
    - ``attitude(gains, uav, cfg, state, setpoint, inp: AttitudeInput, dt) -> (state,
      wrench)``: the wanted wrench (4, *batch) [N, N m] for the mixer.
    - ``attitude_reference(setpoint) -> (3, *batch)``: the Euler attitude it asks for [rad]
      (the metrics' attitude error, SPEC §7).
    - ``mass_belief(gains, uav, state) -> (*batch)`` or a scalar: the mass it believes [kg]
      (recorded as ``Solution.mass_estimate``; ``m̂`` for a controller without an estimator).
    - ``trim_guess(gains, uav, mass, state, timing) -> state``: the state of a hover with
      ``mass`` [kg] (integrals carrying its weight, estimates at it and their steady
      variances), where Newton's method starts (:mod:`agriuav_jax.analysis.linearize`), as it stands
      just before a position update; ``timing`` is a :class:`LoopTiming`.
    - ``check(gains, lead)``: ``ValueError`` naming the field unless every leaf has its shape
      (``lead`` a leading batch shape, ``()`` for one set).
    - ``to_dict(gains) -> dict`` and ``from_dict(data, where) -> gains``: the gains file's
      fields (``from_dict`` refuses a missing, extra, mis-shaped or non-finite field, naming
      it and ``where``).
    - ``seed(lmi, uav=UAVParams()) -> gains``: its default (seed) parameters for the
      airframe ``uav``, given the LMI synthesis's :class:`~agriuav_jax.flight.laws.Gains`
      for it (``agriuav synthesize --controller NAME --vehicle V``): the paper's loops take
      the LMI's gains, indi its effectiveness 1/J, lqr its input weights scaled to the
      airframe; se3's and px4's are any airframe's (accelerations; PX4's normalised units).
    - ``lead_shape(gains) -> tuple``: the leading batch shape of a parameter set (``()``
      for one set, ``(B,)`` for a batch of B sets; read off one leaf of known rank).
    - ``prepare(gains, uav, period) -> gains``: what the controller computes once from its
      parameters before a rollout (``period`` [s] of its attitude loop): an LQR's gain matrix
      from its weights, so the tuner moves the weights and the step does no synthesis;
      default the parameters unchanged. Called with batch-last parameters (trailing batch
      axes, as the state).
    - ``needs_accel``: whether ``position`` reads ``PositionInput.accel``: a bool, or a
      function of the parameters (a controller that reads it only with a mass estimator);
      :meth:`reads_accel` answers for a parameter set.
    - ``allocation(gains) -> Allocation``: the control allocation its flight stack runs
      (:mod:`agriuav_jax.flight.allocation`), from its static parameters; default the
      paper's per-rotor clip (px4: PX4's sequential desaturation with ``MC_AIRMODE``).
    """

    name: str
    params_type: type
    init: Callable
    hover_setpoint: Callable
    position: Callable
    attitude: Callable
    attitude_reference: Callable
    mass_belief: Callable
    trim_guess: Callable
    check: Callable
    to_dict: Callable
    from_dict: Callable
    seed: Callable
    lead_shape: Callable
    prepare: Callable = lambda gains, uav, period: gains  # noqa: E731
    needs_accel: bool | Callable = False
    allocation: Callable = lambda gains: CLIP  # noqa: E731
    doc: str = ""

    @classmethod
    def from_hooks(cls, hooks: Mapping, **fields) -> Controller:
        """The controller whose functions are a module's hooks: ``hooks`` is the module's
        ``globals()``, in which each function field ``F`` of this class is ``_F`` (and
        ``hover_setpoint``, which other modules call, may be public); ``fields`` give the
        rest (``name``, ``params_type``, ``seed``, ``lead_shape``, ``doc``,
        ``needs_accel``) and override a hook. ``attitude_reference`` defaults to the
        setpoint's ``attitude`` field, ``prepare`` to the parameters unchanged and
        ``allocation`` to the paper's clip. So a
        controller is a module and one registration line, with no list of its functions to
        keep in step.

        **Raises:** ``TypeError`` naming a function field the module lacks."""
        for f in dataclasses.fields(cls):
            if f.name in fields or f.type not in ("Callable", Callable):
                continue
            hook = hooks.get(f"_{f.name}")
            if hook is None and f.name in _PUBLIC_HOOKS:
                hook = hooks.get(f.name)
            if hook is not None:
                fields[f.name] = hook
            elif f.name == "attitude_reference":
                fields[f.name] = _setpoint_attitude
            elif f.default is dataclasses.MISSING:
                raise TypeError(f"controller {fields.get('name')!r}: no hook '_{f.name}'")
        return cls(**fields)

    def allocation_of(self, gains) -> Allocation:
        """The control allocation a rollout with ``gains`` runs: the one a gains file's
        ``"allocation"`` names (the parameters' static ``allocation``; ``px4``'s with the
        parameters' ``MC_AIRMODE`` where they have one, else 0), or the stack's own
        (:attr:`allocation`). **Raises:** ``ValueError`` for an unknown name."""
        override = getattr(gains, "allocation", None)
        if override is None:
            return self.allocation(gains)
        airmode = int(getattr(gains, "MC_AIRMODE", 0)) if override == "px4" else 0
        return Allocation(override, airmode)

    def reads_accel(self, gains) -> bool:
        """Whether ``position`` reads the accelerometer with these parameters."""
        return bool(self.needs_accel(gains) if callable(self.needs_accel) else self.needs_accel)

    def __repr__(self) -> str:
        return f"Controller({self.name!r})"


class MassMeasurement(NamedTuple):
    """What a mass (hover-thrust) estimator reads at a position update (batch last).

    - ``f_z`` (*batch) [m/s²]: the measured vertical specific force, ``a_z + g``.
    - ``thrust_z`` (*batch) [N]: the mean vertical part of the thrust the vehicle commanded
      since the last update (``U1 cos φ cos θ``, measured attitude); ``thrust`` (*batch)
      [N] the mean commanded thrust ``U1`` itself.
    - ``vel`` (3, *batch) [m/s]: the estimated velocity.
    - ``valid`` (*batch) bool: whether the interval held an attitude update (not at t = 0).
    """

    f_z: Array
    thrust_z: Array
    thrust: Array
    vel: Array
    valid: Array


@dataclasses.dataclass(frozen=True, eq=False)
class MassEstimator:
    """A mass estimator a controller can take (``estimator.kind`` in a gains file).

    - ``init(p, uav, batch_shape, dtype) -> state``; ``update(p, uav, state, meas:
      MassMeasurement, period) -> state`` at each position update of ``period`` [s];
      ``mass(p, uav, state) -> (*batch)`` the mass the controller uses [kg].
    - ``trim(p, uav, mass, state, period) -> state``: the state of a hover with ``mass``
      updated every ``period`` [s] (the linearisation's guess; default unchanged).
    - ``check(p, lead, prefix)``, ``to_dict(p)`` (with ``"kind"``), ``from_dict(data,
      where)``: as a controller's.
    """

    kind: str
    params_type: type
    init: Callable
    update: Callable
    mass: Callable
    check: Callable
    to_dict: Callable
    from_dict: Callable
    trim: Callable = lambda p, uav, mass, state, period: state  # noqa: E731

    def __repr__(self) -> str:
        return f"MassEstimator({self.kind!r})"
