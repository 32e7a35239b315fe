"""The specialised host sample (penps.codegen.specialise) against the general one.

The schedule decides PIDMC's gates; the compiled sample takes the specialised steps only
under its guards, and falls back to the general step (same results, same errors) when a
guard fails or a check fails inside a specialised step.
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from astbuild import binop, enz, membrane, prog, sp, system, var

import penps
from penps import ast
from penps.codegen import python as codegen
from penps.codegen import specialise
from penps.engines.interp import PenpsRuntimeError
from penps.frontend.lower import lower
from penps.runtime import System

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PIDMC = os.path.join(ROOT, "models", "pidmc.penps")


def _labels(irs, step: specialise.Step, status: str) -> set[str]:
    return {p.label for p in irs.programs if step.status[p.index] == status}


def test_pidmc_schedule_decides_the_phases() -> None:
    irs = penps.load(PIDMC).ir
    sched = specialise.schedule(irs)
    assert sched is not None
    first = sched.root
    assert _labels(irs, first, specialise.GATED) == set()  # step 1: every gate decided
    # step 1 runs the read phase: Pr1/Pr3,control, Pr_read, Pr_next, sgn, keep, OFF, ...
    assert len(_labels(irs, first, specialise.ACTIVE)) == 9
    (second,) = first.children
    assert second is not None
    # step 2: the expert zones are data: Pr2,control and Pr4,control choose the continuation
    assert [irs.programs[i].label for i in second.forks] == [
        "ComputeControlValue program 5",
        "ComputeControlValue program 6",
    ]
    leaves = [n for n in sched.root.nodes() if all(c is None for c in n.children)]
    assert len(leaves) == 4
    # only E_s's data tests (Pr5/Pr6,control) and the termination stay open at step 4
    for leaf in leaves[:3]:
        assert _labels(irs, leaf, specialise.GATED) <= {
            "ComputeControlValue program 9",
            "ComputeControlValue program 10",
        }
    assert sched.params and sched.exact and sched.bounded
    text = codegen.generate(irs)
    assert "# the specialised sample (penps.codegen.specialise)" in text


def _pair(irs, **params: float) -> tuple[System, System]:
    return System(irs, "jit", params=params), System(irs, "interp", params=params)


def _same_samples(jit: System, ref: System, inputs: np.ndarray) -> None:
    for row in inputs:
        try:
            out_j = jit.sample(row)
        except PenpsRuntimeError as e:
            with pytest.raises(PenpsRuntimeError) as info:
                ref.sample(row)
            assert str(info.value) == str(e)
            np.testing.assert_array_equal(jit.buf, ref.buf)
            assert (jit.ibuf == ref.ibuf).all()
            return
        out_r = ref.sample(row)
        np.testing.assert_array_equal(out_j, out_r)
        np.testing.assert_array_equal(jit.buf, ref.buf)
        assert (jit.ibuf == ref.ibuf).all()


#: a value of each parameter the specialised steps assume, one at a time, that changes
#: the samples (flips gates or changes values; sgn_gain counts only with sgn_mode 1)
PARAM_CHANGES = [
    {"K": 0.05},
    {"zeta1": 1.0},
    {"zeta2": 1.0},
    {"zeta3": 1.0},
    {"P": 1.0},
    {"Q": 3.0},
    {"M1": 0.3},
    {"M2": 0.5},
    {"emax": 0.5},
    {"zones": 0.0},
    {"sgn_mode": 1.0},
    {"sgn_mode": 1.0, "sgn_gain": 3.0},
    {"w_floor": 0.0},
    {"big": 1.0},
]
#: exact slots the first step writes before any program reads them: no value there changes
#: a sample, so their guard cannot be seen failing
OVERWRITTEN_FIRST = {"sgn", "Ek"}


def _run(s: System, inputs: np.ndarray) -> list[object]:
    """The outputs of each sample, and the state, or the error that stopped them."""
    seen: list[object] = []
    try:
        for row in inputs:
            seen.append(s.sample(row).tolist())
    except PenpsRuntimeError as e:
        seen.append(str(e))
    return [*seen, s.state.tolist()]


def _moved(v: float) -> float:
    return 1e300 if v == 0.0 else -v


@pytest.mark.parametrize("change", ["none", "param", "state out of bounds", "exact slot"])
def test_pidmc_guards_fall_back_to_the_general_step(change: str) -> None:
    # each guard of the specialised sample fails in turn: every parameter it assumes, every
    # slot it assumes exact, every slot and input it assumes bounded; the jit must then give
    # the general step's samples, and (for parameters and exact slots) those differ from
    # the assumed case, so a sample that ignored the guard would be caught
    irs = penps.load(PIDMC).ir
    sched = specialise.schedule(irs)
    assert sched is not None and irs.host is not None
    names = [s.name for s in irs.slots]
    fixed = set(irs.host.restore) | set(irs.host.inputs)  # set by the sample itself
    rng = np.random.default_rng(3)
    inputs = rng.normal(scale=0.7, size=(40, 3))
    jit, ref = _pair(irs)
    _same_samples(jit, ref, inputs[:10])
    warm = ref.buf.copy(), ref.ibuf.copy()  # after 10 samples, away from the initial state

    def from_warm(**params: float) -> tuple[System, System]:
        pair = _pair(irs, **params)
        for s in pair:
            s.buf[: warm[0].size] = warm[0]
            s.ibuf[:] = warm[1]
            for k, v in params.items():
                s.params[k] = v
        return pair

    assumed = _run(from_warm()[1], inputs[10:13])
    if change == "none":
        _same_samples(*from_warm(), inputs[10:])
    elif change == "param":
        varied = {k for c in PARAM_CHANGES for k in c}
        assert {irs.params[i].name for i, _ in sched.params} >= varied
        for params in PARAM_CHANGES:
            jit, ref = from_warm(**params)
            _same_samples(jit, ref, inputs[10:])
            assert _run(from_warm(**params)[1], inputs[10:13]) != assumed, params
    elif change == "exact slot":
        free = [(i, v) for i, v in sched.exact if i not in fixed]
        assert {names[i] for i, _ in free} >= OVERWRITTEN_FIRST | {"z_c", "E_c", "x_1"}
        for i, v in free:
            for s in (pair := from_warm()):
                s.state[i] = _moved(v)
            _same_samples(*pair, inputs[10:20])
            if names[i] not in OVERWRITTEN_FIRST:
                ref = from_warm()[1]
                ref.state[i] = _moved(v)
                assert _run(ref, inputs[10:13]) != assumed, names[i]
    else:  # state out of bounds, every bounded slot (BOUND = 1e30) and every bounded input,
        # just beyond and beyond big (1e300), where the gates the schedule decided flip
        for i in sched.bounded:
            for far in (3e30, -3e30, 2e300, -2e300):
                pair = from_warm()
                if i in irs.host.inputs:
                    rows = inputs[10:16].copy()
                    rows[:, irs.host.inputs.index(i)] = far
                else:
                    rows = inputs[10:16]
                    for s in pair:
                        s.state[i] = far
                _same_samples(*pair, rows)


def _faulting_host() -> ast.System:
    # a gate on an enzyme read alone never opens (decided); 1/x faults at x == 0
    m = membrane(
        "m",
        [var("x"), var("y"), var("u"), enz("E", 1.0), enz("F", 0.0)],
        [
            prog(binop("/", 1.0, "x"), [(1, "y")]),
            prog("E", [(1, "F")], "E"),
            prog(binop("*", "y", 2.0), [(1, "u")]),
        ],
    )
    host = ast.Host(
        sp(),
        inputs=(ast.Name(sp(), "x"),),
        outputs=(ast.Name(sp(), "u"),),
        restore=(ast.Name(sp(), "E"),),
        steps=1,
        until=None,
    )
    return system(m, host=host, n="Faulting")


def test_a_fault_inside_the_specialised_steps_is_the_general_steps_fault() -> None:
    irs = lower(_faulting_host(), "", "<test>")
    sched = specialise.schedule(irs)
    assert sched is not None and sched.root.status[1] == specialise.IDLE
    jit, ref = _pair(irs)
    _same_samples(jit, ref, np.array([[2.0], [0.5], [0.0], [1.0]]))
    assert jit.failed and jit.steps == ref.steps


def _outcome(e, x: list[float], p: list[float]) -> object:
    """The bytes of a value, or the kind of fault (the same faults must stay)."""
    from penps.engines.interp import evaluate

    try:
        return np.float64(evaluate(e, x, p, False)).tobytes()
    except Exception as e:  # penps.engines.interp's internal fault carries the kind
        return ("fault", getattr(e, "kind", type(e)))


def test_simplified_productions_give_the_same_doubles() -> None:
    from penps.frontend.lower import expr_text

    irs = penps.load(PIDMC).ir
    sched = specialise.schedule(irs)
    assert sched is not None
    params = [p.default for p in irs.params]
    rng = np.random.default_rng(11)
    changed = 0
    for step in sched.root.nodes():
        for pr in irs.programs:
            if step.status[pr.index] == specialise.IDLE:
                continue
            simple = specialise.simplify(pr.production, sched, step.start)
            changed += simple != pr.production
            for _ in range(200):
                # states the guards admit: the exact slots as assumed, the others bounded
                x = rng.normal(scale=rng.choice([1e-300, 1e-3, 1.0, 1e3]), size=len(irs.slots))
                x[rng.random(len(irs.slots)) < 0.1] = -0.0
                for i, v in sched.exact:
                    x[i] = v
                xs = x.tolist()
                want = _outcome(pr.production, xs, params)
                got = _outcome(simple, xs, params)
                assert got == want, expr_text(pr.production, irs)
    assert changed > 0
    sgn = next(p for p in irs.programs if "tanh" in expr_text(p.production, irs))
    first = specialise.simplify(sgn.production, sched, sched.root.start)
    assert "tanh" not in expr_text(first, irs)
