"""Generated code: golden files, determinism, and that no model can inject code.

Refresh the golden files with ``pytest tests/test_codegen.py --update-golden``.
"""

from __future__ import annotations

import ast as pyast
import io
import os
import re
import tokenize

import numpy as np
import pytest
from astbuild import add, host_model, pavel_buiu, prog, sp, var

from penps import ast, ir
from penps.codegen.python import constant_names, generate, literal, safe_comment
from penps.frontend.lower import lower
from penps.runtime import System

GOLDEN = os.path.join(os.path.dirname(os.path.abspath(__file__)), "golden")
VERSION_LINE = re.compile(r"^# penps .*, numba .*, python .*$", re.M)


CASES = {
    "pavel_buiu_checked": (pavel_buiu, False),
    "pavel_buiu_ieee": (pavel_buiu, True),
    "host_model_checked": (host_model, False),
}


def _normalise(text: str) -> str:
    return VERSION_LINE.sub("# penps <version>, numba <version>, python <version>", text)


@pytest.mark.parametrize("case", sorted(CASES))
def test_golden_generated_code(case: str, update_golden: bool) -> None:
    build, ieee = CASES[case]
    text = _normalise(generate(lower(build(), "source text", "<test>"), ieee=ieee))
    path = os.path.join(GOLDEN, f"{case}.py")
    if update_golden:
        os.makedirs(GOLDEN, exist_ok=True)
        with open(path, "w", encoding="utf-8") as f:
            f.write(text)
        return
    with open(path, encoding="utf-8") as f:
        want = f.read()
    assert text == want, f"generated code changed; rerun with --update-golden if intended ({path})"


def test_generation_is_deterministic() -> None:
    irs = lower(host_model(), "x", "<test>")
    assert generate(irs) == generate(lower(host_model(), "x", "<test>"))


def test_header_names_source_hash_and_versions_and_program_lines() -> None:
    text = generate(lower(pavel_buiu(), "some source", "models/pb.penps"))
    assert "# source: models/pb.penps" in text
    from penps.frontend.lower import source_hash

    assert f"# source sha256: {source_hash('some source')}" in text
    assert re.search(r"^# penps \S+, numba \S+, python \S+$", text, re.M)
    assert "# m1 program 1 at <test>:5:5" in text  # astbuild spans use file <test>


def test_literals() -> None:
    assert literal(2.0) == "2.0"
    assert literal(-0.5) == "(-0.5)"
    assert literal(1e-300) == "1e-300"
    assert literal(float("inf")) == "math.inf"
    assert literal(float("-inf")) == "(-math.inf)"
    assert literal(float("nan")) == "math.nan"
    assert safe_comment("a\nb\r\x00c\u2028") == "a?b??c?"


# ---------------------------------------------------------------- injection

HOSTILE = [
    "__import__",
    "os",
    "lambda",
    "import",
    "buf",
    "ibuf",
    "step",
    "math",
    "np",
    "rng",
    "done",
    "a0",
    "f0",
    "X_a",
    "_GAMMA",
    "v" * 300,
    'x"); __import__("os").system("echo pwned',
    "a\nimport os\nb",
    "é",
]


def hostile_model() -> ast.System:
    names = [f"{h}" for h in HOSTILE]
    decls = [var(n, float(i + 1)) for i, n in enumerate(names)]
    progs = [
        prog(add(n, 1.0), [(1.0, names[(i + 1) % len(names)]), (2.0, n)])
        for i, n in enumerate(names)
    ]
    skin = ast.Membrane(
        "skin\nimport os", sp(), sp(), ast.PARALLEL, sp(), tuple(decls), tuple(progs), ()
    )
    return ast.System(
        "Evil\n__import__('os')",
        sp(),
        skin,
        (ast.Param("__builtins__", 2.0, sp()), ast.Param("p\nq", 1.0, sp())),
        None,
    )


