"""The robot as a MuJoCo model, driven by the same controllers as the equations backend.

The model: a chassis on a free joint, two torque-driven wheels on hinges at ``+-R`` from the
centre (radius ``r``; each touches the floor through a sphere of that radius, a single contact
point, because a cylinder's line contact scrubs and resists turning), and two frictionless
ball casters (front and rear, contact dimension 1, so they carry weight but no friction) that
keep the chassis level. The chassis carries the mass and the yaw inertia of the chosen robot,
with its centre of mass on the wheel axle; the wheels are light (1 % of the mass) so that
(17)-(19) stay the right reduced model.

The robot (:data:`ROBOTS`, ``table2``): m = 2 kg, I = 0.5 kg m^2, R = 0.1 m, r = 0.04 m. Its
yaw inertia is far larger than a body of that size can have (radius of gyration 0.5 m), so
turning it quickly needs wheel forces beyond what gravity-loaded tyres give with mu = 1; the
wheel friction is therefore raised (``mu = 40``), otherwise the wheels skid on every turn.
(An e-puck-sized variant, m = 0.2 kg, was tried and dropped: with its tiny inertias the
contact dynamics destabilised the 1 kHz inner loop, whatever the MuJoCo time step.)

Each 1 ms sample, the host reads the pose and the body-frame velocities (v forward, w yaw) from
MuJoCo, calls the jitted :func:`penps_sim.loops.closed_loop.controller_sample` (the very function
the equations backend runs), applies the torques and steps MuJoCo ``substeps`` times (timestep
``dt / substeps``, default 2). The disturbances of :mod:`penps_sim.robot.dynamics` apply here as
well: torque disturbances are added to the motors, sensor noise to the measured velocities, and mass
and inertia variations change the chassis body at run time. The module registers itself as the
plant ``mujoco`` of :func:`penps_sim.loops.closed_loop.run_loop` (``backend="mujoco"``).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from penps_sim.control import kinematic as kc
from penps_sim.control.kernels import specialise
from penps_sim.control.registry import InnerKernel, make_inner
from penps_sim.loops import closed_loop as cl
from penps_sim.robot import dynamics as dyn
from penps_sim.world.trajectories import Reference


@dataclass(frozen=True)
class RobotSpec:
    """Physical parameters of a MuJoCo robot variant."""

    name: str
    m: float
    inertia: float
    big_r: float
    r: float
    mu: float

    def robot_params(self, **overrides: float) -> np.ndarray:
        """The :mod:`penps_sim.robot.dynamics` robot array for this robot (for the controller's
        E)."""
        vals = {"m": self.m, "I": self.inertia, "R": self.big_r, "r": self.r}
        vals.update(overrides)
        return dyn.robot_params(**vals)


ROBOTS: dict[str, RobotSpec] = {
    "table2": RobotSpec("table2", 2.0, 0.5, 0.1, 0.04, 40.0),
}


def available() -> bool:
    """True if the mujoco package can be imported."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return False
    return True


def mjcf(spec: RobotSpec, timestep: float = 5e-4) -> str:
    """The MJCF text of the robot on a flat floor."""
    m_wheel = 0.01 * spec.m
    m_body = spec.m - 2.0 * m_wheel
    r = spec.r
    big_r = spec.big_r
    # The chassis yaw inertia makes up the total I with the wheels' share (m_w R^2 each).
    i_zz = max(spec.inertia - 2.0 * m_wheel * big_r**2, 1e-9)
    i_xy = 0.6 * i_zz  # pitch/roll inertia: any value that satisfies the triangle inequality
    j_w = 0.5 * m_wheel * r * r  # wheel spin inertia (a disk)
    j_side = 0.25 * m_wheel * r * r
    wheel_w = 0.2 * r
    caster_r = 0.4 * r
    caster_x = 0.8 * big_r + caster_r
    caster_z = -(r - caster_r)
    half_l = caster_x + caster_r

    def wheel(side: str, y: float) -> str:
        # one wheel: the sphere that touches the floor and the disk that is drawn
        return f"""      <body name="wheel_{side}" pos="0 {y} 0">
        <joint name="hinge_{side}" type="hinge" axis="0 1 0" armature="{j_w}"/>
        <inertial pos="0 0 0" mass="{m_wheel}" diaginertia="{j_side} {j_w} {j_side}"/>
        <geom type="sphere" size="{r}" mass="0" condim="3" friction="{spec.mu} 0 0"
              rgba="0 0 0 0"/>
        <geom type="cylinder" size="{r} {wheel_w}" euler="1.5707963267948966 0 0" mass="0"
              contype="0" conaffinity="0" rgba="0.1 0.1 0.1 1"/>
      </body>
"""

    return f"""
<mujoco model="wmr-{spec.name}">
  <compiler angle="radian"/>
  <option timestep="{timestep}" integrator="implicitfast" cone="elliptic" impratio="10"
          noslip_iterations="3"/>
  <default>
    <!-- stiffer contacts than the default 20 ms time constant: the inner loop is fast -->
    <geom solref="0.004 1"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="50 50 0.1" friction="{spec.mu} 0.005 0.0001"/>
    <body name="chassis" pos="0 0 {r}">
      <freejoint name="base"/>
      <inertial pos="0 0 0" mass="{m_body}" diaginertia="{i_xy} {i_xy} {i_zz}"/>
      <geom name="shell" type="box" size="{half_l} {0.7 * big_r} {0.3 * r}" pos="0 0 {0.5 * r}"
            contype="0" conaffinity="0" mass="0" rgba="0.3 0.5 0.8 1"/>
      <geom name="caster_front" type="sphere" size="{caster_r}" pos="{caster_x} 0 {caster_z}"
            condim="1" priority="1" friction="0 0 0" mass="0"/>
      <geom name="caster_rear" type="sphere" size="{caster_r}" pos="{-caster_x} 0 {caster_z}"
            condim="1" priority="1" friction="0 0 0" mass="0"/>
{wheel("r", -big_r)}{wheel("l", big_r)}    </body>
  </worldbody>
  <actuator>
    <motor name="tau_r" joint="hinge_r" gear="1"/>
    <motor name="tau_l" joint="hinge_l" gear="1"/>
  </actuator>
</mujoco>
"""


