"""Imported first by the package: numba's code for the simulator's ``cache=True`` kernels is
kept in penps's cache folder (``$PENPS_CACHE/numba``, :func:`penps.engines.jit.own_numba_cache`),
with a damaged file removed and rebuilt in one line. numba chooses a function's cache folder
when the function is decorated, so this runs before any kernel module is imported."""

import os

from penps.engines.jit import own_numba_cache

own_numba_cache(os.path.dirname(os.path.abspath(__file__)))