ALLOWED_GLOBALS = {
    "math", "numba", "np", "init", "step", "sample", "range", "int", "abs", "min", "max",
    "N_SLOTS", "N_PARAMS", "N_PROGRAMS", "X0", "PARAMS", "WORK", "BUF_LEN",
    "_GAMMA", "_M1", "_M2", "_S11", "_S27", "_S30", "_S31", "_ONE", "_TWO_M53", "_DEG",
    "_HALF_PI", "_INIT_SIG", "_STEP_SIG", "_SAMPLE_SIG", "_FAIL_SIG", "_fail", "which",
    "kind", "offset", "err", "status", "rng", "steps", "_FIN", "_CON", "_NEG0", "j",
    "buf", "ibuf", "n", "inputs", "outputs", "halt", "eh", "r", "k", "h", "s0", "_",
    "steps0", "done",  # the host sample's counters
    "drawn", "bad",  # a split step's generator state, a split init's flag
    # the select intrinsic: fixed text, no model name reaches it
    "_sel", "typingctx", "c", "a", "b", "sig", "codegen", "context", "builder", "signature",
    "args", "_ld", "_st", "_acc", "i", "v", "make", "ary", "ptr",
    "_bits", "x", "fast",  # the bits of a double; whether the specialised sample ran
    # the plain-Python fallback for NUMBA_DISABLE_JIT=1: fixed text too
    "warnings", "RuntimeWarning", "__name__",
}  # fmt: skip
ALLOWED_PATTERN = re.compile(
    r"(X_[A-Za-z0-9_]{1,40}|SLOT_\d+|P_[A-Za-z0-9_]{1,40}|PARAM_\d+"
    r"|[acefgpqrstvy]\d+|z[abc]\d+"
    r"|[fgn]\d+_\d+|m\d+_\d+_\d+|bad\d+|h\d+|b\d+"  # the specialised sample
    r"|_(produce|consume|distribute|init|FIN)\d+|(flags|values)\d+)"  # a split step's chunks
)


def test_hostile_names_cannot_inject_code_into_a_split_step(monkeypatch) -> None:
    import penps.codegen.python

    monkeypatch.setattr(penps.codegen.python, "SPLIT_PROGRAMS", 0)
    monkeypatch.setattr(penps.codegen.python, "CHUNK_PROGRAMS", 1)
    assert "def _produce0(" in generate(lower(hostile_model(), "", "x.penps"))
    test_hostile_names_cannot_inject_code()


def test_hostile_names_cannot_inject_code() -> None:
    irs = lower(hostile_model(), "", "evil\nimport os\n.penps")
    text = generate(irs)
    tree = pyast.parse(text)
    for node in pyast.walk(tree):
        if isinstance(node, pyast.Import):
            assert [a.name for a in node.names] in (["math"], ["numba"], ["numpy"], ["warnings"])
        assert not isinstance(node, pyast.ImportFrom)
        if isinstance(node, pyast.Name):
            assert node.id in ALLOWED_GLOBALS or ALLOWED_PATTERN.fullmatch(node.id), node.id
        if isinstance(node, pyast.Attribute):
            base = node.value
            assert isinstance(base, pyast.Attribute | pyast.Name)
        if isinstance(node, pyast.Constant) and isinstance(node.value, str):
            docstring = ("Compiled ENPS", "Compute the", "Run n", "One host", "Record a runtime")
            docstring += ("``a if c else b``", "``a[i]", "The 64 bits of a float64")
            docstring += ("Choose and produce", "What programs", "The shares of", "The initial")
            fixed = ("numpy", "ignore", "overflow encountered")  # error_model, warnings filter
            assert node.value in fixed or node.value.startswith(docstring)
    # comments stay on their line and are plain ASCII
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type == tokenize.COMMENT:
            assert all(" " <= c <= "~" for c in tok.string)
    # identifiers from the model appear only prefixed, never bare
    code_names = {
        t.string
        for t in tokenize.generate_tokens(io.StringIO(text).readline)
        if t.type == tokenize.NAME
    }
    assert "__import__" not in code_names and "os" not in code_names
    assert "__builtins__" not in code_names and "lambda" not in code_names
    slots, params = constant_names(irs)
    assert "X_lambda" in slots and "X___import__" in slots
    assert any(s.startswith("SLOT_") for s in slots)  # the long and the odd names
    assert params == ["P___builtins__", "PARAM_1"]


def test_hostile_model_runs_and_matches_interpreter() -> None:
    irs = lower(hostile_model(), "", "evil\nimport os\n.penps")
    a = System(irs, "jit").run(5)
    b = System(irs, "interp").run(5)
    np.testing.assert_array_equal(a, b)


