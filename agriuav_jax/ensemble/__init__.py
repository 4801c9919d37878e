"""Ensembles: many rollouts over drawn payload histories and conditions (docs/monte-carlo.md).

- :mod:`~agriuav_jax.ensemble.montecarlo`: sharded, chunked Monte-Carlo over a family's
  profiles, multi-process start-up, statistics.
- :mod:`~agriuav_jax.ensemble.campaign`: a run on disk: chunks persisted as they finish,
  resume, bounded-memory assembly.
"""

from .campaign import Campaign as Campaign
from .campaign import run_campaign as run_campaign
from .montecarlo import MonteCarloResult as MonteCarloResult
from .montecarlo import iter_chunks as iter_chunks
from .montecarlo import run as run
from .montecarlo import summarize as summarize

__all__ = ["Campaign", "run_campaign", "MonteCarloResult", "iter_chunks", "run", "summarize"]
