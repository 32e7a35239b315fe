"""The MuJoCo backend: the same controllers on a physics engine agree with our equations."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("mujoco")

from penps_sim.loops import closed_loop as cl  # noqa: E402
from penps_sim.robot.mujoco_backend import ROBOTS, mjcf, run_mujoco  # noqa: E402
from penps_sim.world.trajectories import figure_eight  # noqa: E402

pytestmark = pytest.mark.mujoco


def test_model_compiles_with_table2_mass_and_inertia() -> None:
    import mujoco

    model = mujoco.MjModel.from_xml_string(mjcf(ROBOTS["table2"]))
    assert model.nu == 2 and model.body_mass.sum() == pytest.approx(2.0)
    chassis = model.body("chassis").id
    # Chassis yaw inertia plus the wheels' m_w R^2 make up Table 2's I = 0.5.
    wheels = 2 * 0.02 * 0.1**2
    assert model.body_inertia[chassis, 2] + wheels == pytest.approx(0.5, rel=1e-3)


@pytest.mark.parametrize("inner", ["pidmc-hand", "nnsmc"])
def test_mujoco_and_equations_agree(inner: str) -> None:
    ref = figure_eight(T=12.0, dt=1e-3)
    a = cl.run_loop(ref, inner)
    b = run_mujoco(ref, inner)
    assert a.ok and b.ok
    gap = np.hypot(a.col("x") - b.col("x"), a.col("y") - b.col("y"))
    assert gap.max() < 0.02  # metres, over the whole run
    assert b.metrics["ISE"] == pytest.approx(a.metrics["ISE"], rel=0.05)
    assert b.metrics["final_position_error"] < 0.01
    if inner == "pidmc-hand":
        # The body obeys the traction limit the controller enforces (up to contact jitter);
        # NNSMC's chattering torque makes the contacts jolt, so no bound is claimed for it.
        assert b.metrics["max_wheel_acceleration"] < 10.5
    assert b.backend == "mujoco:table2" and b.real_time_factor > 0
