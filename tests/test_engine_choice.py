"""``--engine auto``, the jit's limits, the compile-progress line, and wide models.

The wide models are the jit regressions of large models (a random membrane of 200
programs sharing one target, 3 000 computed initial values, 300 gated programs in one
membrane): they must run, by the engine auto picks, and never give a traceback.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from penps import runtime
from penps.cli import main
from penps.codegen import python as codegen
from penps.generate import tree_model
from penps.pipeline import load_text
from penps.runtime import EngineRefused, choose_engine


def random_sharing(n: int) -> str:
    """A random membrane of ``n`` programs that all share into one target."""
    names = ", ".join(f"y{i} = {i % 5}" for i in range(n))
    progs = "\n".join(f"    y{i} + 1 -> 1|t;" for i in range(n))
    return f"system R {{\n  membrane m random {{\n    var t = 0, {names};\n{progs}\n  }}\n}}\n"


def computed_initial_values(n: int) -> str:
    names = ", ".join(f"z{i} = a*{i}" for i in range(n))
    return f"system I {{ param a = 2; membrane m {{ var {names}; z0 -> 1|z1; }} }}\n"


def gated(n: int) -> str:
    names = ", ".join(f"x{i} = {i % 3}" for i in range(n))
    progs = "\n".join(f"    x{i} + 1 [e ->] 1|x{(i + 1) % n};" for i in range(n))
    return f"system G {{\n  membrane m {{\n    var {names};\n    enzyme e = 2;\n{progs}\n  }}\n}}\n"


WIDE = {
    "random200": random_sharing(200),
    "init3000": computed_initial_values(3000),
    "gated300": gated(300),
}


def test_auto_picks_jit_for_small_models_and_array_for_large_ones() -> None:
    small = load_text(tree_model(40), "s.penps").ir
    large = load_text(tree_model(400), "l.penps").ir
    assert choose_engine(small)[0] == "jit"
    engine, reason = choose_engine(large)
    assert engine == "array" and "400 programs" in reason
    assert choose_engine(large, "interp") == ("interp", "as asked")
    init = load_text(computed_initial_values(300), "i.penps").ir
    assert choose_engine(init)[0] == "array"  # one program, but 300 computed values


def test_auto_sends_a_small_model_with_a_wide_one_parallel_membrane_to_the_array() -> None:
    n = runtime.JIT_MAX_ONE_PARALLEL_PROGRAMS + 1
    xs = [f"x{i}" for i in range(n)]
    text = (
        "system S {\n    membrane m one-parallel {\n"
        f"        var {', '.join(f'{x} = 1' for x in xs)};\n        enzyme e = 5;\n"
        + "".join(f"        {x} [e ->] 1|{x};\n" for x in xs)
        + "    }\n}\n"
    )
    system = load_text(text, "op.penps").ir
    assert len(system.programs) == n <= runtime.AUTO_JIT_MAX_PROGRAMS
    engine, reason = choose_engine(system)
    assert engine == "array" and "one-parallel" in reason


def test_jit_refuses_models_beyond_its_limits() -> None:
    big = load_text(tree_model(runtime.JIT_MAX_PROGRAMS + 40), "b.penps").ir
    with pytest.raises(EngineRefused, match="--engine array"):
        choose_engine(big, "jit")
    wide = load_text(random_sharing(runtime.JIT_MAX_MEMBRANE_PROGRAMS + 1), "w.penps").ir
    with pytest.raises(EngineRefused, match="in one random membrane"):
        choose_engine(wide, "jit")
    assert choose_engine(big)[0] == "array"
    # an enzymatic membrane is compiled in chunks: no limit of its own
    gates = load_text(gated(runtime.JIT_MAX_MEMBRANE_PROGRAMS + 1), "g.penps").ir
    assert choose_engine(gates, "jit") == ("jit", "as asked")


@pytest.mark.parametrize("name", sorted(WIDE))
def test_wide_models_generate_code_python_can_compile(name: str) -> None:
    # no nested-parentheses limit, no recursion in Python's compiler; and what Python
    # compiled is the model: run as plain Python (the module's NUMBA_DISABLE_JIT form, no
    # numba compile), its init, step and sample give the interpreter's values
    import numba

    model = load_text(WIDE[name], f"{name}.penps")
    code = compile(codegen.generate(model.ir), name, "exec")
    module: dict[str, object] = {"__name__": f"wide_{name}"}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(numba.config, "DISABLE_JIT", True)
        exec(code, module)
    ref = model.compile("interp", seed=3)
    plain = model.compile("interp", seed=3)
    plain._step, plain._sample, plain._init = module["step"], module["sample"], module["init"]
    plain.reset()
    assert plain.state.tolist() == ref.state.tolist()
    steps = 60 if name.startswith("random") else 4  # a draw among 200 needs many steps
    assert plain.run(steps).tobytes() == ref.run(steps).tobytes()
    assert (plain.ibuf == ref.ibuf).all()


@pytest.mark.parametrize("name", sorted(WIDE))
def test_wide_models_run_by_auto_as_the_interpreter_does(name: str) -> None:
    model = load_text(WIDE[name], f"{name}.penps")
    fast = model.compile(seed=3)
    assert fast.engine == "array"
    ref = model.compile("interp", seed=3)
    np.testing.assert_array_equal(fast.run(5), ref.run(5))


def test_run_verbose_says_which_engine_and_why(capsys, tmp_path) -> None:
    from penps.engines import tape

    tape.kernels(host=False)  # in the cache: on a cold one, a short run is the interpreter's
    path = tmp_path / "tree.penps"
    path.write_text(tree_model(150))
    assert main(["run", str(path), "--steps", "3", "-v", "--csv", "-"]) == 0
    out, err = capsys.readouterr()
    assert "engine: array (auto: 150 programs > 100" in err
    assert main(["run", str(path), "--steps", "3", "--engine", "interp", "--csv", "-"]) == 0
    assert capsys.readouterr().out == out  # the same trace, digit for digit


def test_run_jit_on_a_too_large_model_is_one_line(capsys, tmp_path) -> None:
    path = tmp_path / "big.penps"
    path.write_text(tree_model(runtime.JIT_MAX_PROGRAMS + 1))
    assert main(["run", str(path), "--steps", "1", "--engine", "jit"]) == 2
    errors = [line for line in capsys.readouterr().err.splitlines() if "warning[" not in line]
    errors = [line for line in errors if line.startswith("penps:")]
    assert len(errors) == 1 and "--engine array" in errors[0], errors


def test_bench_names_the_engine(capsys, tmp_path) -> None:
    import json

    path = tmp_path / "tree.penps"
    path.write_text(tree_model(200))
    assert main(["bench", str(path), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["engine"] == "array" and data["programs"] == 200
    assert data["interp_ns_per_step"] > data["array_ns_per_step"] > 0
    assert data["array_ns_per_program_step"] == pytest.approx(data["array_ns_per_step"] / 200)


def _penps(args: list[str], cache: Path) -> subprocess.CompletedProcess[str]:
    # announce a cold compile at once: how long a compile takes depends on the machine
    env = dict(os.environ, PENPS_CACHE=str(cache), PENPS_PROGRESS_AFTER="0")
    return subprocess.run(
        [sys.executable, "-m", "penps.cli", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )


def _progress(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith(("compiling ", "compiled "))]


def test_compile_progress_line_on_a_cold_cache_only(tmp_path) -> None:
    path = tmp_path / "fresh.penps"
    path.write_text(tree_model(3, name="Fresh"))  # a model no cache has seen
    cold = _penps(["run", str(path), "--steps", "1"], tmp_path / "cache")
    assert cold.returncode == 0, cold.stderr
    assert "compiling Fresh: 3 programs..." in cold.stderr
    assert "compiled Fresh: 3 programs in" in cold.stderr
    warm = _penps(["run", str(path), "--steps", "1"], tmp_path / "cache")
    assert warm.returncode == 0 and not _progress(warm.stderr)
    path.write_text(tree_model(2, name="Other"))
    quiet = _penps(["bench", str(path), "--json"], tmp_path / "cache")
    assert quiet.returncode == 0 and not _progress(quiet.stderr)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["random200", "gated300"])
def test_wide_models_compile_with_the_jit(name: str, tmp_path) -> None:
    path = tmp_path / f"{name}.penps"
    path.write_text(WIDE[name])
    jit = _penps(["run", str(path), "--steps", "3", "--engine", "jit", "--csv", "-"], tmp_path)
    assert jit.returncode == 0 and "Traceback" not in jit.stderr, jit.stderr[-2000:]
    ref = _penps(["run", str(path), "--steps", "3", "--engine", "interp", "--csv", "-"], tmp_path)
    assert jit.stdout == ref.stdout


def test_bench_scale_refuses_bad_sizes(capsys) -> None:
    assert main(["bench-scale", "--sizes", "10,x"]) == 2
    assert main(["bench-scale", "--sizes", "0"]) == 2
    assert main(["bench-scale", "--model", "no/such/file.penps"]) == 2
    err = capsys.readouterr().err
    assert err.count("--sizes") == 2 and "Traceback" not in err
    assert "--model no/such/file.penps: no such file" in err


@pytest.mark.slow
def test_bench_scale_measures_a_generated_model(capsys) -> None:
    import json

    assert main(["bench-scale", "--sizes", "150", "--json"]) == 0
    (r,) = json.loads(capsys.readouterr().out)
    assert r["programs"] == 150 and r["engine"] == "array" and r["exit"] == 0
    assert r["cold_run_s"] > 0 and r["warm_run_cpu_s"] > 0 and r["cold_peak_mb"] > 0
    assert r["array_ns_per_program_step"] == pytest.approx(r["array_ns_per_step"] / 150)
    assert "jit_ns_per_step" not in r


@pytest.mark.slow
def test_bench_scale_with_the_jit_runs_and_times_the_jit(capsys) -> None:
    import json

    assert main(["bench-scale", "--sizes", "6", "--engine", "jit", "--json"]) == 0
    (r,) = json.loads(capsys.readouterr().out)
    assert r["engine"] == "jit" and r["exit"] == 0
    assert r["jit_ns_per_program_step"] == pytest.approx(r["jit_ns_per_step"] / 6)


@pytest.mark.slow
def test_bench_scale_measures_a_model_file(capsys, tmp_path) -> None:
    import json

    grid = (Path(__file__).parent.parent / "models/examples/grid_diffusion.penps").read_text()
    path = tmp_path / "grid.penps"
    path.write_text(grid.replace("param N = 256;", "param N = 12;"))
    assert main(["bench-scale", "--model", str(path), "--json"]) == 0
    (r,) = json.loads(capsys.readouterr().out)  # the model alone: no generated sizes
    assert r["model"] == "grid.penps" and r["programs"] == 2 * 12 * 12 and r["exit"] == 0
    assert r["engine"] == "array" and r["cold_run_s"] > 0 and r["cold_peak_mb"] > 0


def test_bench_scale_rows_print_the_ratio_to_the_target() -> None:
    from penps.cli.benchscale import HEADER, TARGET_NS_PER_PROGRAM_STEP, row

    r = {"programs": 100000, "engine": "array", "cold_run_s": 30.0, "cold_run_cpu_s": 20.0,
         "warm_run_s": 29.0, "warm_run_cpu_s": 19.5, "cold_peak_mb": 870, "warm_peak_mb": 860,
         "front_end_cpu_s": 14.2, "array_ns_per_step": 2.32e6,
         "array_ns_per_program_step": 23.2, "model": "tree100000"}  # fmt: skip
    line = row(r)
    assert TARGET_NS_PER_PROGRAM_STEP == 10.0 and "vs 10 ns" in HEADER
    assert " 2.32x " in line and "23.2" in line
    assert len(line.split()) == len(row({**r, "array_ns_per_program_step": 5.0}).split())
