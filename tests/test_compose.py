"""Composition: systems used as membranes of another (``use "FILE" as NAME { ... }``).

An instance is its system renamed and placed, so a swarm of PIDMC copies samples exactly
as the copies do alone; the using system cannot name an instance's variables (locality);
errors of a used file are shown in that file; and the example runs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import penps
from penps.cli import main
from penps.diagnostics import CompileError
from penps.pipeline import front

ROOT = Path(__file__).resolve().parent.parent
SWARM = ROOT / "models" / "examples" / "swarm.penps"
COUNTER = """system Counter {
    param step = 1;
    membrane c {
        var n = 0, k = 0;
        n + step -> 1|n;
        k + 1 -> 1|k;
    }
    host { input k; output n; run 2; }
}
"""


def write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    "engine",
    # the jit compiles N specialised PIDMC copies: minutes on a cold cache (pytest -m slow)
    ["array", pytest.param("jit", marks=pytest.mark.slow)],
)
def test_a_swarm_samples_as_its_controllers_do_alone(engine: str) -> None:
    n = 3
    swarm = penps.load(SWARM, params={"N": n}).compile(engine=engine)
    alone = [
        penps.load(ROOT / "models" / "pidmc.penps", params={"zeta1": 12 + 2 * i}).compile()
        for i in range(n)
    ]
    rng = np.random.default_rng(5)
    for _ in range(300):
        inputs = rng.normal(scale=0.05, size=(n, 3))
        out = swarm.sample(inputs.ravel())
        want = [a.sample(x)[0] for a, x in zip(alone, inputs, strict=True)]
        np.testing.assert_array_equal(out, want)
        assert int(swarm.ibuf[5]) == 4 and swarm.ibuf[6] == 1  # 4 steps, halted


def test_instances_are_renamed_membranes_with_their_overrides(tmp_path: Path) -> None:
    write(tmp_path, "counter.penps", COUNTER)
    outer = write(
        tmp_path,
        "pair.penps",
        """system Pair {
    param N = 3;
    membrane top {
        var total;
        for i in 0..N-1 { use "counter.penps" as cnt[i] parallel { step = i + 1; } }
    }
    host { output total; }
}
""",
    )
    model = penps.load(outer)
    names = [s.name for s in model.ir.slots]
    assert names == ["total", *(f"cnt[{i}].{v}" for i in range(3) for v in "nk")]
    assert [m.name for m in model.ir.membranes] == ["top", "cnt[0]", "cnt[1]", "cnt[2]"]
    assert {m.mode for m in model.ir.membranes[1:]} == {"parallel"}
    assert [p.name for p in model.ir.params] == []  # N fixed; the instances' step too
    s = model.compile(engine="interp")
    out = s.sample([10.0, 20.0, 30.0])  # inputs: each cnt[i].k, in order
    assert list(out) == [0.0, 2.0, 4.0, 6.0]  # total, then each cnt[i].n after 2 steps
    assert s["cnt[2].k"] == 32.0


def test_the_using_system_cannot_name_an_instance_variable(tmp_path: Path) -> None:
    write(tmp_path, "counter.penps", COUNTER)
    outer = write(
        tmp_path,
        "peek.penps",
        'system P { membrane top { var t; n -> 1|t; use "counter.penps" as c; } }',
    )
    f = front(outer.read_text(), str(outer))
    (d,) = [d for d in f.diagnostics if d.is_error]
    assert d.code == "E0101" and "`n`" in d.message  # `n` exists only as `c.n`


def test_an_error_in_a_used_file_is_shown_in_that_file(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    write(tmp_path, "bad.penps", COUNTER.replace("k + 1 -> 1|k;", "k + 1 -> 1|nope;"))
    outer = write(tmp_path, "o.penps", 'system O { membrane m { use "bad.penps" as b; } }')
    assert main(["check", str(outer)]) == 1
    err = capsys.readouterr().out
    assert "bad.penps:6:20: error[E0101]: undeclared name `b.nope`" in err
    assert "6 |         k + 1 -> 1|nope;" in err  # the used file's line
    assert "in instance `b` of `bad.penps` (used at 1:29)" in err
    with pytest.raises(CompileError):
        penps.load(outer)


def test_a_cycle_through_two_files_is_refused(tmp_path: Path) -> None:
    write(tmp_path, "a.penps", 'system A { membrane m { use "b.penps" as x; } }')
    b = write(tmp_path, "b.penps", 'system B { membrane m { use "a.penps" as y; } }')
    codes = {d.code for d in front(b.read_text(), str(b)).diagnostics}
    assert "E0609" in codes


def test_graph_draws_an_instance_once_and_unfolds_it(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["graph", str(SWARM)]) == 0
    folded = capsys.readouterr().out
    assert 'label="ctl[i] = use \\"../pidmc.penps\\"\\nzeta1 = 12 + 2*i"' in folded
    assert "ctl[0].Ucur" not in folded
    assert main(["graph", str(SWARM), "--unfold"]) == 0
    assert "ctl[3].Ucur" in capsys.readouterr().out


def test_emit_expanded_says_why_it_cannot_write_instances(capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["compile", str(SWARM), "--emit", "expanded"]) == 2
    assert "--emit ir" in capsys.readouterr().err
