"""The field: the world around the vehicle and its hardware (docs/field-conditions.md).

- :mod:`~agriuav_jax.field.conditions`: the ``Conditions`` pytree, the ``ideal`` and
  ``field`` presets, TOML files, the loop and sensor schedule.
- :mod:`~agriuav_jax.field.wind`: mean wind, 1 − cos gusts, Dryden turbulence.
- :mod:`~agriuav_jax.field.sensors`: GNSS fixes (rate, delay, noise) and the IMU.
- :mod:`~agriuav_jax.field.actuators`: the rotors' first-order lag.
- :mod:`~agriuav_jax.field.noise`: per-rollout noise streams.

What the vehicle's computer makes of the sensors (the state estimate, the controllers, the
mass estimate) is the flight software, :mod:`agriuav_jax.flight`.
"""
