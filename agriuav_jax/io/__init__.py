"""The file basement (the lowest layer): input files read with errors that name them, and
results written atomically (docs/architecture.md).

- :mod:`~agriuav_jax.io.files`: atomic JSON/NPZ/NPY/CSV writes, numbers checked by
  :func:`as_number`, loaders wrapped by :func:`user_file`, output directories and their locks.
- :mod:`~agriuav_jax.io.names`: the names of settings in messages (``Owner.field`` in the
  library, said in a front end's own words by :func:`in_own_words`).
"""

from .files import MAX_INPUT_BYTES as MAX_INPUT_BYTES
from .files import as_number as as_number
from .files import as_numbers as as_numbers
from .files import atomic_write as atomic_write
from .files import check_input_file as check_input_file
from .files import check_output_dir as check_output_dir
from .files import check_output_file as check_output_file
from .files import claim_output as claim_output
from .files import load_settings as load_settings
from .files import output_dir as output_dir
from .files import read_json as read_json
from .files import read_tables as read_tables
from .files import read_text_file as read_text_file
from .files import release_outputs as release_outputs
from .files import short_repr as short_repr
from .files import user_file as user_file
from .files import write_csv as write_csv
from .files import write_json as write_json
from .files import write_npy as write_npy
from .files import write_npz as write_npz
from .names import in_own_words as in_own_words

__all__ = [
    "atomic_write",
    "write_json",
    "write_npz",
    "write_npy",
    "check_output_dir",
    "check_output_file",
    "claim_output",
    "release_outputs",
    "as_number",
    "as_numbers",
    "short_repr",
    "user_file",
    "read_text_file",
    "check_input_file",
    "MAX_INPUT_BYTES",
    "read_json",
    "read_tables",
    "load_settings",
    "write_csv",
    "output_dir",
    "in_own_words",
]
