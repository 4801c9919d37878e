"""agriuav-jax: a differentiable JAX simulator of a load-carrying agricultural UAV.

The public API is re-exported here; the implementation lives in private-by-convention
modules whose imports point one way::

    cli -> plots, io -> simulate -> controllers, dynamics, mass, reference, metrics -> params
    synthesis (NumPy/cvxpy, outside the jitted path) -> controllers, params

See ``SPEC.md`` (shared) and ``docs/`` for the model and the decisions taken.
"""

from .controllers import (
    ControllerConfig as ControllerConfig,
    ControllerState as ControllerState,
    Gains as Gains,
    attitude_control as attitude_control,
    memberships as memberships,
    pid_gain_matrix as pid_gain_matrix,
    position_control as position_control,
    rule_vertices as rule_vertices,
)
from .dynamics import (
    allocate as allocate,
    euler_rate_matrix as euler_rate_matrix,
    mixer_inverse as mixer_inverse,
    mixer_matrix as mixer_matrix,
    rotation_matrix as rotation_matrix,
    rotor_wrench as rotor_wrench,
    state_derivative as state_derivative,
)
from .mass import SCENARIOS as SCENARIOS, MassProfile as MassProfile, scenario as scenario
from .mass import stack_profiles as stack_profiles
from .metrics import Metrics as Metrics, MetricsConfig as MetricsConfig
from .metrics import metrics_to_dict as metrics_to_dict
from .params import UAVParams as UAVParams
from .reference import TRAJECTORIES as TRAJECTORIES, Helix as Helix, Hover as Hover
from .reference import Lawnmower as Lawnmower, make_reference as make_reference
from .simulate import SimConfig as SimConfig, Solution as Solution, initial_state as initial_state
from .simulate import simulate as simulate, simulate_batch as simulate_batch
from .synthesis import Certificate as Certificate, LMIError as LMIError
from .synthesis import synthesize as synthesize

__version__ = "0.1.0"
