"""``python -m penps.lsp``: the language server over stdio (as ``penps lsp``)."""

import sys

from .server import main

sys.exit(main())
