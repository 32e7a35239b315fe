"""The full loop: every inner controller tracks, limits hold, the membrane model is exact."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from penps_sim.loops import closed_loop as cl
from penps_sim.robot import dynamics as dyn
from penps_sim.world.maps import load_map
from penps_sim.world.planner import plan
from penps_sim.world.trajectories import circle, figure_eight

REQUIRED = ("pidmc", "pidmc-hand", "pid", "hebb", "nnsmc")


@pytest.fixture(scope="module")
def lane_path():
    gm = load_map(cl_maps_dir() / "lane.map")
    return plan(gm, ("S", "T"))


def cl_maps_dir():
    from penps_sim.world.maps import MAPS_DIR

    return MAPS_DIR


# Measured on this code (deterministic runs, no noise): ISE (m^2 s) and the final position
# error (m) on the circle, the figure-eight and the lane path, and the rms wheel-speed
# tracking error v_c - v (m/s) on the circle, the inner loop's own figure.
MEASURED = {
    "pidmc": ((1.4617, 0.1147, 5.5245), (4.50e-4, 1.65e-4, 0.0), 7.517e-3),
    "pidmc-hand": ((1.4617, 0.1147, 5.5245), (4.50e-4, 1.65e-4, 0.0), 7.517e-3),
    "pid": ((1.4988, 0.1152, 5.5227), (4.50e-4, 1.71e-4, 0.0), 9.961e-3),
    "hebb": ((1.4925, 0.1152, 5.5226), (4.50e-4, 1.71e-4, 0.0), 1.0128e-2),
    "nnsmc": ((2.0106, 0.1730, 5.4986), (4.45e-4, 1.91e-4, 8e-6), 8.463e-2),
}
# The same three runs with an inner controller that does nothing (zero torque on both
# wheels): the robot stays at the start, so the error is the reference's own distance.
IDLE_ISE = (49.72, 116.8, 14257.0)


@njit
def _idle_sample(buf, ibuf, inputs, outputs):  # noqa: ANN001, ANN202
    outputs[0] = 0.0
    return 1


def _idle() -> cl.InnerKernel:
    return cl.InnerKernel("idle", _idle_sample, np.zeros(1), np.zeros(8, np.uint64), lambda: None)


def _cases(lane_path):  # noqa: ANN001, ANN202
    return [
        (circle(10.0, 1e-3), None),
        (figure_eight(T=20.0, dt=1e-3), None),
        (lane_path.reference, lane_path.start_pose),
    ]


def test_doing_nothing_is_far_off(lane_path) -> None:
    for (ref, pose), ise in zip(_cases(lane_path), IDLE_ISE, strict=True):
        run = cl.run_loop(ref, "idle", inner_v=_idle(), inner_w=_idle(), initial_pose=pose)
        assert run.ok and run.metrics["ISE"] == pytest.approx(ise, rel=1e-3), ref.name
        assert run.metrics["final_position_error"] > 0.9


@pytest.mark.parametrize("inner", REQUIRED)
def test_every_inner_controller_tracks(inner: str, lane_path) -> None:
    ises, finals, speed_rms = MEASURED[inner]
    for (ref, pose), ise, final, idle in zip(
        _cases(lane_path), ises, finals, IDLE_ISE, strict=True
    ):
        run = cl.run_loop(ref, inner, initial_pose=pose)
        m = run.metrics
        assert run.ok, (inner, ref.name, run.status)
        # Within 1.2x of the measured value either way: the runs are deterministic, so the
        # margin is for another platform's libm and small retuning; the ISE of doing
        # nothing is 30 to 2600 times larger, and the controllers' own spread (pid 1.499,
        # nnsmc 2.011 on the circle) is wider than the band.
        assert ise / 1.2 <= m["ISE"] <= 1.2 * ise, (inner, ref.name, m["ISE"])
        assert m["ISE"] < idle / 20.0
        # the final error is the kinematic loop's Euler offset (~4.5e-4 m on the circle)
        assert m["final_position_error"] <= 1.2 * final + 1e-5, (inner, ref.name, m)
        assert m["final_heading_error"] < 1e-3, (inner, ref.name, m)
        # The no-skid limit holds on every sample, for both wheels.
        assert m["max_wheel_acceleration"] <= 10.0 + 1e-9
        if ref.name.startswith("circle"):
            ev = run.col("v_c") - run.col("v")
            rms = float(np.sqrt(np.mean(ev * ev)))
            assert speed_rms / 1.2 <= rms <= 1.2 * speed_rms, (inner, rms)


def test_inner_controllers_are_told_apart_by_their_speed_tracking() -> None:
    # pid and hebb differ only by Hebb's gain adaptation: 1.7% in the wheel-speed error
    # here, too little for the 1.2x bands above, so their ratio is pinned instead; the
    # membrane PIDMC tracks 25% better than both, NNSMC about 8x worse.
    ref = circle(10.0, 1e-3)
    rms = {}
    for inner in ("pid", "hebb", "pidmc-hand", "nnsmc"):
        run = cl.run_loop(ref, inner)
        ev = run.col("v_c") - run.col("v")
        rms[inner] = float(np.sqrt(np.mean(ev * ev)))
    assert 1.005 < rms["hebb"] / rms["pid"] < 1.05, rms
    assert 0.65 < rms["pidmc-hand"] / rms["pid"] < 0.85, rms
    assert 6.0 < rms["nnsmc"] / rms["pid"] < 11.0, rms


def test_membrane_model_equals_handwritten_pidmc_in_the_loop(lane_path) -> None:
    dist = dyn.disturbance_params("32")
    a = cl.run_loop(lane_path.reference, "pidmc", initial_pose=lane_path.start_pose, dist=dist)
    b = cl.run_loop(lane_path.reference, "pidmc-hand", initial_pose=lane_path.start_pose, dist=dist)
    assert a.ok and b.ok
    # Bit for bit: the same law, the same anti-windup write-back (Ucur and sg), the same noise.
    # (Only the steps column differs: 4 ENPS steps per controller sample against 1.)
    cols = [i for i in range(cl.N_COLS) if i != cl.C_STEPS]
    np.testing.assert_array_equal(a.data[:, cols], b.data[:, cols])
    assert a.col("inner_steps").max() > b.col("inner_steps").max() == 2


@pytest.mark.parametrize("scenario", ["none", "32"])
def test_acceleration_limit_never_exceeded(scenario: str) -> None:
    dist = dyn.disturbance_params(scenario)
    # Far off the reference and facing away: the commands saturate for a long while.
    run = cl.run_loop(circle(8.0, 1e-3), "pid", initial_pose=(2.0, -1.5, 3.0), dist=dist)
    assert run.ok
    rims = np.maximum(np.abs(run.col("a_r")), np.abs(run.col("a_l")))
    assert rims.max() <= 10.0 * (1 + 1e-12)
    assert rims.max() > 9.0  # the limit is really reached, so the test tests something
    assert run.col("limit_scale").min() < 1.0


def test_disturbances_are_seeded_and_rejected() -> None:
    ref = circle(14.0, 1e-3)
    dist = dyn.disturbance_params("32")
    a = cl.run_loop(ref, "pidmc-hand", dist=dist, seed=1)
    b = cl.run_loop(ref, "pidmc-hand", dist=dist, seed=1)
    c = cl.run_loop(ref, "pidmc-hand", dist=dist, seed=2)
    clean = cl.run_loop(ref, "pidmc-hand")
    np.testing.assert_array_equal(a.data, b.data)
    assert not np.array_equal(a.data, c.data)
    # Mass/inertia steps, a torque pulse and noise perturb the run but it still tracks.
    assert a.metrics["ISE"] != clean.metrics["ISE"]
    assert a.metrics["final_position_error"] < 0.05


@njit(cache=True)
def _failing_sample(buf, ibuf, inputs, outputs):  # noqa: ANN001, ANN202
    buf[0] += 1.0
    outputs[0] = 0.0
    return -1 if buf[0] > 5.0 else 1


def test_inner_runtime_error_stops_the_run() -> None:
    buf = np.zeros(1)
    ibuf = np.zeros(8, dtype=np.uint64)

    def reset() -> None:
        buf[0] = 0.0

    k = cl.InnerKernel("failing", _failing_sample, buf, ibuf, reset)
    run = cl.run_loop(circle(1.0, 1e-3), "failing", inner_v=k, inner_w=cl.make_inner("pid"))
    assert run.status == cl.INNER_V_FAILED and run.n_valid == 5 and not run.ok
    assert math.isinf(run.metrics["ISE"])


def test_loop_params_and_names() -> None:
    p = cl.loop_params("nnsmc", gain_v=30)
    assert p[cl.GAIN_V] == 30 and p[cl.TAU_V] == 1e-3
    with pytest.raises(ValueError, match="unknown loop parameter 'gain'"):
        cl.loop_params("pid", gain=3)
    with pytest.raises(ValueError, match="must be a positive number"):
        cl.loop_params("pid", tau_v=-1)
    with pytest.raises(ValueError, match="unknown inner controller 'foo'"):
        cl.make_inner("foo")
    assert set(REQUIRED) - {"pidmc-hand"} <= set(cl.inner_names())


@settings(max_examples=25, deadline=None)
@given(
    x0=st.floats(-2.0, 2.0),
    y0=st.floats(-2.0, 2.0),
    th0=st.floats(-math.pi, math.pi),
    torque=st.floats(-0.3, 0.3),
)
def test_rim_limit_holds_from_any_start(x0: float, y0: float, th0: float, torque: float) -> None:
    # Random starts and a random torque pulse on the right wheel (3 to 4 s).
    dist = dyn.disturbance_params(t_d0=3.0, t_d1=4.0, d_r=torque)
    run = cl.run_loop(_CIRCLE6, "hebb", initial_pose=(x0, y0, th0), dist=dist)
    assert run.ok
    rims = np.maximum(np.abs(run.col("a_r")), np.abs(run.col("a_l")))
    assert rims.max() <= 10.0 * (1 + 1e-12)


_CIRCLE6 = circle(6.0, 1e-3)
