"""``NUMBA_DISABLE_JIT=1``: the array engine's kernels (and the ensemble drivers over them)
run as plain Python, with the numbers of the compiled kernels and the interpreter."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

#: Every kind of membrane the tape runs (random, sequential, one-parallel, all), a host sample.
MODELS = ["one_parallel", "sequential", "random_choice", "host_interface", "exchange"]

SCRIPT = """
import sys
import numpy as np
import penps
for name in sys.argv[1:]:
    model = penps.load(f"models/examples/{name}.penps")
    runs = []
    for engine in ("interp", "array"):
        s = model.compile(engine=engine, seed=7)
        trace = s.run(12)
        y = [s.sample(np.full(len(s.inputs), 0.25 * i)).tolist() for i in range(3)]
        runs.append((trace.tobytes(), y))
    one = model.compile(engine="interp", seed=7).run(5)
    many = model.compile(engine="array", seed=7, instances=2).run(5)
    print(name, runs[0] == runs[1], np.array_equal(many[0], one))
"""


def _nojit(*argv: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    return subprocess.run(
        [sys.executable, *argv], env=env, cwd=ROOT, capture_output=True, text=True,
        timeout=timeout,
    )  # fmt: skip


def test_array_engine_and_ensembles_run_as_plain_python() -> None:
    r = _nojit("-c", SCRIPT, *MODELS)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [w for m in MODELS for w in (m, "True", "True")], r.stdout
    assert r.stderr == ""


def test_run_with_the_array_engine_as_plain_python() -> None:
    path = ROOT / "models" / "examples" / "one_parallel.penps"
    args = ["run", str(path), "--steps", "20", "--csv", "-", "--seed", "3"]
    plain = _nojit("-m", "penps.cli", *args, "--engine", "array")
    assert plain.returncode == 0, plain.stderr
    assert plain.stderr == ""
    compiled = subprocess.run(
        [sys.executable, "-m", "penps.cli", *args, "--engine", "interp"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert compiled.returncode == 0, compiled.stderr
    assert plain.stdout == compiled.stdout and plain.stdout.count("\n") == 22


@pytest.mark.parametrize("ieee", [False, True], ids=["checked", "ieee"])
def test_plain_python_kernels_fault_like_the_interpreter(tmp_path: Path, ieee: bool) -> None:
    path = tmp_path / "fault.penps"
    path.write_text("system F { membrane m { var x = 1, y = 0; x / y -> 1|y; } }\n")
    extra = ["--ieee"] if ieee else []
    args = ["run", str(path), "--steps", "3", "--csv", "-", *extra]
    plain = _nojit("-m", "penps.cli", *args, "--engine", "array")
    ref = subprocess.run(
        [sys.executable, "-m", "penps.cli", *args, "--engine", "interp"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert (plain.returncode, plain.stdout) == (ref.returncode, ref.stdout), plain.stderr
    assert plain.stderr.replace("array engine", "") == ref.stderr.replace("interpreter", "")


def test_sim_swarm_runs_as_plain_python() -> None:
    import json

    args = ["--robots", "1", "--T", "0.05", "--engine", "array", "--json"]
    r = _nojit("-m", "penps.cli", "sim", "swarm", *args)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["status"] == "ok" and out["engine"] == "array"
    ((robot,),) = [out["robots"]]
    assert robot["samples"] == 51 and robot["equal_alone"] is True
