"""Mutation testing: plant one small bug at a time and see whether the tests notice.

    python tests/mutate.py penps/frontend/check.py [--tests tests/test_check.py ...] [--max 60]
        [--lines A-B] [--at LINE:COL,...] [--tests-rev REV] [--json OUT]

For each mutant (one operator changed at one place, see OPERATORS) the repository is
copied to a temporary folder, the module is rewritten there, and the chosen tests run
against the copy (``python -m pytest -x`` with the copy first on the path). A mutant is
*killed* if the tests fail, *survives* if they pass, and is *timed out* (counted as
killed, and listed) if they take over ``--timeout`` seconds. The unmutated copy must pass
first. The score is killed / run; survivors are printed with their place so that each can
be judged: a missing test, or a change that cannot be observed (an equivalent mutant).

Mutants are sampled reproducibly (``--seed``) when there are more than ``--max``. This is a
benchmark-like command, CPU-heavy (one test run per mutant), and is not part of the suite.
Each run gets a fresh PENPS_CACHE (generated kernels of mutated code generators must not
mix with real ones) and a fixed PENPS_TEST_SEED, so two runs see the same tests.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import random
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

# The operators: comparisons one step off, arithmetic swapped, logic swapped or dropped,
# a constant moved, a unary minus dropped, one side of a set/bit union dropped.
COMPARE_SWAP: dict[type[ast.cmpop], type[ast.cmpop]] = {
    ast.Lt: ast.LtE,
    ast.LtE: ast.Lt,
    ast.Gt: ast.GtE,
    ast.GtE: ast.Gt,
    ast.Eq: ast.NotEq,
    ast.NotEq: ast.Eq,
    ast.In: ast.NotIn,
    ast.NotIn: ast.In,
    ast.Is: ast.IsNot,
    ast.IsNot: ast.Is,
}
ARITH_SWAP: dict[type[ast.operator], type[ast.operator]] = {
    ast.Add: ast.Sub,
    ast.Sub: ast.Add,
    ast.Mult: ast.Div,
    ast.Div: ast.Mult,
}
OPERATORS = ("compare", "arith", "bool", "not", "const", "neg", "union")


@dataclass(frozen=True)
class Mutant:
    line: int
    col: int
    operator: str
    description: str
    index: int  # which candidate node (in walk order) of this operator


def _text(node: ast.AST) -> str:
    return ast.unparse(node).replace("\n", " ")[:60]


def _candidates(tree: ast.AST) -> list[tuple[ast.AST, str, str]]:
    """(node, operator, description) for every place an operator applies, in walk order."""
    out: list[tuple[ast.AST, str, str]] = []
    docstrings = {
        id(n.body[0].value)
        for n in ast.walk(tree)
        if isinstance(n, ast.Module | ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef)
        and n.body
        and isinstance(n.body[0], ast.Expr)
        and isinstance(n.body[0].value, ast.Constant)
    }
    # annotations are never evaluated (``from __future__ import annotations``): leave them
    annotations = {
        id(sub) for n in ast.walk(tree) for ann in _annotations_of(n) for sub in ast.walk(ann)
    }
    for node in ast.walk(tree):
        if id(node) in annotations:
            continue
        if isinstance(node, ast.Compare):
            for i, op in enumerate(node.ops):
                if type(op) in COMPARE_SWAP:
                    new = COMPARE_SWAP[type(op)].__name__
                    out.append((node, f"compare:{i}", f"{type(op).__name__} -> {new}"))
        elif isinstance(node, ast.BinOp) and type(node.op) in ARITH_SWAP:
            new = ARITH_SWAP[type(node.op)].__name__
            out.append((node, "arith", f"{type(node.op).__name__} -> {new}"))
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.BitOr):
            out.append((node, "union:left", "a | b -> a"))
            out.append((node, "union:right", "a | b -> b"))
        elif isinstance(node, ast.BoolOp):
            new = "or" if isinstance(node.op, ast.And) else "and"
            out.append((node, "bool", f"{type(node.op).__name__.lower()} -> {new}"))
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            out.append((node, "not", "not x -> x"))
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
            out.append((node, "neg", "-x -> x"))
        elif (
            isinstance(node, ast.Constant)
            and type(node.value) in (int, float)
            and id(node) not in docstrings
        ):
            out.append((node, "const", f"{node.value!r} -> {_moved(node.value)!r}"))
    return out


def _annotations_of(n: ast.AST) -> list[ast.expr]:
    if isinstance(n, ast.arg | ast.AnnAssign) and n.annotation is not None:
        return [n.annotation]
    if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef) and n.returns is not None:
        return [n.returns]
    return []


def _moved(v: float) -> float:
    if v == 0:
        return 1
    if v == 1:
        return 0
    return v + 1


def enumerate_mutants(source: str, operators: tuple[str, ...]) -> list[Mutant]:
    tree = ast.parse(source)
    mutants = []
    for k, (node, op, desc) in enumerate(_candidates(tree)):
        if op.split(":")[0] not in operators:
            continue
        what = _text(node)
        mutants.append(Mutant(node.lineno, node.col_offset + 1, op, f"{desc}: `{what}`", k))
    return mutants


class _Apply(ast.NodeTransformer):
    def __init__(self, target: ast.AST, operator: str):
        self.target = target
        self.operator = operator

    def generic_visit(self, node: ast.AST) -> ast.AST:
        node = super().generic_visit(node)
        if node is not self.target:
            return node
        op, _, arg = self.operator.partition(":")
        if op == "compare":
            assert isinstance(node, ast.Compare)
            i = int(arg)
            node.ops[i] = COMPARE_SWAP[type(node.ops[i])]()
        elif op == "arith":
            assert isinstance(node, ast.BinOp)
            node.op = ARITH_SWAP[type(node.op)]()
        elif op == "union":
            assert isinstance(node, ast.BinOp)
            return node.left if arg == "left" else node.right
        elif op == "bool":
            assert isinstance(node, ast.BoolOp)
            node.op = ast.Or() if isinstance(node.op, ast.And) else ast.And()
        elif op in ("not", "neg"):
            assert isinstance(node, ast.UnaryOp)
            return node.operand
        elif op == "const":
            assert isinstance(node, ast.Constant)
            node.value = _moved(node.value)
        return node


def mutate(source: str, m: Mutant) -> str:
    tree = ast.parse(source)
    node, op, _ = _candidates(tree)[m.index]
    assert op == m.operator
    return ast.unparse(ast.fix_missing_locations(_Apply(node, op).visit(tree))) + "\n"


def _copy_tree(dest: Path) -> None:
    files = subprocess.run(
        ["git", "-C", str(ROOT), "ls-files", "-co", "--exclude-standard"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    for f in files:
        src = ROOT / f
        if src.is_file():
            (dest / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / f)


def _link_packages(copy: Path) -> None:
    """Make the copy's packages importable under their installed names (pyproject's
    package-dir, e.g. penps_sim = "sim"), so that they, not the installed ones, are used."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10: no package-dir mapping to follow
        return
    config = tomllib.loads((copy / "pyproject.toml").read_text())
    dirs = config.get("tool", {}).get("setuptools", {}).get("package-dir", {})
    for name, folder in dirs.items():
        if name and not (copy / name).exists():
            (copy / name).symlink_to(copy / folder, target_is_directory=True)


