"""``python -m sim ARGS``: the same as ``penps sim ARGS``."""

import sys

from sim.cli import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:], prog="python -m sim"))
