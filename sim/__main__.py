"""``python -m penps_sim ARGS``: the same as ``penps sim ARGS``."""

import sys

from penps_sim.cli.main import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:], prog="python -m penps_sim"))
