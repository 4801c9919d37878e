"""The closed loop analysed (docs/certificate.md).

- :mod:`~agriuav_jax.analysis.linearize`: the simulator's exact step linearised at a hover
  trim over a hyperperiod of the loops (``jacfwd``), with any registered controller.
- :mod:`~agriuav_jax.analysis.margins`: gain, phase, delay and disk margins at the plant
  input of the lifted loop, and a certified lower bound of the multi-loop disk margin.
- :mod:`~agriuav_jax.analysis.lyapunov`: a common Lyapunov matrix of a mass grid's
  hyperperiod matrices over a window (Lyapunov equations first, then an SDP).
- :mod:`~agriuav_jax.analysis.certify`: decay rates, the common Lyapunov matrix and margins
  over a mass range: the closed-loop certificate.
"""
