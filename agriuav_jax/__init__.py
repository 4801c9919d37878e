"""agriuav-jax: a differentiable JAX simulator of a load-carrying agricultural UAV.

The public API is re-exported here; the implementation lives in modules and packages whose
folders say where each part lives, in layers whose imports point one way (highest first;
the import-linter contract in ``pyproject.toml``, docs/architecture.md)::

    cli
    tuning | campaign | recipe
    analysis : falsify : montecarlo : paper : plots
    simulate | synthesis | gains_file        (synthesis: NumPy/cvxpy, outside jit)
    pipeline | autopilot                     (the step's stages)
    flight                                   (controllers, estimators)
    field                                    (conditions, wind, sensors, actuators, noise)
    dynamics : payload : vehicle             (the plant)
    _math : families : mass : metrics : params : reference : stl
    io                                       (the file basement)

See ``SPEC.md`` (shared) and ``docs/`` for the model and the decisions taken.
"""

from . import campaign as campaign
from . import montecarlo as montecarlo
from . import tuning as tuning
from .analysis import certify as certify
from .analysis import linearize as linearize
from .dynamics import allocate as allocate
from .dynamics import euler_rate_matrix as euler_rate_matrix
from .dynamics import mixer_inverse as mixer_inverse
from .dynamics import mixer_matrix as mixer_matrix
from .dynamics import rotation_matrix as rotation_matrix
from .dynamics import rotor_wrench as rotor_wrench
from .dynamics import state_derivative as state_derivative
from .field.conditions import IDEAL as IDEAL
from .field.conditions import Conditions as Conditions
from .field.conditions import conditions_from_dict as conditions_from_dict
from .field.conditions import conditions_to_dict as conditions_to_dict
from .field.conditions import load_conditions as load_conditions
from .field.noise import rollout_keys as rollout_keys
from .field.wind import sample_wind as sample_wind
from .flight.laws import ControllerConfig as ControllerConfig
from .flight.laws import ControllerState as ControllerState
from .flight.laws import Gains as Gains
from .flight.laws import attitude_control as attitude_control
from .flight.laws import memberships as memberships
from .flight.laws import pid_gain_matrix as pid_gain_matrix
from .flight.laws import position_control as position_control
from .flight.laws import rule_vertices as rule_vertices
from .mass import SCENARIOS as SCENARIOS
from .mass import MassProfile as MassProfile
from .mass import scenario as scenario
from .mass import stack_profiles as stack_profiles
from .metrics import Metrics as Metrics
from .metrics import MetricsConfig as MetricsConfig
from .metrics import metrics_to_dict as metrics_to_dict
from .params import UAVParams as UAVParams
from .reference import TRAJECTORIES as TRAJECTORIES
from .reference import Helix as Helix
from .reference import Hover as Hover
from .reference import Lawnmower as Lawnmower
from .reference import make_reference as make_reference
from .simulate import SimConfig as SimConfig
from .simulate import Solution as Solution
from .simulate import initial_state as initial_state
from .simulate import simulate as simulate
from .simulate import simulate_batch as simulate_batch
from .synthesis import Certificate as Certificate
from .synthesis import LMIError as LMIError
from .synthesis import synthesize as synthesize

__version__ = "0.1.0"
