"""The public entry point of the closed loop: :func:`run_loop`, everything by name.

One call runs the full loop of Fig. 2 (:mod:`penps_sim.loops.closed_loop`) on a reference
trajectory and returns a :class:`~penps_sim.loops.closed_loop.LoopRun` (the recorded arrays,
the metrics and the status). Controllers, backends and disturbances are named as on the
command line (``penps sim track --inner NAME --backend NAME --disturbance NAME``); parameters
are plain mappings, validated with one-line errors naming the parameter::

    from penps_sim import run_loop, circle

    run = run_loop(circle(10.0), inner="pidmc", disturbance="32")
    run.ok, run.metrics["ISE"], run.col("v")

Nothing here keeps state between calls: two calls with the same arguments give the same run.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from penps_sim.control import kinematic as kc
from penps_sim.loops import closed_loop as cl
from penps_sim.robot import dynamics as dyn
from penps_sim.world.trajectories import Reference, resolve

#: The plants the loop can drive: the equations (17)-(19), or a MuJoCo model of the robot.
BACKENDS: tuple[str, ...] = ("equations", "mujoco")

#: The named disturbance scenarios of :func:`penps_sim.robot.dynamics.disturbance_params`.
DISTURBANCES: tuple[str, ...] = ("none", "32")

#: An inner controller for :func:`run_loop`: a name of :func:`inner_names`, or a factory
#: called once per channel that returns a controller object (with ``kernel`` and ``reset()``,
#: e.g. a :class:`penps_sim.control.inner.PIDMC` or a compiled :class:`penps.runtime.System`)
#: or a ready :class:`~penps_sim.loops.closed_loop.InnerKernel`.
Inner = str | Callable[[], Any]


def inner_names() -> list[str]:
    """The inner controllers :func:`run_loop` knows by name."""
    return cl.inner_names()


def _channel(inner: Inner, params: Mapping[str, float]) -> cl.InnerKernel:
    if isinstance(inner, str):
        return cl.make_inner(inner, **dict(params))
    if params:
        raise ValueError("inner_params need an inner controller given by name")
    obj = inner()
    if isinstance(obj, cl.InnerKernel):
        return obj
    return cl.adapt(getattr(obj, "NAME", type(obj).__name__), obj)


def _finite(what: str, values: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in values.items():
        if isinstance(value, str):
            out[name] = value
            continue
        x = float(value)
        if math.isnan(x):
            raise ValueError(f"{what} {name} must be a number, got {value!r}")
        out[name] = x
    return out


def run_loop(
    reference: Reference | str,
    *,
    kinematic: str = "integrated",
    inner: Inner = "pidmc",
    backend: str = "equations",
    disturbance: str | Mapping[str, float] = "none",
    kinematic_params: Mapping[str, float | str] | None = None,
    inner_params: Mapping[str, float] | None = None,
    shaping: Mapping[str, float] | None = None,
    robot: Mapping[str, float] | None = None,
    initial_pose: Sequence[float] | None = None,
    initial_velocity: Sequence[float] = (0.0, 0.0),
    seed: int = 0,
    record: bool = True,
) -> cl.LoopRun:
    """Run the full loop once and return its :class:`~penps_sim.loops.closed_loop.LoopRun`.

    - ``reference``: a :class:`~penps_sim.world.trajectories.Reference`, or a trajectory name
      or CSV file (:func:`penps_sim.world.trajectories.resolve`, dt = 1 ms);
    - ``kinematic``: ``classic`` (5), ``feedforward`` (9) or ``integrated`` (10), with
      ``kinematic_params`` overriding the paper's gains
      (:data:`penps_sim.control.kinematic.PARAM_NAMES`);
    - ``inner``: the inner controller on both channels (:data:`Inner`): ``pidmc`` (the
      compiled membrane model), ``pidmc-hand`` (the hand-written law), ``pid``, ``hebb``,
      ``positional``, ``nnsmc``; ``inner_params`` override its parameters;
    - ``backend``: ``equations`` or ``mujoco`` (:data:`BACKENDS`);
    - ``disturbance``: ``none``, ``32`` (the variations (32), a torque pulse, sensor noise)
      or a mapping of :data:`penps_sim.robot.dynamics.DIST_NAMES` to values; ``seed`` seeds
      the sensor noise;
    - ``shaping``: inner-loop shaping overrides (:data:`penps_sim.loops.closed_loop.LOOP_NAMES`)
      on top of the defaults for ``inner``;
    - ``robot``: robot parameter overrides (:data:`penps_sim.robot.dynamics.ROBOT_NAMES`,
      equations backend only; MuJoCo simulates its own model of the Table 2 robot);
    - ``initial_pose`` defaults to the reference's, the robot starts with ``initial_velocity``
      (v, w); ``record=False`` keeps only the last sample (for timing), without metrics.

    Raises ValueError for an unknown name or a bad value, ImportError for ``mujoco`` without
    the mujoco package. A run that fails (an inner controller's runtime error, a non-finite
    value) is returned with ``ok`` False and ``status_text`` saying why.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r} (choose from {', '.join(BACKENDS)})")
    ref = resolve(reference) if isinstance(reference, str) else reference
    if isinstance(disturbance, str) and disturbance not in DISTURBANCES:
        raise ValueError(
            f"unknown disturbance {disturbance!r} (choose from {', '.join(DISTURBANCES)})"
        )
    kparams = kc.params_from(kinematic, _finite("kinematic parameter", kinematic_params or {}))
    dist = dyn.disturbance_params(
        disturbance if isinstance(disturbance, str) else dict(disturbance)
    )
    iparams = _finite("inner parameter", inner_params or {})
    name = inner if isinstance(inner, str) else "custom"
    loop = cl.loop_params(name if name in cl.inner_names() else "pidmc", **dict(shaping or {}))
    iv = _channel(inner, iparams)
    iw = _channel(inner, iparams)
    if len(initial_velocity) != 2:
        raise ValueError("initial_velocity is (v, w)")
    if initial_pose is not None and len(initial_pose) != 3:
        raise ValueError("initial_pose is (x, y, theta)")
    if backend == "mujoco":
        if robot:
            raise ValueError("robot parameters need the equations backend (MuJoCo has its own)")
        if not record:
            raise ValueError("the mujoco backend always records its run")
        if any(float(c) != 0.0 for c in initial_velocity):
            raise ValueError("the mujoco backend starts the robot at rest")
        from penps_sim.robot.mujoco_backend import run_mujoco

        run = run_mujoco(
            ref, name, kinematic, kparams=kparams, loop=loop, dist=dist,
            initial_pose=initial_pose, seed=seed, inner_v=iv, inner_w=iw,
        )  # fmt: skip
    else:
        run = cl.run_loop(
            ref, name, kinematic, kparams=kparams, loop=loop,
            robot=dyn.robot_params(**_finite("robot parameter", robot or {})), dist=dist,
            initial_pose=initial_pose, initial_velocity=initial_velocity, seed=seed,
            inner_v=iv, inner_w=iw, record=record,
        )  # fmt: skip
    return run
