"""agriuav-jax: a differentiable JAX simulator of a load-carrying agricultural UAV.

This module is the public face: the names below are the stable API (docs/architecture.md,
"The public face"). Everything else lives in the folders of its layer, whose imports point
one way, highest first (the import-linter contract in ``pyproject.toml``)::

    cli                       the commands
    tuning                    gradient tuner, baselines, recipes
    mission                   plans, fields, tanks, doses; spraying, the paper's scenarios
    ensemble | analysis       Monte-Carlo and campaigns | certificates, STL, falsifier
    sim | gains               rollouts (pipeline, metrics) | the LMI, gains and .params files
    flight                    the flight software: controllers, estimators
    field                     conditions, wind, sensors, actuators, noise
    model                     the plant: parameters, vehicles, dynamics, payload, mass, references
    io | plots                the file basement | figures

A layer's ``__init__`` is its face; the paper's internals (``flight.laws``,
``model.dynamics``) stay in their modules. See ``SPEC.md`` (shared) and ``docs/`` for the
model and the decisions taken.
"""

from .analysis.certificate import Requirements as Requirements
from .analysis.certificate import certify as certify
from .ensemble.campaign import Campaign as Campaign
from .ensemble.campaign import run_campaign as run_campaign
from .ensemble.montecarlo import MonteCarloResult as MonteCarloResult
from .ensemble.montecarlo import run as monte_carlo
from .field.conditions import IDEAL as IDEAL
from .field.conditions import Conditions as Conditions
from .field.conditions import conditions_from_dict as conditions_from_dict
from .field.conditions import conditions_to_dict as conditions_to_dict
from .field.conditions import load_conditions as load_conditions
from .field.wind import sample_wind as sample_wind
from .flight import CONTROLLERS as CONTROLLERS
from .flight import AdaptiveGains as AdaptiveGains
from .flight import Controller as Controller
from .flight import IndiGains as IndiGains
from .flight import LQRGains as LQRGains
from .flight import MassEstimatorParams as MassEstimatorParams
from .flight import Px4Gains as Px4Gains
from .flight import SE3Gains as SE3Gains
from .flight import controller_of as controller_of
from .flight import get_controller as get_controller
from .flight.laws import ControllerConfig as ControllerConfig
from .flight.laws import Gains as Gains
from .gains.files import load_gains as load_gains
from .gains.files import save_gains as save_gains
from .gains.synthesis import Certificate as Certificate
from .gains.synthesis import LMIError as LMIError
from .gains.synthesis import synthesize as synthesize
from .mission.settings import FieldMission as FieldMission
from .mission.spray_campaign import SprayCampaign as SprayCampaign
from .mission.spray_campaign import run_spray_campaign as run_spray_campaign
from .mission.spraying import fly_field as fly_field
from .model.families import FamilyConfig as FamilyConfig
from .model.families import sample_profiles as sample_profiles
from .model.mass import SCENARIOS as SCENARIOS
from .model.mass import MassProfile as MassProfile
from .model.mass import load_mass_profile as load_mass_profile
from .model.mass import scenario as scenario
from .model.mass import stack_profiles as stack_profiles
from .model.params import UAVParams as UAVParams
from .model.reference import TRAJECTORIES as TRAJECTORIES
from .model.reference import Helix as Helix
from .model.reference import Hover as Hover
from .model.reference import Lawnmower as Lawnmower
from .model.reference import make_reference as make_reference
from .model.vehicle import Vehicle as Vehicle
from .model.vehicle import load_vehicle as load_vehicle
from .sim.metrics import Metrics as Metrics
from .sim.metrics import MetricsConfig as MetricsConfig
from .sim.metrics import metrics_to_dict as metrics_to_dict
from .sim.rollout import SimConfig as SimConfig
from .sim.rollout import Solution as Solution
from .sim.rollout import initial_state as initial_state
from .sim.rollout import simulate as simulate
from .sim.rollout import simulate_batch as simulate_batch
from .tuning.train import train as tune

__version__ = "0.1.0"

#: The stable public names (tests/test_architecture.py checks this list against the module).
__all__ = [
    # rollouts
    "simulate",
    "simulate_batch",
    "initial_state",
    "SimConfig",
    "Solution",
    "Metrics",
    "MetricsConfig",
    "metrics_to_dict",
    # the plant and what it flies
    "UAVParams",
    "Vehicle",
    "load_vehicle",
    "MassProfile",
    "SCENARIOS",
    "scenario",
    "stack_profiles",
    "load_mass_profile",
    "FamilyConfig",
    "sample_profiles",
    "Helix",
    "Hover",
    "Lawnmower",
    "TRAJECTORIES",
    "make_reference",
    # the field
    "Conditions",
    "IDEAL",
    "load_conditions",
    "conditions_from_dict",
    "conditions_to_dict",
    "sample_wind",
    # controllers: the registry and every controller's parameter type
    "CONTROLLERS",
    "Controller",
    "get_controller",
    "controller_of",
    "ControllerConfig",
    "Gains",
    "AdaptiveGains",
    "SE3Gains",
    "LQRGains",
    "Px4Gains",
    "IndiGains",
    "MassEstimatorParams",
    # design, certificate, tuning
    "synthesize",
    "Certificate",
    "LMIError",
    "certify",
    "Requirements",
    "tune",
    # gains files
    "load_gains",
    "save_gains",
    # ensembles and missions
    "monte_carlo",
    "MonteCarloResult",
    "run_campaign",
    "Campaign",
    "fly_field",
    "FieldMission",
    "run_spray_campaign",
    "SprayCampaign",
]
