"""The whole specialised sample (penps.codegen.specialise.plan), statement by statement.

The plan is run here by a small evaluator of its statements (what the generated Python and
C do, without compiling) from states the interpreter reached, with zeros of both signs and
values at the edges the guards admit; whenever the plan commits, the slots, the workspace,
the outputs and the step count must be the interpreter's, bit for bit. A wrong fold (a
sign of zero lost, an interval trusted too far), a dropped or stale store, or a common
subexpression reused where it is not the same value shows up as a difference. The jit and
the C back end run the same plans (tests/test_specialise.py, tests/test_cbackend.py).
"""

from __future__ import annotations

import os

import numpy as np
import pytest
from test_engines import CORNERS

import penps
from penps import ir
from penps.codegen import specialise
from penps.engines.interp import Interpreter, PenpsRuntimeError, _Fault, evaluate
from penps.kernel import IB_HALTED, IB_LAST_STEPS, IB_STEPS, Layout
from penps.runtime import System

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PIDMC = os.path.join(ROOT, "models", "pidmc.penps")


class _Bad(Exception):
    pass


def run_plan(
    system: ir.IRSystem, plan: specialise.SamplePlan, buf: np.ndarray, ibuf: np.ndarray, inputs
) -> tuple[str, list[float]]:
    """One sample by the plan on ``buf``/``ibuf``: "guard" (a guard failed), "bad" (a check
    failed; nothing written), "halted" or "resume" (committed: the sample ended, or the
    general steps would go on); and the outputs of a sample that ended."""
    host = system.host
    assert host is not None
    lay = Layout.of(system)
    n = plan.n_slots
    sched = plan.schedule
    start = buf[:n].copy()
    for i in host.restore:
        start[i] = buf[lay.x0_offset + i]
    for j, i in enumerate(host.inputs):
        start[i] = inputs[j]
    params = buf[lay.param_offset : lay.work_offset].tolist()
    for i, v in sched.params:
        if specialise.bits(params[i]) != specialise.bits(v):
            return "guard", []
    for i, v in sched.exact:
        if specialise.bits(start[i]) != specialise.bits(v):
            return "guard", []
    if any(not abs(start[i]) <= specialise.BOUND for i in sched.bounded):
        return "guard", []
    for kind, i, v in plan.held:
        at = i if kind == "slot" else lay.work_offset + i
        if specialise.bits(buf[at]) != specialise.bits(v):
            return "guard", []
    vals: dict[int, float] = {i: float(start[i]) for i in range(n)}
    flags: dict[int, bool] = {}
    bad = [False]
    outputs: list[float] = []

    def value(e: object) -> float:
        if isinstance(e, ir.Const):
            return e.value
        if isinstance(e, ir.Ref):
            return vals[e.slot]
        if isinstance(e, specialise.Workspace):
            return float(buf[lay.work_offset + e.index])
        if isinstance(e, specialise.Scaled):
            return e.weight * value(e.value)
        if isinstance(e, specialise.Pick):
            return value(e.a) if any(flags[f] for f in e.flags) else value(e.b)
        raise TypeError(e)

    def expr(e: ir.IExpr) -> float:
        # the plan's expressions read its locals through Ref; evaluate them on a list
        size = max(vals) + 1
        xs = [vals.get(i, 0.0) for i in range(size)]
        return evaluate(e, xs, params, False)

    def fail(mask: int | None) -> None:
        if mask is None or flags[mask]:
            bad[0] = True

    def block(stmts) -> str | None:
        for st in stmts:
            if isinstance(st, specialise.Let):
                try:
                    v = expr(st.expr)
                except (ArithmeticError, _Fault):
                    v = float("nan")
                    fail(st.mask)
                if st.final and not np.isfinite(v):
                    fail(st.mask)
                vals[st.var] = v
            elif isinstance(st, specialise.Check):
                if not np.isfinite(value(st.value)):
                    fail(st.mask)
            elif isinstance(st, specialise.Gate):
                low = value(st.reads[0])
                for r in st.reads[1:]:
                    low = value(r) if value(r) < low else low
                flags[st.flag] = value(st.enzyme) > low
            elif isinstance(st, specialise.Nonzero):
                flags[st.flag] = value(st.value) != 0.0
            elif isinstance(st, specialise.Sum):
                total = value(st.base)
                for t in st.terms:
                    total = total + value(t)
                vals[st.var] = total
            elif isinstance(st, specialise.Branch):
                return block(st.then if flags[st.flag] else st.other)
            else:
                assert isinstance(st, specialise.Commit)
                if bad[0]:
                    return "bad"
                got = {i: value(v) for i, v in st.stores}
                work = {p: value(v) for p, v in st.work}
                outs = [value(v) for v in st.outputs]
                for i, v in got.items():
                    buf[i] = v
                for p, v in work.items():
                    buf[lay.work_offset + p] = v
                ibuf[IB_STEPS] += np.uint64(st.steps)
                ibuf[IB_LAST_STEPS] = st.steps
                ibuf[IB_HALTED] = int(st.halted)
                outputs[:] = outs
                return "halted" if st.halted else "resume"
        raise AssertionError("a path of the plan ends without a commit")

    return block(plan.body) or "bad", outputs


