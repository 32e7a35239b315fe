"""A swarm: N robots in one numba host loop, their inner loops one composed membrane system.

Each robot runs the full loop of Fig. 2 (:mod:`penps_sim.loops.closed_loop`) on its own
reference from its own start pose. Its two inner controllers are instances of the composed
model ``models/examples/robot_swarm.penps`` (2 N copies of PIDMC, ``use "../pidmc.penps"
as v[i]`` and ``as w[i]``): robot ``r``'s v loop is ``v[r]``, its w loop ``w[r]``, both with
the learning rate ``zeta1 = 12 + 2 r`` and the robot loop's weight floor. Per 1 ms sample the
loop computes every robot's inputs (the first half of
:func:`~penps_sim.loops.closed_loop.controller_sample`), makes one kernel-contract call
``sample(buf, ibuf, inputs, outputs)`` for the whole swarm (inputs ``v[0]``'s three,
``w[0]``'s three, ``v[1]``'s, ...; outputs ``v[0].Ucur``, ``w[0].Ucur``, ..., as the model's
host interface lists them), then turns every robot's outputs into torques and advances its
dynamics (the second half, and :func:`~penps_sim.loops.closed_loop.plant_sample`).

A composed instance samples as its controller does alone (PIDMC always takes 4 steps, and
the swarm's sample ends when all have), and every robot goes through the very functions of
the single-robot loop in the same order, so robot ``r`` of a swarm run is bit for bit the
single-robot run ``run_loop(reference_r, inner="pidmc", inner_params={"zeta1": 12 + 2 r},
initial_pose=start_r)`` (:mod:`penps_sim.experiments.swarm` checks it).

The sensors are noiseless (the seeded sensor noise of :mod:`penps_sim.robot.dynamics` is one
generator, whose draws N robots would share in another order than one robot alone).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from penps_sim.control import kinematic as kc
from penps_sim.control.kernels import specialise
from penps_sim.control.registry import DEFAULT_INNER_PARAMS
from penps_sim.loops import closed_loop as cl
from penps_sim.robot import dynamics as dyn
from penps_sim.world.trajectories import Reference

#: Engines that run the composed model inside a numba loop (``auto`` picks by its size:
#: :func:`penps.runtime.choose_engine`; the interpreter cannot be called from numba).
ENGINES: tuple[str, ...] = ("auto", "jit", "array")

#: The slots of a swarm run's ``status``: code (:data:`penps_sim.loops.closed_loop.STATUS_TEXT`),
#: sample, robot (-1 when the composed system's sample failed, for the whole swarm).
S_CODE, S_SAMPLE, S_ROBOT = range(3)


@njit(cache=True, inline="always")
def simulate_swarm(
    kind: int,
    xr: np.ndarray,
    yr: np.ndarray,
    thr: np.ndarray,
    vr: np.ndarray,
    wr: np.ndarray,
    vrdot: np.ndarray,
    kparams: np.ndarray,
    dt: float,
    state0: np.ndarray,
    robot: np.ndarray,
    dist: np.ndarray,
    loop: np.ndarray,
    sample: Any,
    buf: np.ndarray,
    ibuf: np.ndarray,
    slots_v: np.ndarray,
    slots_w: np.ndarray,
    out: np.ndarray,
    status: np.ndarray,
) -> int:
    """Run ``R`` robots together over every reference sample (equations backend, no noise).

    The references are arrays of shape ``(R, n)``, ``state0`` is ``(R, 5)`` (``x, y, theta,
    v, w`` per robot), ``slots_v``/``slots_w`` are ``(R, S)`` (the slots of ``buf`` where
    robot ``r``'s v and w instances keep their last output, for the anti-windup clamp),
    ``out`` is ``(R, n, N_COLS)``. ``sample`` runs all ``2 R`` instances (inputs ``6 R``:
    robot ``r``'s v inputs at ``6 r``, its w inputs at ``6 r + 3``; outputs ``2 R``: v at
    ``2 r``, w at ``2 r + 1``). ``status`` receives :data:`S_CODE`, :data:`S_SAMPLE`,
    :data:`S_ROBOT`. Returns the number of samples run; allocates nothing per sample.
    """
    n_robots = xr.shape[0]
    n = xr.shape[1]
    pose = np.empty((n_robots, 3))
    vel = np.empty((n_robots, 2))
    for r in range(n_robots):
        pose[r, 0] = state0[r, 0]
        pose[r, 1] = state0[r, 1]
        pose[r, 2] = state0[r, 2]
        vel[r, 0] = state0[r, 3]
        vel[r, 1] = state0[r, 4]
    inputs = np.zeros(6 * n_robots)
    outputs = np.zeros(2 * n_robots)
    mem = np.zeros((n_robots, cl.N_MEM))
    io = np.zeros((n_robots, cl.N_IO))
    substeps = max(1, int(loop[cl.SUBSTEPS]))
    status[S_CODE] = cl.OK
    status[S_SAMPLE] = -1
    status[S_ROBOT] = -1
    for k in range(n):
        for r in range(n_robots):
            cl.controller_inputs(
                kind, xr[r, k], yr[r, k], thr[r, k], vr[r, k], wr[r, k], vrdot[r, k], kparams,
                dt, pose[r], vel[r, 0], vel[r, 1], loop, mem[r], inputs[6 * r : 6 * r + 3],
                inputs[6 * r + 3 : 6 * r + 6], io[r],
            )  # fmt: skip
        steps = sample(buf, ibuf, inputs, outputs)
        if steps < 0:
            status[S_CODE] = cl.INNER_FAILED
            status[S_SAMPLE] = k
            return k
        for r in range(n_robots):
            cl.controller_torques(
                outputs[2 * r], outputs[2 * r + 1], robot, loop, buf, slots_v[r], buf,
                slots_w[r], io[r],
            )  # fmt: skip
            # both channels ran `steps` steps (in lockstep), as each does alone
            io[r, cl.IO_STEPS] = 2 * steps
        for r in range(n_robots):
            if not cl.plant_sample(k, dt, substeps, pose[r], vel[r], robot, dist, io[r], out[r], k):
                status[S_CODE] = cl.NON_FINITE
                status[S_SAMPLE] = k
                status[S_ROBOT] = r
                return k + 1
    return n


@functools.cache
def _swarm_model(n_robots: int, w_floor: float) -> Any:
    """The composed model for ``n_robots`` robots (loaded once per process)."""
    from penps.pipeline import load
    from penps_sim.shipped import shipped_path

    return load(
        shipped_path("examples", "robot_swarm.penps"), params={"N": n_robots, "w_floor": w_floor}
    )


def zeta1(r: int) -> float:
    """The learning rate ``zeta1`` of robot ``r``'s instances ``v[r]``, ``w[r]``
    (``models/examples/robot_swarm.penps``)."""
    return 12.0 + 2.0 * r


@dataclass(eq=False)
class SwarmRun:
    """A swarm run: one :class:`~penps_sim.loops.closed_loop.LoopRun` per robot (their
    ``wall_time`` is the whole swarm's), the engine that ran the composed model and why."""

    runs: list[cl.LoopRun]
    engine: str
    engine_reason: str
    programs: int  # of the composed system
    status: int
    failed_robot: int
    wall_time: float

    @property
    def ok(self) -> bool:
        return all(r.ok for r in self.runs)

    @property
    def status_text(self) -> str:
        text = cl.STATUS_TEXT.get(self.status, str(self.status))
        return text if self.failed_robot < 0 else f"robot {self.failed_robot}: {text}"


def run_swarm(
    references: Sequence[Reference],
    initial_poses: Sequence[Sequence[float]],
    *,
    kinematic: str = "integrated",
    engine: str = "auto",
) -> SwarmRun:
    """Run ``len(references)`` robots together, robot ``r`` on ``references[r]`` from
    ``initial_poses[r]`` (at rest), its inner loops the instances ``v[r]`` and ``w[r]`` of the
    composed model (the robot loop's PIDMC parameters,
    :data:`~penps_sim.control.registry.DEFAULT_INNER_PARAMS`, and the model's ``zeta1``),
    the kinematic law ``kinematic`` with the paper's gains, the Table 2 robot, the PIDMC
    shaping. The references must share ``dt`` and length. ValueError for a bad request."""
    from penps.runtime import System

    n_robots = len(references)
    if n_robots < 1:
        raise ValueError("a swarm needs at least one robot")
    if len(initial_poses) != n_robots:
        raise ValueError(f"{n_robots} references but {len(initial_poses)} start poses")
    if engine not in ENGINES:
        raise ValueError(f"unknown engine {engine!r} (choose from {', '.join(ENGINES)})")
    ref0 = references[0]
    for ref in references[1:]:
        if ref.n != ref0.n or ref.dt != ref0.dt:
            raise ValueError("the robots' references must have the same dt and length")
    poses = []
    for pose in initial_poses:
        if len(pose) != 3:
            raise ValueError("a start pose is (x, y, theta)")
        poses.append((float(pose[0]), float(pose[1]), float(pose[2])))
    k = kc.kind_of(kinematic)
    kp = kc.default_params(k)
    lp = cl.loop_params("pidmc")
    rb = dyn.robot_params()
    ds = dyn.disturbance_params()
    model = _swarm_model(n_robots, DEFAULT_INNER_PARAMS["pidmc"]["w_floor"])
    system = System(model.ir, engine=engine, progress=True)
    slots_v, slots_w = (
        np.array(
            [
                [system.index(f"{c}[{r}].Ucur"), system.index(f"{c}[{r}].sg")]
                for r in range(n_robots)
            ],
            dtype=np.int64,
        )
        for c in "vw"
    )

    def stack(field: str) -> np.ndarray:
        return np.ascontiguousarray(np.stack([getattr(r, field) for r in references]))

    state0 = np.array([[*p, 0.0, 0.0] for p in poses])
    out = np.zeros((n_robots, ref0.n, cl.N_COLS))
    status = np.zeros(3, dtype=np.int64)
    kernel = system.kernel
    compiled = specialise(simulate_swarm, {"sample": kernel.sample})
    args = (
        k, stack("x"), stack("y"), stack("theta"), stack("v"), stack("w"), stack("vdot"), kp,
        ref0.dt, state0, rb, ds, lp, kernel.buf, kernel.ibuf, slots_v, slots_w, out, status,
    )  # fmt: skip
    # compile (or load) the loop on one sample first, so that wall_time is the run alone
    one = tuple(np.ascontiguousarray(a[:, :1]) for a in args[1:7])
    compiled(k, *one, *args[7:17], np.zeros((n_robots, 1, cl.N_COLS)), status)
    system.reset()
    t0 = time.perf_counter()
    n_valid = int(compiled(*args))
    wall = time.perf_counter() - t0
    code, failed = int(status[S_CODE]), int(status[S_ROBOT])
    runs = []
    for r, ref in enumerate(references):
        run = cl.LoopRun(
            ref, kc.KIND_NAMES[k], "pidmc", "equations", out[r], n_valid, code, wall, poses[r]
        )
        run.metrics = cl.compute_metrics(ref, out[r], n_valid)
        runs.append(run)
    return SwarmRun(
        runs, system.engine, system.engine_reason, len(model.ir.programs), code, failed, wall
    )