def _replace_tests(copy: Path, rev: str) -> None:
    shutil.rmtree(copy / "tests")
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "tests"], capture_output=True, check=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(copy)], input=archive, check=True)


def run_tests(copy: Path, tests: list[str], timeout: float, env: dict[str, str]) -> tuple[str, str]:
    """('pass', 'fail' or 'timeout', the last lines of pytest's output) in the copy."""
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests]
    try:
        out = subprocess.run(
            cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return "timeout", ""
    tail = "\n".join((out.stdout + out.stderr).strip().splitlines()[-15:])
    return ("pass" if out.returncode == 0 else "fail"), tail


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("module", help="the module to mutate, e.g. penps/frontend/check.py")
    ap.add_argument("--tests", nargs="+", required=True, help="test files or node ids to run")
    ap.add_argument("--operators", default=",".join(OPERATORS), help="comma-separated subset")
    ap.add_argument("--max", type=int, default=60, help="mutants to run (sampled, default 60)")
    ap.add_argument("--seed", type=int, default=1, help="sampling seed (default 1)")
    ap.add_argument("--lines", help="only mutants on lines A-B of the module")
    ap.add_argument(
        "--at",
        help="only mutants at these places, LINE:COL[,LINE:COL...] (as printed: to rerun "
        "the survivors of a run against new tests)",
    )
    ap.add_argument("--timeout", type=float, default=0.0, help="per mutant (default 4x baseline)")
    ap.add_argument("--json", type=Path, help="also write the results here")
    ap.add_argument(
        "--tests-rev",
        help="take tests/ from this git revision instead (to score an older test suite "
        "against the same mutants)",
    )
    args = ap.parse_args(argv)

    operators = tuple(args.operators.split(","))
    unknown = set(operators) - set(OPERATORS)
    if unknown:
        ap.error(f"unknown operators {sorted(unknown)} (choose from {', '.join(OPERATORS)})")
    source = (ROOT / args.module).read_text()
    mutants = enumerate_mutants(source, operators)
    if args.lines:
        lo, hi = (int(x) for x in args.lines.split("-"))
        mutants = [m for m in mutants if lo <= m.line <= hi]
    if args.at:
        places = set()
        for place in args.at.split(","):
            line, _, col = place.partition(":")
            if not (line.isdigit() and col.isdigit()):
                ap.error(f"--at: {place!r} is not LINE:COL")
            places.add((int(line), int(col)))
        mutants = [m for m in mutants if (m.line, m.col) in places]
    total = len(mutants)
    if total > args.max:
        mutants = sorted(random.Random(args.seed).sample(mutants, args.max), key=lambda m: m.index)

    with tempfile.TemporaryDirectory(prefix="penps-mutate-") as tmp:
        copy = Path(tmp) / "repo"
        _copy_tree(copy)
        _link_packages(copy)
        if args.tests_rev:
            _replace_tests(copy, args.tests_rev)
        env = dict(os.environ, PYTHONPATH=str(copy), PENPS_TEST_SEED="1")
        env["PENPS_CACHE"] = str(Path(tmp) / "cache")
        t0 = time.perf_counter()
        verdict, tail = run_tests(copy, args.tests, 3600.0, env)
        if verdict != "pass":
            print(f"the tests fail on the unmutated code:\n{tail}", file=sys.stderr)
            return 2
        base = time.perf_counter() - t0
        timeout = args.timeout or max(30.0, 4.0 * base)
        print(
            f"{args.module}: {len(mutants)} of {total} mutants ({', '.join(operators)}); "
            f"tests {' '.join(args.tests)}{' at ' + args.tests_rev if args.tests_rev else ''} "
            f"take {base:.1f} s unmutated",
            flush=True,
        )
        results = []
        target = copy / args.module
        for k, m in enumerate(mutants, 1):
            target.write_text(mutate(source, m))
            # numba's cache of a function is keyed on its own file only, not on what it
            # inlines from other modules: drop every cache so the mutant is compiled in
            for cached in [*copy.rglob("__pycache__"), Path(env["PENPS_CACHE"]) / "numba"]:
                shutil.rmtree(cached, ignore_errors=True)
            verdict, _ = run_tests(copy, args.tests, timeout, env)
            results.append((m, verdict))
            mark = {"fail": "killed", "pass": "SURVIVED", "timeout": "timeout"}[verdict]
            print(f"[{k}/{len(mutants)}] {mark:8} {args.module}:{m.line}:{m.col} {m.description}",
                  flush=True)  # fmt: skip
        target.write_text(source)

    killed = sum(v != "pass" for _, v in results)
    print(f"score {args.module}: {killed}/{len(results)} killed "
          f"({100.0 * killed / max(1, len(results)):.0f}%)")  # fmt: skip
    survivors = [m for m, v in results if v == "pass"]
    for m in survivors:
        print(f"  survivor {args.module}:{m.line}:{m.col} [{m.operator}] {m.description}")
    if args.json:
        doc = {
            "module": args.module,
            "tests": args.tests,
            "operators": operators,
            "candidates": total,
            "run": len(results),
            "killed": killed,
            "results": [{**m.__dict__, "verdict": v} for m, v in results],
        }
        args.json.write_text(json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