def _reference(system: ir.IRSystem, buf, ibuf, inputs, steps: int | None) -> list[float]:
    """The interpreter's sample on copies (``steps``: stop after that many steps, as a plan
    that commits before the halting condition holds); the outputs."""
    host = system.host
    assert host is not None
    interp = Interpreter(system)
    out = np.zeros(len(host.outputs))
    if steps is None:
        interp.sample(buf, ibuf, np.asarray(inputs, dtype=float), out)
        return out.tolist()
    lay = Layout.of(system)
    for s in host.restore:
        buf[s] = buf[lay.x0_offset + s]
    for j, s in enumerate(host.inputs):
        buf[s] = inputs[j]
    ibuf[IB_LAST_STEPS] = 0
    ibuf[IB_HALTED] = 0
    for k in range(steps):
        interp.step(buf, ibuf, 1)
        ibuf[IB_LAST_STEPS] = k + 1
        if host.until is not None:
            assert not interp.halted(buf, int(ibuf[IB_STEPS]))
    return []


def _same_bits(a: np.ndarray, b: np.ndarray, what: str) -> None:
    assert np.array_equal(np.asarray(a).view(np.int64), np.asarray(b).view(np.int64)), what


def check_plan(system: ir.IRSystem, states, rows) -> dict[str, int]:
    """Each (buf, ibuf) of ``states`` with each input row: the plan against the interpreter;
    how often each outcome came."""
    sched = specialise.schedule(system)
    assert sched is not None
    plan = specialise.plan(system, sched)
    seen: dict[str, int] = {}
    for buf0, ibuf0 in states:
        for row in rows:
            buf, ibuf = buf0.copy(), ibuf0.copy()
            outcome, outs_plan = run_plan(system, plan, buf, ibuf, row)
            seen[outcome] = seen.get(outcome, 0) + 1
            if outcome in ("guard", "bad"):
                _same_bits(buf, buf0, "nothing written before the general steps")
                assert (ibuf == ibuf0).all()
                continue
            rbuf, ribuf = buf0.copy(), ibuf0.copy()
            steps = None if outcome == "halted" else int(ibuf[IB_LAST_STEPS])
            try:
                outs = _reference(system, rbuf, ribuf, row, steps)
            except PenpsRuntimeError as e:
                raise AssertionError(f"the plan committed a sample that fails: {e}") from None
            _same_bits(buf, rbuf, f"buf after a sample ({outcome})")
            assert (ibuf == ribuf).all(), (ibuf, ribuf)
            if outcome == "halted":
                _same_bits(np.array(outs_plan), np.array(outs), "outputs")
    return seen


