"""The simulator's public API (docs/api.md): run_loop by name, its result and its errors."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit

import penps_sim
from penps.kernel import new_ibuf
from penps_sim import circle, run_loop
from penps_sim.loops import closed_loop as cl

REF = circle(2.0, 1e-3)


def test_run_loop_by_name_is_the_closed_loop() -> None:
    run = run_loop(REF, kinematic="integrated", inner="pidmc-hand")
    assert run.ok and run.status_text == "ok"
    assert run.inner == "pidmc-hand" and run.backend == "equations"
    same = cl.run_loop(REF, "pidmc-hand", "integrated")
    assert np.array_equal(run.data, same.data)
    assert run.metrics == same.metrics
    assert run.col("x").shape == (REF.n,) and run.t.shape == (REF.n,)


def test_membrane_model_and_hand_written_law_give_the_same_run() -> None:
    model = run_loop(REF, inner="pidmc")
    hand = run_loop(REF, inner="pidmc-hand")
    assert model.ok and hand.ok
    assert np.allclose(model.col("u1"), hand.col("u1"), rtol=1e-12, atol=1e-15)
    assert model.metrics["ISE"] == pytest.approx(hand.metrics["ISE"], rel=1e-12)


def test_parameters_by_name_change_the_run() -> None:
    base = run_loop(REF, inner="pid")
    gains = run_loop(REF, inner="pid", kinematic_params={"k1": 1.0})
    shaped = run_loop(REF, inner="pid", shaping={"gain_v": 500.0})
    disturbed = run_loop(REF, inner="pid", disturbance="32", seed=3)
    limited = run_loop(REF, inner="pid", robot={"a_max": 5.0})
    for other in (gains, shaped, disturbed, limited):
        assert other.ok and other.metrics["ISE"] != base.metrics["ISE"]
    again = run_loop(REF, inner="pid", disturbance="32", seed=3)
    assert np.array_equal(again.data, disturbed.data)  # no state kept between calls


def test_inner_controller_from_a_factory() -> None:
    from penps_sim.control.inner import PIDMC

    run = run_loop(REF, inner=PIDMC)
    hand = run_loop(REF, inner="pidmc-hand")
    assert run.ok and np.array_equal(run.col("u1"), hand.col("u1"))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"inner": "nope"}, "unknown inner controller 'nope'"),
        ({"kinematic": "nope"}, "unknown kinematic controller 'nope'"),
        ({"backend": "nope"}, "unknown backend 'nope'"),
        ({"disturbance": "nope"}, "unknown disturbance 'nope'"),
        ({"kinematic_params": {"k9": 1.0}}, "unknown controller parameter 'k9'"),
        ({"shaping": {"gain_v": -1.0}}, "gain_v must be a positive number"),
        ({"robot": {"m": 0.0}}, "robot parameter m must be positive"),
        ({"inner_params": {"K": float("nan")}}, "inner parameter K must be a number"),
        ({"initial_pose": (0.0, 0.0)}, "initial_pose is (x, y, theta)"),
    ],
)
def test_bad_names_and_values_are_one_line_errors(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        run_loop(REF, **kwargs)


@njit(cache=True)
def _failing_sample(buf, ibuf, inputs, outputs):  # noqa: ANN001, ANN202
    buf[0] += 1.0
    outputs[0] = 0.0
    return -1 if buf[0] > 5.0 else 1


def test_a_failed_run_says_why() -> None:
    def failing() -> cl.InnerKernel:
        buf = np.zeros(1)

        def reset() -> None:
            buf[0] = 0.0

        return cl.InnerKernel("failing", _failing_sample, buf, new_ibuf(), reset)

    run = run_loop(REF, inner=failing)
    assert not run.ok and run.n_valid == 5
    assert run.status_text == "the v inner controller reported a runtime error"
    assert run.metrics["ISE"] == float("inf")


def test_the_package_exports_the_api() -> None:
    for name in penps_sim.__all__:
        assert hasattr(penps_sim, name), name
    assert set(penps_sim.BACKENDS) == {"equations", "mujoco"}
    assert {"pidmc", "pidmc-hand", "pid", "hebb", "nnsmc"} <= set(penps_sim.inner_names())


@pytest.mark.mujoco
def test_mujoco_backend_by_name() -> None:
    pytest.importorskip("mujoco")
    ref = circle(0.5, 1e-3)
    run = run_loop(ref, inner="pidmc-hand", backend="mujoco")
    assert run.ok and run.backend.startswith("mujoco") and run.n_valid == ref.n
    with pytest.raises(ValueError, match="equations backend"):
        run_loop(REF, backend="mujoco", robot={"m": 3.0})