@njit(cache=True)
def _yaw(qw: float, qx: float, qy: float, qz: float) -> float:
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def run_mujoco(
    reference: Reference,
    inner: str = "pidmc",
    kinematic: str | int = "integrated",
    *,
    robot: str = "table2",
    kparams: np.ndarray | None = None,
    loop: np.ndarray | None = None,
    dist: np.ndarray | None = None,
    initial_pose: Sequence[float] | None = None,
    seed: int = 0,
    substeps: int = 2,
    inner_v: InnerKernel | None = None,
    inner_w: InnerKernel | None = None,
) -> cl.LoopRun:
    """Run the closed loop with MuJoCo as the plant; same result type as ``run_loop``.

    Raises ImportError with a clear message when mujoco is not installed.
    """
    try:
        import mujoco
    except ImportError:
        raise ImportError(
            "the mujoco backend needs the optional mujoco package (pip install 'penps[mujoco]')"
        ) from None
    if robot not in ROBOTS:
        raise ValueError(f"unknown MuJoCo robot {robot!r} (choose from {', '.join(ROBOTS)})")
    spec = ROBOTS[robot]
    r = reference
    dt = r.dt
    k = kc.kind_of(kinematic)
    kp = kc.default_params(k) if kparams is None else np.ascontiguousarray(kparams, np.float64)
    lp = cl.loop_params(inner) if loop is None else np.ascontiguousarray(loop, np.float64)
    rb = spec.robot_params()
    ds = dyn.disturbance_params() if dist is None else np.ascontiguousarray(dist, np.float64)
    iv = make_inner(inner) if inner_v is None else inner_v
    iw = make_inner(inner) if inner_w is None else inner_w
    iv.reset()
    iw.reset()

    model = mujoco.MjModel.from_xml_string(mjcf(spec, dt / substeps))
    data = mujoco.MjData(model)
    pose0 = r.initial_pose if initial_pose is None else initial_pose
    x0, y0, th0 = (float(c) for c in pose0)
    data.qpos[0:3] = [x0, y0, spec.r]
    data.qpos[3:7] = [math.cos(th0 / 2), 0.0, 0.0, math.sin(th0 / 2)]
    mujoco.mj_forward(model, data)
    chassis = model.body("chassis").id
    base_mass = float(model.body_mass[chassis])
    base_inertia = model.body_inertia[chassis].copy()
    i_base = float(base_inertia[2])

    out = np.zeros((r.n, cl.N_COLS))
    pose = np.zeros(3)
    mem = np.zeros(cl.N_MEM)
    io = np.zeros(cl.N_IO)
    inp_v = np.zeros(3)
    inp_w = np.zeros(3)
    o_v = np.zeros(1)
    o_w = np.zeros(1)
    slots_v = iv.slots
    slots_w = iw.slots
    dyn.seed_noise(int(seed))
    status = cl.OK
    n_valid = r.n
    varied = bool(ds[dyn.D_I] != 0.0 or ds[dyn.D_M] != 0.0)
    qpos = data.qpos
    qvel = data.qvel
    ctrl = data.ctrl
    big_r = spec.big_r
    # The controller with both sample functions built in (penps_sim.control.kernels.specialise): a
    # call then passes only arrays and numbers. Compiled (or loaded) first, on copies, so the
    # timing is honest.
    controller = specialise(cl.controller_sample, {"sample_v": iv.sample, "sample_w": iw.sample})
    controller(
        k, r.x[0], r.y[0], r.theta[0], r.v[0], r.w[0], r.vdot[0], kp, dt, pose.copy(), 0.0,
        0.0, rb, lp, mem.copy(), inp_v.copy(), inp_w.copy(), o_v.copy(), o_w.copy(),
        iv.buf.copy(), iv.ibuf.copy(), slots_v, iw.buf.copy(), iw.ibuf.copy(), slots_w,
        io.copy(),
    )  # fmt: skip
    t0 = time.perf_counter()
    v_prev = 0.0
    w_prev = 0.0
    for kk in range(r.n):
        t = kk * dt
        # Body-frame velocities from the free joint (linear velocity is in the world frame).
        th = _yaw(qpos[3], qpos[4], qpos[5], qpos[6])
        v = math.cos(th) * qvel[0] + math.sin(th) * qvel[1]
        w = float(qvel[5])
        pose[0] = qpos[0]
        pose[1] = qpos[1]
        pose[2] = th
        vm, wm = dyn.measure(v, w, ds)
        code = controller(
            k, r.x[kk], r.y[kk], r.theta[kk], r.v[kk], r.w[kk], r.vdot[kk], kp, dt, pose,
            vm, wm, rb, lp, mem, inp_v, inp_w, o_v, o_w, iv.buf, iv.ibuf, slots_v, iw.buf,
            iw.ibuf, slots_w, io,
        )  # fmt: skip
        if code != cl.OK:
            status, n_valid = code, kk
            break
        if varied:
            m_now, i_now = dyn.mass_inertia(rb, ds, t)
            model.body_mass[chassis] = base_mass + (m_now - spec.m)
            model.body_inertia[chassis, 2] = i_base + (i_now - spec.inertia)
        dr, dl = dyn.disturbance_torque(ds, t)
        ctrl[0] = io[cl.IO_TAUR] + dr
        ctrl[1] = io[cl.IO_TAUL] + dl
        row = out[kk]
        row[cl.C_X] = pose[0]
        row[cl.C_Y] = pose[1]
        row[cl.C_TH] = th
        row[cl.C_V] = v
        row[cl.C_W] = w
        row[cl.C_VC] = io[cl.IO_VC]
        row[cl.C_WC] = io[cl.IO_WC]
        row[cl.C_XE] = io[cl.IO_XE]
        row[cl.C_YE] = io[cl.IO_YE]
        row[cl.C_THE] = io[cl.IO_THE]
        row[cl.C_U1] = io[cl.IO_U1]
        row[cl.C_U2] = io[cl.IO_U2]
        row[cl.C_TAUR] = io[cl.IO_TAUR]
        row[cl.C_TAUL] = io[cl.IO_TAUL]
        row[cl.C_SCALE] = io[cl.IO_TSCALE]
        row[cl.C_STEPS] = io[cl.IO_STEPS]
        if kk > 0:  # rim accelerations of the previous sample, from the measured motion
            out[kk - 1, cl.C_AR] = ((v - v_prev) + big_r * (w - w_prev)) / dt
            out[kk - 1, cl.C_AL] = ((v - v_prev) - big_r * (w - w_prev)) / dt
        v_prev, w_prev = v, w
        mujoco.mj_step(model, data, substeps)
        if not math.isfinite(qpos[0]):
            status, n_valid = cl.NON_FINITE, kk + 1
            break
    wall = time.perf_counter() - t0
    pose3 = (x0, y0, th0)
    run = cl.LoopRun(
        r, kc.KIND_NAMES[k], inner, f"mujoco:{robot}", out, n_valid, status, wall, pose3
    )
    run.metrics = cl.compute_metrics(r, out, n_valid)
    return run


@cl.backend("mujoco")
def _run_backend(p: cl.Prepared) -> cl.LoopRun:
    """:func:`run_mujoco` as the plant ``mujoco`` of :func:`penps_sim.loops.closed_loop.run_loop`:
    MuJoCo simulates its own Table 2 robot, from rest, and always records."""
    if p.robot:
        raise ValueError("robot parameters need the equations backend (MuJoCo has its own)")
    if not p.record:
        raise ValueError("the mujoco backend always records its run")
    if any(float(c) != 0.0 for c in p.initial_velocity):
        raise ValueError("the mujoco backend starts the robot at rest")
    return run_mujoco(
        p.reference, p.inner, p.kinematic, kparams=p.kparams, loop=p.loop, dist=p.dist,
        initial_pose=p.initial_pose, seed=p.seed, inner_v=p.inner_v, inner_w=p.inner_w,
    )  # fmt: skip
