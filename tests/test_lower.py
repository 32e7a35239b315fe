"""Lowering: slot order, name resolution, reads, weights, modes, host."""

from __future__ import annotations

import pytest
from astbuild import add, host_model, membrane, mul, pavel_buiu, prog, system, var

from penps import ast, ir
from penps.diagnostics import CompileError
from penps.frontend.lower import format_ir, lower, reads_of, source_hash


def test_slots_in_preorder_declaration_order() -> None:
    irs = lower(pavel_buiu(), "text", "f.penps")
    assert [s.name for s in irs.slots] == [
        "x_1_1", "x_2_1", "x_3_1", "e_1_1", "e_2_1", "x_1_2", "x_2_2", "e_1_2",
        "x_1_3", "x_2_3", "x_3_3",
    ]  # fmt: skip
    assert [s.membrane for s in irs.slots] == [0] * 5 + [1] * 3 + [2] * 3
    assert irs.slots[3].kind == ast.ENZYME
    assert irs.source_hash == source_hash("text") and irs.file == "f.penps"


def test_layout_overrides_slot_order() -> None:
    s = pavel_buiu()
    order = ("x_1_3", "x_2_3", "x_3_3") + tuple(n for n in (
        "x_1_1", "x_2_1", "x_3_1", "e_1_1", "e_2_1", "x_1_2", "x_2_2", "e_1_2"))  # fmt: skip
    irs = lower(ast.System(s.name, s.span, s.skin, layout=order), "", "<t>")
    assert tuple(sl.name for sl in irs.slots) == order
    assert irs.programs[4].reads == (0, 1, 2)


def test_bad_layout_is_a_compile_error() -> None:
    s = pavel_buiu()
    with pytest.raises(CompileError):
        lower(ast.System(s.name, s.span, s.skin, layout=("x_1_1",)), "", "<t>")


def test_modes_and_parents() -> None:
    irs = lower(pavel_buiu(), "", "<t>")
    assert [m.mode for m in irs.membranes] == [ir.ENZYMATIC, ir.ENZYMATIC, ir.RANDOM]
    assert [m.parent for m in irs.membranes] == [None, 0, 0]
    assert [m.programs for m in irs.membranes] == [(0, 1, 2), (3,), (4,)]
    par = system(membrane("m", [var("a")], [prog("a", [(1, "a")])], mode=ast.PARALLEL))
    assert lower(par, "", "<t>").membranes[0].mode == ir.PARALLEL


def test_program_reads_weights_gate_label() -> None:
    irs = lower(pavel_buiu(), "", "<t>")
    p = irs.programs[1]
    assert p.reads == (1, 2)
    assert p.enzyme == 3
    assert p.repartition == ((1, 1 / 3), (5, 2 / 3))
    assert p.label == "m1 program 2"
    assert irs.programs[3].label == "m2 program 1"


def test_reads_are_distinct_in_first_appearance_order() -> None:
    s = system(
        membrane(
            "m",
            [var("a"), var("b"), var("c")],
            [prog(add(mul("c", "a"), add("a", "c"), "b"), [(1, "a")])],
            mode=ast.PARALLEL,
        ),
        params=[("k", 2)],
    )
    irs = lower(s, "", "<t>")
    assert irs.programs[0].reads == (2, 0, 1)
    assert reads_of(ir.Bin("+", ir.ParamRef(0), ir.Ref(1))) == (1,)


def test_same_target_twice_stays_two_entries_and_weights_normalised() -> None:
    s = system(membrane("m", [var("a"), var("t")], [prog("a", [(1, "t"), (3, "t"), (0.5, "a")])]))
    rep = lower(s, "", "<t>").programs[0].repartition
    assert rep == ((1, 1 / 4.5), (1, 3 / 4.5), (0, 0.5 / 4.5))


def test_initial_values_and_params() -> None:
    irs = lower(host_model(), "", "<t>")
    assert [p.name for p in irs.params] == ["gain", "lim"]
    k = irs.slot("K").index
    assert irs.init[k] == ir.ParamRef(0)
    assert irs.programs[1].production.args[2] == ir.Bin(
        "/", ir.Const(1.0), ir.Bin("+", ir.ParamRef(1), ir.Const(1.0))
    )


def test_host_lowered() -> None:
    irs = lower(host_model(), "", "<t>")
    h = irs.host
    assert h is not None
    assert h.inputs == (irs.slot("e_in").index,)
    assert h.outputs == (irs.slot("u").index,)
    assert h.restore == (irs.slot("K").index,)
    assert h.max_steps == 4
    assert h.until == ir.Bin(">", ir.Ref(irs.slot("E_T").index), ir.Const(0.5))


def test_unresolved_name_is_a_compile_error_not_a_keyerror() -> None:
    s = system(membrane("m", [var("a")], [prog("zz", [(1, "a")])]))
    with pytest.raises(CompileError) as info:
        lower(s, "", "<t>")
    assert info.value.diagnostics[0].code == "E0101"
    # an initial value may not read a variable
    s = system(membrane("m", [var("a"), var("b", "a")], [prog("a", [(1, "a")])]))
    with pytest.raises(CompileError):
        lower(s, "", "<t>")


def test_format_ir_is_readable() -> None:
    text = format_ir(lower(host_model(), "", "<t>"))
    assert "system Controller" in text
    assert "run until E_T > 0.5 max 4" in text
    assert "F = max(E_T, 0.0, 1.0 / (lim + 1.0))" in text
    e = ir.Neg(ir.Bin("^", ir.Const(2.0), ir.Const(2.0)))
    from penps.frontend.lower import expr_text

    irs = lower(pavel_buiu(), "", "<t>")
    assert expr_text(e, irs) == "-2.0^2.0"
    assert expr_text(ir.Bin("^", ir.Neg(ir.Const(2.0)), ir.Const(2.0)), irs) == "(-2.0)^2.0"
    assert expr_text(
        ir.Bin("-", ir.Const(1.0), ir.Bin("-", ir.Const(2.0), ir.Const(3.0))), irs
    ) == ("1.0 - (2.0 - 3.0)")
