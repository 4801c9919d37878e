"""Ensembles: many rollouts over drawn payload histories and conditions (docs/monte-carlo.md).

- :mod:`~agriuav_jax.ensemble.chunks`: the one chunk loop: a compiled batch function mapped
  over a campaign's draws (padding, sharding, resume's skips) and the run record.
- :mod:`~agriuav_jax.ensemble.montecarlo`: sharded, chunked Monte-Carlo over a family's
  profiles, multi-process start-up, statistics.
- :mod:`~agriuav_jax.ensemble.campaign`: a run on disk: chunks persisted as they finish,
  resume, bounded-memory assembly.
"""

from .campaign import Campaign as Campaign
from .campaign import run_campaign as run_campaign
from .chunks import map_chunks as map_chunks
from .montecarlo import MonteCarloResult as MonteCarloResult
from .montecarlo import iter_chunks as iter_chunks
from .montecarlo import run as run
from .montecarlo import summarize as summarize

__all__ = [
    "Campaign",
    "run_campaign",
    "map_chunks",
    "MonteCarloResult",
    "iter_chunks",
    "run",
    "summarize",
]
