"""`python -m jaxframes.trajectory`: see `jaxframes._trajectory_cli`."""

import sys

from .._trajectory_cli import main

sys.exit(main())