def test_unknown_function_or_operator_is_refused() -> None:
    base = lower(pavel_buiu(), "", "<test>")
    bad_fn = ir.Fn("__import__", (ir.Const(1.0),))
    bad_op = ir.Bin("; import os;", ir.Const(1.0), ir.Const(2.0))
    for bad in (bad_fn, bad_op):
        p0 = base.programs[0]
        progs = (ir.IRProgram(0, 0, bad, (), None, p0.repartition, p0.span, p0.label),)
        sysm = ir.IRSystem(
            base.name, base.file, base.source_hash, base.slots, base.params, base.init,
            (ir.IRMembrane(0, "m1", ir.PARALLEL, None, (0,)),), progs, None,
        )  # fmt: skip
        with pytest.raises(ValueError):
            generate(sysm)


# ---------------------------------------------------------------- the combined checks


def _big_values_model(third: float) -> ast.System:
    # x and y are huge and finite: their sum overflows, which alone is no error; the third
    # program divides by w (a division by zero when w == 0)
    from astbuild import binop, membrane, system

    skin = membrane(
        "m",
        [var("x", 1e308), var("y", 1e308), var("w", third), var("u", 0.0), var("v", 0.0)],
        [
            prog("x", [(1.0, "u")]),
            prog("y", [(1.0, "v")]),
            prog(binop("/", 1.0, "w"), [(1.0, "w")]),
        ],
        mode=ast.PARALLEL,
    )
    return system(skin)


def test_overflowing_sum_of_finite_values_is_not_an_error() -> None:
    irs = lower(_big_values_model(2.0), "", "<test>")
    assert "v0 = " in generate(irs)  # the values are checked through their sum
    a = System(irs, "jit").run(3)
    b = System(irs, "interp").run(3)
    np.testing.assert_array_equal(a, b)


def test_first_failing_program_is_reported_with_the_sum_check() -> None:
    from penps.engines.interp import PenpsRuntimeError

    irs = lower(_big_values_model(0.0), "", "<test>")
    outcomes = []
    for engine in ("jit", "interp"):
        s = System(irs, engine)
        with pytest.raises(PenpsRuntimeError) as info:
            s.step(2)
        outcomes.append((str(info.value), s.ibuf[:5].tolist(), s.state.tolist()))
    assert outcomes[0] == outcomes[1]


def test_kernels_do_no_reference_counting() -> None:
    # numba's incref/decref around a large kernel cost more than a small model's step
    text = generate(lower(host_model(), "x", "<test>"))
    decorators = [line for line in text.splitlines() if line.startswith("@numba.njit")]
    assert decorators and all("_nrt=False" in d for d in decorators)


def test_failing_step_leaves_every_consumed_slot_as_it_was() -> None:
    # six consumptions before the failing program: the step's new values are locals, so
    # nothing of the failing step reaches buf
    from astbuild import binop, membrane, system

    from penps.engines.interp import PenpsRuntimeError

    names = [f"x{i}" for i in range(7)]
    progs = [prog(n, [(1.0, names[(i + 1) % 7])]) for i, n in enumerate(names[:-1])]
    progs.append(prog(binop("/", "x6", "x0"), [(1.0, "x0")]))
    skin = membrane("m", [var(n, float(i)) for i, n in enumerate(names)], progs)
    irs = lower(system(skin), "", "<test>")
    outcomes = []
    for engine in ("jit", "interp"):
        s = System(irs, engine)
        with pytest.raises(PenpsRuntimeError) as info:
            s.step(3)  # x0 is 0: a division by zero in step 1, after six consumptions
        outcomes.append((str(info.value), s.ibuf[:5].tolist(), s.buf.tolist()))
    assert outcomes[0] == outcomes[1]


def test_random_membrane_branch_free_checks_only_the_chosen_program() -> None:
    # the division by zero is evaluated every step (branch-free) but is an error only
    # in a step whose draw chose it
    from astbuild import binop, membrane, system

    from penps.engines.interp import PenpsRuntimeError

    skin = membrane(
        "walk",
        [var("x", 0.0), var("y", 0.0)],
        [prog(binop("/", 1.0, "x"), [(1.0, "y")]), prog(add("x", 0.0), [(1.0, "x")])],
        mode=ast.RANDOM,
    )
    irs = lower(system(skin), "", "<test>")
    assert "_sel(a0" in generate(irs)
    for seed in range(6):
        outcomes = []
        for engine in ("jit", "interp"):
            s = System(irs, engine, seed=seed)
            try:
                s.step(20)
                outcomes.append(("ok", s.ibuf[:5].tolist(), s.buf.tolist()))
            except PenpsRuntimeError as e:
                outcomes.append((str(e), s.ibuf[:5].tolist(), s.buf.tolist()))
        assert outcomes[0] == outcomes[1]


