"""The seed of this test run's generated models, printed in pytest's header.

Property tests that build models (each one costs a numba compile) draw them from this seed,
so every run explores new models; ``PENPS_TEST_SEED=<n> python -m pytest ...`` replays the
models of the run that printed ``n``.
"""

from __future__ import annotations

import os
import random

ENV = "PENPS_TEST_SEED"
RUN_SEED = int(os.environ.get(ENV) or random.SystemRandom().randrange(2**32))
# pytest-xdist's workers inherit the environment: every worker draws the models of one seed
os.environ[ENV] = str(RUN_SEED)


def reproduce_line() -> str:
    return f"{ENV}={RUN_SEED} (set it to draw the same generated models again)"
