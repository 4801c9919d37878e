"""Physical parameters of the UAV (SPEC §3, paper Table 2 completed).

:class:`UAVParams` is an immutable pytree: every number is a leaf, so a batch of airframes
is one ``vmap`` over a batched ``UAVParams`` and gradients with respect to a parameter work.
The defaults are SPEC §3's; each field's comment gives its unit and source.
"""

from __future__ import annotations

import dataclasses

import jax

__all__ = ["UAVParams", "ALTERNATIVE_AIRFRAME_MASS"]

#: Table 2 prints 1.79 kg, which conflicts with the 1.121 kg of every paper scenario
#: (SPEC §9.8). Kept as a documented alternative nominal mass: ``UAVParams(m_hat=1.79)``.
ALTERNATIVE_AIRFRAME_MASS = 1.79


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class UAVParams:
    """Quadrotor parameters, SI units (SPEC §3).

    **Fields** (all scalars, float):

    - ``m_hat``: nominal (airframe) mass known to the controller [kg]; paper §4 scenarios.
    - ``Ixx, Iyy``: moments of inertia [kg m²]; Table 2.
    - ``Izz``: yaw moment of inertia [kg m²]; missing in Table 2, Ixx + Iyy (SPEC §9.8).
    - ``arm``: arm length l [m]; Table 2.
    - ``drag_coeff``: pneumatic (drag) coefficient C [-]; Table 2.
    - ``Sx, Sy, Sz``: windward areas [m²]; Table 2.
    - ``rho``: air density [kg/m³]; Table 2 (printed "Kg/m", SPEC §9.8).
    - ``g``: gravity [m/s²].
    - ``b``: rotor thrust coefficient [N s²]; assumption, max thrust ≈ 2× the weight at 3 kg.
    - ``d``: rotor drag-torque coefficient [N m s²]; assumption (d/b = 0.025 m).
    - ``J_rp``: rotor + propeller inertia [kg m²]; assumption.
    - ``omega_max``: maximum rotor speed [rad/s]; assumption.
    - ``inertia_scales_with_mass``: static flag. ``False`` (default, the paper's model):
      the payload changes the mass only. ``True``: J scales with ``m(t) / m_hat``.
    - ``payload``: the payload part that moves (issue 21, docs/vehicles.md): a
      :class:`~agriuav_jax.model.payload.Tank` (the payload is its liquid, whose first slosh mode
      is simulated), a :class:`~agriuav_jax.model.payload.Slung` load, or ``None`` (default, the
      paper's rigid payload). Vehicles set it (``[tank]``, ``[slung]`` of a vehicle file).
    """

    m_hat: float = 1.121
    Ixx: float = 0.03
    Iyy: float = 0.03
    Izz: float = 0.06
    arm: float = 0.2
    drag_coeff: float = 0.221
    Sx: float = 0.1
    Sy: float = 0.1
    Sz: float = 0.2
    rho: float = 1.293
    g: float = 9.81
    b: float = 3.0e-5
    d: float = 7.5e-7
    J_rp: float = 6.0e-5
    omega_max: float = 700.0
    inertia_scales_with_mass: bool = dataclasses.field(default=False, metadata=dict(static=True))
    payload: object = None

    def validate(self) -> UAVParams:
        """Raise ``ValueError`` naming the field when a concrete value is not physical."""
        for f in dataclasses.fields(self):
            if f.name in ("inertia_scales_with_mass", "payload"):
                continue
            v = getattr(self, f.name)
            try:
                v = float(v)
            except TypeError:  # traced or batched: checked by the caller, not here
                continue
            if not (v == v) or v in (float("inf"), float("-inf")) or v <= 0.0:
                raise ValueError(f"UAVParams.{f.name} must be finite and > 0, got {v!r}")
        return self
