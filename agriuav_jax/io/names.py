"""The names of settings in error messages (issue 48 §3).

The library names a setting as a Python user passed it: a field of its settings type
(``FieldMission.refill``, ``SprayWeather.wind_max``) or a function's argument
(``resume=True``, ``init_distributed.process_id``). A front end says the same message in its
own words: the CLI with its flags (``--refill``, ``--resume``), a recipe with its keys
(``deposit.wind_max``). :func:`in_own_words` rewrites the names it is given and leaves the
rest of the message as it is.
"""

from __future__ import annotations

import re
from collections.abc import Mapping

__all__ = ["in_own_words"]


def in_own_words(exc: ValueError, names: Mapping[str, str]) -> ValueError:
    """``exc`` with each name of ``names`` (``{"FieldMission.refill": "--refill"}``) that
    stands whole in its message replaced by its own word, the longest names first; the same
    exception, unchanged, where nothing is renamed."""
    text = str(exc)
    new = text
    for name in sorted(names, key=len, reverse=True):
        new = re.sub(rf"(?<![\w.]){re.escape(name)}(?![\w])", names[name].replace("\\", r"\\"), new)
    return exc if new == text else ValueError(new)
