"""penps_sim: the wheeled-mobile-robot simulator and the paper's experiments, as a library.

The public API (``docs/api.md``) is importable from here::

    from penps_sim import run_loop, circle

    run = run_loop(circle(10.0), kinematic="integrated", inner="pidmc", disturbance="32")
    print(run.ok, run.metrics["ISE"])

Installed from the folder ``sim/`` under the name ``penps_sim``; subpackages by concern:
``robot`` (kinematics, dynamics, plants, MuJoCo), ``control`` (kinematic laws, inner
controllers, kernel host loops), ``world`` (trajectories, maps, planner), ``loops`` (kinematic
and closed loop, metrics), ``experiments``, ``plotting``, ``bench`` and ``cli`` (``penps sim``,
registered with penps as the plug-in command ``sim``).

The simulator's kernels are ``@njit(cache=True)``: importing the package puts numba's code for
them in penps's cache folder (``$PENPS_CACHE/numba``) and makes numba treat a damaged cache
file as a miss (removed, recompiled, said in one line) instead of an error.
"""

from penps_sim import _kernel_cache  # noqa: F401 (first: before any kernel is decorated)
from penps_sim.control.registry import inner_names
from penps_sim.loops.closed_loop import (
    BACKENDS,
    COLUMNS,
    DISTURBANCES,
    STATUS_TEXT,
    LoopRun,
    run_loop,
)
from penps_sim.loops.track import KinematicRun, run_kinematic
from penps_sim.robot import mujoco_backend  # noqa: F401  (the plant "mujoco" of run_loop)
from penps_sim.world.maps import GridMap, MapError, load_map, resolve_map, shipped_maps
from penps_sim.world.planner import PlanError, PlannedPath, plan
from penps_sim.world.trajectories import (
    BUILDERS,
    Reference,
    TrajectoryError,
    by_name,
    circle,
    circle_lateral,
    figure_eight,
    from_csv,
    line,
    polyline,
    resolve,
    sine,
)

__all__ = [
    "BACKENDS",
    "BUILDERS",
    "COLUMNS",
    "DISTURBANCES",
    "STATUS_TEXT",
    "GridMap",
    "KinematicRun",
    "LoopRun",
    "MapError",
    "PlanError",
    "PlannedPath",
    "Reference",
    "TrajectoryError",
    "by_name",
    "circle",
    "circle_lateral",
    "figure_eight",
    "from_csv",
    "inner_names",
    "line",
    "load_map",
    "plan",
    "polyline",
    "resolve",
    "resolve_map",
    "run_kinematic",
    "run_loop",
    "shipped_maps",
    "sine",
]
