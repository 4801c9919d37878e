"""The plant: the vehicle's parameters and body, what it carries, and what it is asked to fly.

- :mod:`~agriuav_jax.model.params`: :class:`UAVParams` (SPEC §3, paper Table 2 completed).
- :mod:`~agriuav_jax.model.vehicle`: vehicles, from a preset or a TOML file, with their mass
  ranges, spray boom and moving payload parts (docs/vehicles.md).
- :mod:`~agriuav_jax.model.dynamics`: rotation, ``W(Θ)``, drag, gyroscopic torque, the '+'
  mixer with saturation, ``state_derivative``, RK4/Euler (SPEC §1–§2, paper eq. 9–25).
- :mod:`~agriuav_jax.model.payload`: payload parts that move (a tank's slosh, a slung load)
  coupled to the rigid body by Newton–Euler; off by default.
- :mod:`~agriuav_jax.model.mass`: piecewise-linear payload-mass profiles m(t), mass files and
  the paper's four scenarios (SPEC §4).
- :mod:`~agriuav_jax.model.families`: the Monte-Carlo families of payload histories and their
  seeded sampler (SPEC §4).
- :mod:`~agriuav_jax.model.reference`: helix, hover and lawnmower references [m, m/s, m/s²]
  in {E} (SPEC §5).
"""

from .families import FAMILIES as FAMILIES
from .families import FamilyConfig as FamilyConfig
from .families import sample_profiles as sample_profiles
from .mass import SCENARIOS as SCENARIOS
from .mass import MassProfile as MassProfile
from .mass import load_mass_profile as load_mass_profile
from .mass import scenario as scenario
from .mass import stack_profiles as stack_profiles
from .params import UAVParams as UAVParams
from .reference import TRAJECTORIES as TRAJECTORIES
from .reference import Helix as Helix
from .reference import Hover as Hover
from .reference import Lawnmower as Lawnmower
from .reference import make_reference as make_reference
from .vehicle import PRESETS as PRESETS
from .vehicle import Vehicle as Vehicle
from .vehicle import load_vehicle as load_vehicle

__all__ = [
    "FAMILIES",
    "FamilyConfig",
    "sample_profiles",
    "SCENARIOS",
    "MassProfile",
    "load_mass_profile",
    "scenario",
    "stack_profiles",
    "UAVParams",
    "TRAJECTORIES",
    "Helix",
    "Hover",
    "Lawnmower",
    "make_reference",
    "PRESETS",
    "Vehicle",
    "load_vehicle",
]
