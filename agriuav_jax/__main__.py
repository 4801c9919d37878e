"""``python -m agriuav_jax`` runs the ``agriuav`` command line."""

import sys

from .cli import main

sys.exit(main())
