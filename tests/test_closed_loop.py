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


@pytest.mark.parametrize("inner", REQUIRED)
def test_every_inner_controller_tracks(inner: str, lane_path) -> None:
    cases = [
        (circle(10.0, 1e-3), None, 3.0),
        (figure_eight(T=20.0, dt=1e-3), None, 0.5),
        (lane_path.reference, lane_path.start_pose, 10.0),
    ]
    for ref, pose, ise_bound in cases:
        run = cl.run_loop(ref, inner, initial_pose=pose)
        m = run.metrics
        assert run.ok, (inner, ref.name, run.status)
        assert m["final_position_error"] < 0.02, (inner, ref.name, m)
        assert m["final_heading_error"] < 0.05, (inner, ref.name, m)
        assert m["ISE"] < ise_bound, (inner, ref.name, m)
        # The no-skid limit holds on every sample, for both wheels.
        assert m["max_wheel_acceleration"] <= 10.0 + 1e-9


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
