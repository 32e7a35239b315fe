"""``python -m penps.cli``: the ``penps`` command."""

import sys

from . import main

sys.exit(main())