def _pidmc_states(
    system: ir.IRSystem, n: int, seed: int, zeros: bool = True
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Interpreter states after 0..n samples of PIDMC, a few with slots set to -0.0."""
    s = System(system, "interp")
    rng = np.random.default_rng(seed)
    out = [(s.buf.copy(), s.ibuf.copy())]
    names = [sl.name for sl in system.slots]
    for k in range(n):
        s.sample(rng.normal(scale=rng.choice([0.05, 0.7, 3.0]), size=3))
        buf = s.buf.copy()
        if zeros and k % 3 == 1:  # zeros of the other sign where the sample reads data
            for name in ("ac", "sg", "xl_1", "xl_2", "w_3", "x_2"):
                if buf[names.index(name)] == 0.0 or rng.random() < 0.3:
                    buf[names.index(name)] = -0.0
        out.append((buf, s.ibuf.copy()))
    return out


def test_pidmc_plan_is_the_interpreter_bit_for_bit() -> None:
    system = penps.load(PIDMC).ir
    states = _pidmc_states(system, 24, 5)
    rng = np.random.default_rng(7)
    rows = [rng.normal(scale=0.7, size=3) for _ in range(6)]
    rows += [np.array([0.5, -0.0, 0.0]), np.array([-0.0, 0.0, -0.0]), np.array([1.7, -0.0, 2.0])]
    rows += [rng.choice(np.array(CORNERS), size=3) for _ in range(6)]
    rows += [np.array([3.2, 0.1, -0.1]), np.array([0.1, 1e-300, -1e-300])]  # PD / PI zones
    check_plan(system, states, rows)
    # ordinary samples commit: the plan is what runs, not the fallback (the first sample
    # after a reset falls back: buf does not hold yet what every leaf would store)
    ordinary = _pidmc_states(system, 24, 6, zeros=False)
    seen = check_plan(system, ordinary, [rng.normal(scale=0.7, size=3) for _ in range(4)])
    assert seen.get("halted", 0) >= 0.9 * sum(seen.values()), seen


def test_the_plan_folds_the_phases_and_shares_values() -> None:
    # PIDMC's sample: the phase enzymes folded (no gate on them is left), one flag for each
    # data test (the two expert zones, the normalisation's Sum_all), the shared weight
    # update computed once per branch
    system = penps.load(PIDMC).ir
    sched = specialise.schedule(system)
    assert sched is not None
    plan = specialise.plan(system, sched)
    gates: list[specialise.Gate] = []
    lets: list[specialise.Let] = []

    def walk(stmts) -> None:
        for st in stmts:
            if isinstance(st, specialise.Branch):
                walk(st.then)
                walk(st.other)
            elif isinstance(st, specialise.Gate):
                gates.append(st)
            elif isinstance(st, specialise.Let):
                lets.append(st)

    walk(plan.body)
    # every gate left compares with a threshold enzyme (E_c, E_s: 0), none with a phase enzyme
    assert gates and all(g.enzyme == ir.Const(0.0) for g in gates)
    assert len([st for st in plan.body if isinstance(st, specialise.Gate)]) == 2  # the zones
    # max(w_1 + zeta1*K*xl_2*ac, w_floor) is written three times in the model, once here
    # per branch: no Let holds it inside another expression
    maxes = [st for st in lets if isinstance(st.expr, ir.Fn) and st.expr.func == "max"]
    assert maxes
    for st in lets:
        for sub in _all_subterms(st.expr):
            assert not (isinstance(sub, ir.Fn) and sub.func == "max" and sub is not st.expr)


def _all_subterms(e: ir.IExpr) -> list[ir.IExpr]:
    out = [e]
    for s in specialise._subterms(e):
        out += _all_subterms(s)
    return out


@pytest.mark.parametrize("change", ["zero sign", "param"])
def test_a_guard_that_fails_writes_nothing(change: str) -> None:
    system = penps.load(PIDMC).ir
    sched = specialise.schedule(system)
    assert sched is not None
    plan = specialise.plan(system, sched)
    s = System(system, "interp")
    s.sample(np.array([0.2, 0.1, 0.0]))
    buf, ibuf = s.buf.copy(), s.ibuf.copy()
    lay = Layout.of(system)
    if change == "zero sign":  # an exact slot assumed +0.0 holds -0.0: bits differ
        i = next(i for i, v in sched.exact if v == 0.0 and i not in system.host.restore)  # type: ignore[union-attr]
        buf[i] = -0.0
    else:
        buf[lay.param_offset + sched.params[0][0]] *= 2.0
    before = buf.copy()
    assert run_plan(system, plan, buf, ibuf, np.array([0.2, 0.1, 0.0]))[0] == "guard"
    _same_bits(buf, before, "a failed guard writes nothing")


def test_what_buf_must_hold_is_checked_before_the_sample() -> None:
    # the plan stores no value that every leaf would store alike (E_D's 0, the phase
    # programs' workspace values): a guard checks that buf holds them; change one between
    # samples and the jit's sample must still be the interpreter's (the general steps run
    # it). tests/test_cbackend.py does the same for the C back end's slots.
    system = penps.load(PIDMC).ir
    sched = specialise.schedule(system)
    assert sched is not None
    plan = specialise.plan(system, sched)
    assert {kind for kind, _, _ in plan.held} == {"slot", "work"}, plan.held
    lay = Layout.of(system)
    rows = np.random.default_rng(4).normal(scale=0.7, size=(8, 3))
    for kind, i, v in plan.held:
        at = i if kind == "slot" else lay.work_offset + i
        ref = System(system, "interp")
        for row in rows[:3]:
            ref.sample(row)
        ref.buf[at] = 5.0 if v != 5.0 else 6.0
        jit = System(system, "jit")
        jit.buf[:] = ref.buf
        jit.ibuf[:] = ref.ibuf
        for row in rows[3:]:
            _same_bits(jit.sample(row), ref.sample(row), "outputs")
            _same_bits(jit.buf, ref.buf, f"buf after changing {kind} {i}")
