"""``python -m planning``: the ``physplan`` command line."""

import sys

from planning.cli import main

sys.exit(main())
