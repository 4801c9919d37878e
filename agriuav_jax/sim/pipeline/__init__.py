"""The simulator's step as a pipeline of named pure stages (SPEC §2, §6, §7)::

    environment → sense → estimate → guide → control → allocate → actuate → integrate → record

One module a stage. Each has a ``make_*`` that takes the static settings once (the
conditions and their loop rates, the vehicle, the controller) and returns the stage's pure
functions, batch last like the rollout's state. An effect that is off is the stage's
identity: no wind, the true state for the sensors, no estimator, rotors at their command.
So the paper's ideal plant and the field plant are one pipeline, and
:func:`agriuav_jax.sim.rollout.make_stepper` wires it without a branch on either.

- :mod:`.environment`: the air's velocity over the step (mean wind, gusts, Dryden).
- :mod:`.sense`: the true state a vehicle's sensors see, and what they measure of it (GNSS
  fixes with their rate and delay, the accelerometer, the IMU).
- :mod:`.estimate`: what the flight software believes the position and velocity are (the
  latest fix, or the Kalman filter).
- :mod:`.guide`: what the flight software does to the mission's reference before its
  position loop reads it (nothing, or drift compensation from its own wind estimate).
- :mod:`.control`: the flight software at its loop rates: sense → estimate → position loop
  at a position update, IMU → attitude loop → allocate at an attitude update, held between
  (the controller is any registered one, called through its interface).
- :mod:`.allocate`: the wanted wrench to rotor-speed commands (the mixer and its clip).
- :mod:`.actuate`: the rotors between command and thrust (instant, or a first-order lag).
- :mod:`.integrate`: the plant's state (rigid body and moving payload parts) and one
  fixed step of the integrator.
- :mod:`.record`: the metrics' sums (SPEC §7), the divergence test and the freeze.

The stages sit between the physics and flight software below them and
:mod:`agriuav_jax.sim.rollout` (the rollout's scans) above them (``pyproject.toml``'s
import contract).
"""

from .actuate import Actuators as Actuators
from .actuate import make_actuators as make_actuators
from .allocate import make_allocation as make_allocation
from .control import FlightSoftware as FlightSoftware
from .control import make_flight_software as make_flight_software
from .environment import Environment as Environment
from .environment import make_environment as make_environment
from .estimate import Estimator as Estimator
from .estimate import make_estimator as make_estimator
from .guide import Guidance as Guidance
from .guide import make_guidance as make_guidance
from .integrate import Plant as Plant
from .integrate import make_plant as make_plant
from .record import Recorder as Recorder
from .record import make_recorder as make_recorder
from .record import premise_excess as premise_excess
from .sense import Measurement as Measurement
from .sense import Sensors as Sensors
from .sense import Truth as Truth
from .sense import make_observer as make_observer
from .sense import make_sensors as make_sensors