def test_random_program_sending_two_shares_to_one_slot() -> None:
    # found by hypothesis: both shares of the chosen program count
    from astbuild import membrane, system

    skin = membrane(
        "walk",
        [var("x", 1.0), var("y", 1.0)],
        [prog("x", [(1.0, "x")]), prog("x", [(1.0, "x"), (1.0, "x")]), prog("y", [(1.0, "y")])],
        mode=ast.RANDOM,
    )
    irs = lower(system(skin), "", "<test>")
    for ieee in (False, True):
        a = System(irs, "jit", seed=3, ieee=ieee).run(12)
        b = System(irs, "interp", seed=3, ieee=ieee).run(12)
        np.testing.assert_array_equal(a, b)


def test_generated_module_runs_without_numba_jit(tmp_path) -> None:
    """STYLE: a person can run the generated code as plain Python (NUMBA_DISABLE_JIT=1)."""
    import os
    import subprocess
    import sys

    code = (
        "import penps\n"
        "s = penps.load('models/examples/pavel_buiu.penps').compile(engine='jit')\n"
        "print(s.run(2)[2, 1])\n"
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1", PENPS_CACHE=str(tmp_path))
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=root, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert abs(float(out.stdout) - 178 / 9) < 1e-12
    assert "Warning" not in out.stderr


# the C back end's and the C language's reserved words (C11 and C23, and the names a C
# translation unit commonly declares); a penps name must never clash with them either
C_WORDS = (
    "auto break case char const continue default do double else enum extern float for goto "
    "if inline int long register restrict return short signed sizeof static struct switch "
    "typedef union unsigned void volatile while _Alignas _Alignof _Atomic _Bool _Complex "
    "_Generic _Imaginary _Noreturn _Static_assert _Thread_local alignas alignof bool "
    "constexpr false nullptr static_assert thread_local true typeof typeof_unqual "
    "main size_t uint64_t int64_t NAN INFINITY isfinite fabs floor ceil pow sqrt exp log "
    "memcpy errno stdin stdout NULL"
).split()


#: family models too large for the jit (loading them alone takes a minute)
ARRAY_ONLY = {"grid_diffusion.penps"}


def _generated_identifiers() -> list[str]:
    """Every identifier the code generator writes, for the shipped example models."""
    from penps.pipeline import load

    found: set[str] = set()
    examples = os.path.join(os.path.dirname(GOLDEN), "..", "models", "examples")
    for name in sorted(os.listdir(examples)):
        if name.endswith(".penps"):
            if name in ARRAY_ONLY:
                continue
            model = load(os.path.join(examples, name))
            for ieee in (False, True):
                text = generate(model.ir, ieee=ieee)
                for t in tokenize.generate_tokens(io.StringIO(text).readline):
                    if t.type == tokenize.NAME and t.string.isascii():
                        found.add(t.string)
    return sorted(found)


def colliding_model() -> tuple[str, list[str]]:
    """A penps model whose every name (system, membranes, parameters, variables, enzymes,
    host names) is an identifier of the generated module or a C keyword."""
    from penps.frontend.syntax import KEYWORDS
    from penps.functions import FUNCTIONS

    names = sorted(
        {n for n in _generated_identifiers() + C_WORDS if n not in KEYWORDS | set(FUNCTIONS)}
    )
    params, enzymes, rest = names[:6], names[6:10], names[10:-4]
    lines = [f"system {names[-1]} {{", f"    param {', '.join(f'{p} = 0.5' for p in params)};"]
    lines.append(f"    membrane {names[-2]} {{")
    lines.append(f"        var {', '.join(f'{v} = {i % 7 + 1}' for i, v in enumerate(rest))};")
    lines.append(f"        enzyme {', '.join(f'{e} = 3' for e in enzymes)};")
    for g in range(0, len(rest), 8):
        group = rest[g : g + 8]
        gate = f" [{enzymes[g // 8 % len(enzymes)]} ->] " if g % 16 else " -> "
        prod = " + ".join(group) + f" * {params[g // 8 % len(params)]}"
        lines.append(f"        {prod}{gate}{' + '.join(f'1|{v}' for v in group)};")
    lines.append(f"        {enzymes[0]} + 1 -> 1|{enzymes[0]};")
    inner, x = names[-3], names[-4]
    lines.append(f"        membrane {inner} random {{ var {x} = 1; {x} -> 1|{rest[2]}; }}")
    lines.append("    }")
    lines.append(
        f"    host {{ input {rest[0]}; output {rest[1]}; run until {enzymes[0]} < 1 max 3; }}"
    )
    lines.append("}")
    return "\n".join(lines) + "\n", names


def test_names_colliding_with_generated_identifiers_and_c_keywords() -> None:
    from penps.pipeline import load_text

    text, names = colliding_model()
    must = "buf ibuf step sample init np math numba s0 f0 _ld _sel X_a WORK int return main NAN"
    assert set(must.split()) <= set(names)
    model = load_text(text, "collide.penps")
    assert not [d for d in model.warnings if d.is_error]
    assert len(model.ir.slots) > 100
    code = generate(model.ir)
    assert_no_model_name_in_code(code, set(names))
    slots, params = constant_names(model.ir)
    assert len(set(slots + params)) == len(slots) + len(params)
    # what it computes: the C back end's build in test_cbackend.py (fast), numba's below (slow)


@pytest.mark.slow  # numba compiles 276 slots of colliding names: about half a minute cold
def test_names_colliding_with_generated_identifiers_compile_with_numba() -> None:
    from penps.pipeline import load_text

    model = load_text(colliding_model()[0], "collide.penps")
    assert_colliding_runs_like_the_interpreter(model, "jit")


def assert_colliding_runs_like_the_interpreter(model, engine: str) -> None:  # type: ignore[no-untyped-def]
    jit = model.compile(engine=engine)
    ref = model.compile(engine="interp")
    np.testing.assert_array_equal(jit.run(4), ref.run(4))
    jit.reset()
    ref.reset()
    for k in range(3):
        np.testing.assert_array_equal(jit.sample([float(k)]), ref.sample([float(k)]))
        np.testing.assert_array_equal(jit.state, ref.state)


def assert_no_model_name_in_code(text: str, names: set[str]) -> None:
    """Every identifier of ``text`` is fixed text or a prefixed model name (a model name
    appears bare only where it is also one of those), and no module-level name is bound
    twice (two model names never share a constant)."""
    tree = pyast.parse(text)
    for node in pyast.walk(tree):
        if isinstance(node, pyast.Name):
            assert node.id in ALLOWED_GLOBALS or ALLOWED_PATTERN.fullmatch(node.id), node.id
    bound = [
        t.id
        for node in tree.body
        if isinstance(node, pyast.Assign)
        for t in node.targets
        if isinstance(t, pyast.Name)
    ]
    assert len(bound) == len(set(bound))
    assert {f"X_{n}" for n in names} & set(bound)  # the model's names are there, prefixed


def test_halting_condition_reading_a_parameter_runs_on_the_steps_locals(tmp_path) -> None:
    # the halting condition reads a parameter and a slot the programs never read: both
    # must be locals of the step function (its state is kept in locals for the call)
    import penps

    src = tmp_path / "h.penps"
    src.write_text(
        "system H {\n    param limit = 2.5;\n    membrane m {\n        var x = 0, seen = 0;\n"
        "        x + 1 -> 1|x;\n        1 -> 1|seen;\n    }\n"
        "    host {\n        input x;\n        output x, seen;\n"
        "        run until seen > limit max 6;\n    }\n}\n"
    )
    outs = {}
    for engine in ("jit", "interp"):
        for limit in (2.5, 0.5):
            s = penps.load(src, params={"limit": limit}).compile(engine=engine)
            rows = [s.sample([v]).tolist() + [s.last_steps] for v in (0.0, 4.0, -1.0)]
            outs[engine, limit] = rows
    assert outs["jit", 2.5] == outs["interp", 2.5]
    assert outs["jit", 0.5] == outs["interp", 0.5]
    assert outs["jit", 2.5] != outs["jit", 0.5]  # the parameter decides when it halts
