"""One kernel shape (penps_sim.control.kernels): a penps System goes wherever an inner controller
does, and host loops are served from numba's disk cache in a later process."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from penps.kernel import FirstClass as SampleFunction
from penps_sim.control.inner import INNER, PIDMC, PIDMCEnps, load_pidmc_model
from penps_sim.control.kernels import first_class, specialise
from penps_sim.experiments import lugre, table3
from penps_sim.loops import closed_loop as cl
from penps_sim.robot.plants import _delayed_loop, run_delayed, step_disturbance
from penps_sim.world.trajectories import circle


def _system():
    return load_pidmc_model().compile()


@pytest.mark.parametrize("name", sorted(INNER))
def test_every_kernel_has_the_named_fields(name: str) -> None:
    k = INNER[name]().kernel
    assert {"sample", "buf", "ibuf"} <= set(type(k)._fields)
    assert k.buf.dtype == np.float64 and k.ibuf.dtype == np.uint64
    s = _system().kernel
    assert {"sample", "buf", "ibuf"} <= set(type(s)._fields)


def test_a_system_runs_the_table3_test_like_the_membrane_controller() -> None:
    a = table3.run_test(PIDMCEnps(), "step")
    b = table3.run_test(_system(), "step")
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.y, b.y)


def test_a_system_runs_the_lugre_servo_like_the_membrane_controller() -> None:
    scale = np.array([lugre.TS, 1.0, 1.0 / lugre.TS])
    params = lugre.pidmc_servo_params()
    a = lugre.run_servo(PIDMCEnps(**params), scale)
    system = load_pidmc_model().compile()
    for key, value in params.items():
        system.params[key] = value
    system.reset()
    b = lugre.run_servo(system, scale)
    np.testing.assert_array_equal(a["u"], b["u"])


def test_a_system_is_an_inner_controller_of_the_closed_loop() -> None:
    ref = circle(0.5, 1e-3)
    enps_v, enps_w = PIDMCEnps(w_floor=0.05), PIDMCEnps(w_floor=0.05)
    by_fields = [
        cl.InnerKernel(n, c.kernel.sample, c.kernel.buf, c.kernel.ibuf, c.reset)
        for n, c in (("v", enps_v), ("w", enps_w))
    ]
    systems = []
    for _ in range(2):
        s = _system()
        s.params["w_floor"] = 0.05
        s.reset()
        systems.append(cl.adapt("system", s))
    assert systems[0].out_slot == -1  # a bare System names no output slot to clamp
    a = cl.run_loop(ref, "pidmc", inner_v=by_fields[0], inner_w=by_fields[1])
    b = cl.run_loop(ref, "pidmc", inner_v=systems[0], inner_w=systems[1])
    assert a.ok and b.ok
    np.testing.assert_array_equal(a.data, b.data)


def test_first_class_wraps_jitted_samples_only() -> None:
    hand = PIDMC()
    f = first_class(hand.kernel.sample)
    assert isinstance(f, SampleFunction) and first_class(f) is f
    assert first_class(hand.kernel.sample) is f  # one wrapper per function
    out = np.zeros(1)
    assert f(hand.buf, hand.ibuf, np.array([0.1, 0.1, 0.0]), out) == 1 and out[0] != 0.0
    with pytest.raises(TypeError, match="numba-jitted sample function"):
        first_class(lambda buf, ibuf, i, o: 1)
    interp = PIDMCEnps(engine="interp")
    with pytest.raises(TypeError, match="engine 'jit'"):
        first_class(interp.kernel.sample)


def _delayed(ctl, loop) -> np.ndarray:
    n = 600
    y, u, e = np.zeros(n), np.zeros(n), np.zeros(n)
    k = ctl.kernel
    assert loop(k.buf, k.ibuf, np.ones(n), step_disturbance(n), y, u, e, np.ones(3)) == 0
    return u


def test_specialised_loop_equals_the_first_class_loop() -> None:
    for make in (PIDMC, PIDMCEnps):
        sample = make().kernel.sample
        spec = specialise(_delayed_loop, {"sample": sample})
        assert spec is not _delayed_loop and hasattr(spec, "stats")  # a generated jitted loop
        fixed = _delayed(make(), lambda *a, s=sample: run_delayed(s, *a))
        np.testing.assert_array_equal(fixed, _delayed(make(), spec))
        plain = _delayed(make(), lambda *a, s=sample: _delayed_loop(first_class(s), *a))
        np.testing.assert_array_equal(fixed, plain)


def test_unimportable_samples_use_first_class_functions() -> None:
    from numba import njit

    @njit(cache=False)
    def local_sample(buf, ibuf, inputs, outputs):  # noqa: ANN001, ANN202
        outputs[0] = 0.5 * inputs[0]
        return 1

    loop = specialise(_delayed_loop, {"sample": local_sample})
    assert not hasattr(loop, "stats")  # the fallback: body with a first-class function
    n = 50
    y, u, e = np.zeros(n), np.zeros(n), np.zeros(n)
    buf, ibuf = np.zeros(1), np.zeros(8, dtype=np.uint64)
    assert loop(buf, ibuf, np.ones(n), np.zeros(n), y, u, e, np.ones(3)) == 0
    assert u[0] == 0.5 and np.array_equal(u, 0.5 * e)
    with pytest.raises(TypeError, match="no parameter"):
        specialise(_delayed_loop, {"smaple": local_sample})


@pytest.mark.slow  # two processes each compile the closed loop cold (about a minute)
def test_a_later_process_loads_the_host_loops_from_the_cache(tmp_path) -> None:
    script = textwrap.dedent(
        """
        import numpy as np
        from penps_sim.loops import closed_loop as cl
        from penps_sim.control.inner import PIDMCEnps
        from penps_sim.control.kernels import specialise
        from penps_sim.robot.plants import _delayed_loop
        from penps_sim.world.trajectories import circle

        cl.run_loop(circle(0.01, 1e-3), "pidmc")
        iv = cl.make_inner("pidmc")
        k = PIDMCEnps().kernel
        delayed = specialise(_delayed_loop, {"sample": k.sample})
        n = 10
        delayed(k.buf, k.ibuf, np.ones(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
                np.ones(3))
        loops = [specialise(cl.simulate, {"sample_v": iv.sample, "sample_w": iv.sample}),
                 delayed]
        print(sum(sum(f.stats.cache_hits.values()) for f in loops),
              sum(sum(f.stats.cache_misses.values()) for f in loops))
        """
    )
    env = {**os.environ, "PENPS_CACHE": str(tmp_path)}
    runs = [
        subprocess.run(
            [sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True
        ).stdout.split()
        for _ in range(2)
    ]
    assert runs[1] == ["2", "0"], runs  # the second process compiles neither loop


def test_a_failing_system_is_explained_like_the_membrane_controller() -> None:
    s = _system()
    s.params["emax"] = 0.0
    s.reset()
    with pytest.raises(RuntimeError, match=r"pidmc\.penps:\d+:\d+: runtime error: division by"):
        table3.run_test(s, "step")
    with pytest.raises(RuntimeError, match=r"program `ComputeControlValue program 1` at step 1"):
        table3.run_test(PIDMCEnps(emax=0.0), "step")


def test_shipped_files_are_package_data() -> None:
    from fnmatch import fnmatch
    from pathlib import Path

    from penps_sim.shipped import models_dir, shipped_path

    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    root = Path(__file__).resolve().parent.parent
    assert (models_dir() / "pidmc.penps").is_file()  # the installed copy, or this checkout's
    assert shipped_path("pidmc.penps").is_file() and shipped_path("maps", "lane.map").is_file()
    cfg = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert cfg["package-dir"]["penps_models"] == "models"
    patterns = cfg["package-data"]["penps_models"]
    files = [
        p.relative_to(root / "models").as_posix()
        for p in (root / "models").rglob("*")
        if p.is_file() and "__pycache__" not in p.parts and p.suffix != ".py"
    ]
    missing = [f for f in files if not any(fnmatch(f, pat) for pat in patterns)]
    assert files and not missing, f"files under models/ not shipped: {missing}"
