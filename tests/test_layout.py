"""The shape of the package: one error base, the import graph, the size of functions."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from penps.cli.common import _Fail
from penps.diagnostics import CompileError, PenpsError, UsageError
from penps.engines.interp import PenpsRuntimeError
from penps.engines.jit import CompileFailed
from penps.functions import DomainError
from penps.runtime import EngineRefused


@pytest.mark.parametrize(
    ("error", "also", "code"),
    [
        (UsageError, ValueError, 2),
        (EngineRefused, ValueError, 2),
        (_Fail, Exception, 2),
        (CompileError, Exception, 1),
        (PenpsRuntimeError, ArithmeticError, 1),
        (DomainError, ArithmeticError, 1),
        (CompileFailed, RuntimeError, 1),
    ],
)
def test_every_error_is_a_penps_error_and_keeps_its_other_base(
    error: type[Exception], also: type[Exception], code: int
) -> None:
    assert issubclass(error, PenpsError) and issubclass(error, also)
    assert error.exit_code == code  # type: ignore[attr-defined]


def test_the_cli_gives_a_penps_error_one_line_and_its_exit_code(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from penps import cli
    from penps.cli import check

    def fails(_args: object) -> int:
        raise CompileFailed("numba could not compile it")

    monkeypatch.setattr(check, "cmd_check", fails)
    assert cli.main(["check", "x.penps"]) == 1
    assert capsys.readouterr().err == "penps: error: numba could not compile it\n"


# ---------------------------------------------------------------- the import graph

PACKAGE = Path(__file__).resolve().parent.parent / "penps"


def _modules() -> dict[str, Path]:
    """Every module of penps by its dotted name (a package by its own name)."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _run_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node of ``tree`` but those under ``if TYPE_CHECKING:`` (never run)."""
    out: list[ast.AST] = []
    todo = [tree]
    while todo:
        node = todo.pop()
        out.append(node)
        if isinstance(node, ast.If) and ast.unparse(node.test).endswith("TYPE_CHECKING"):
            todo.extend(node.orelse)
        else:
            todo.extend(ast.iter_child_nodes(node))
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The modules of penps that ``name`` imports anywhere in its source that runs (at the
    top and in functions; not under TYPE_CHECKING): ``from X import Y`` counts as X.Y where
    that is a module, else as X."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in _run_nodes(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1])
                base = f"{base}.{node.module}" if node.module else base
            else:
                base = node.module or ""
            for a in node.names:
                out.add(f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base)
    return {m for m in out if m in modules and m != name}


def import_graph() -> dict[str, set[str]]:
    """Who imports whom; a registry imports each of its modules by name."""
    from penps.codegen.registry import TARGETS
    from penps.engines.registry import ENGINES

    modules = _modules()
    graph = {name: _imports(name, path, modules) for name, path in modules.items()}
    for owner, registry in (
        ("penps.engines.registry", ENGINES),
        ("penps.codegen.registry", TARGETS),
    ):
        graph[owner] |= {ref.partition(":")[0] for ref in registry.builtin.values()}
    return graph


def _a_cycle(graph: dict[str, set[str]]) -> list[str]:
    """A cycle of ``graph`` as a path (first node repeated at the end), or []."""
    state: dict[str, int] = {}  # 1 on the path, 2 done
    path: list[str] = []

    def visit(v: str) -> list[str]:
        state[v] = 1
        path.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                return [*path[path.index(w) :], w]
            if w not in state:
                found = visit(w)
                if found:
                    return found
        path.pop()
        state[v] = 2
        return []

    for v in sorted(graph):
        if v not in state:
            found = visit(v)
            if found:
                return found
    return []


def test_the_import_graph_sees_imports_inside_functions() -> None:
    graph = import_graph()
    assert "penps.engines.tape_kernels" in graph["penps.engines.tape"]  # in kernels()
    assert "penps.frontend.syntax" in graph["penps.frontend.source"]  # in parse()
    assert "penps.lsp.server" not in graph["penps.lsp.features"]  # under TYPE_CHECKING
    assert _a_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _a_cycle({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles() -> None:
    assert _a_cycle(import_graph()) == []


def test_only_the_package_and_the_cli_import_the_facade() -> None:
    importers = {m for m, imports in import_graph().items() if "penps.pipeline" in imports}
    assert importers, "the graph finds no import of penps.pipeline at all"
    assert {m for m in importers if m != "penps" and not m.startswith("penps.cli")} == set()


# ---------------------------------------------------------------- adding a derivation mode

ROOT = PACKAGE.parent
MODE_SPELLINGS = {
    "sequential": re.compile(r"SEQUENTIAL|sequential"),
    "one-parallel": re.compile(r"ONE_PARALLEL|one[-_]parallel"),
}


def _checklist() -> list[tuple[str, str, tuple[str, ...]]]:
    """The ``file:symbol`` entries of docs/semantics.md's "Adding a derivation mode", each
    with the modes it must handle (a parser's place for a mode word: those spelled so)."""
    text = (ROOT / "docs" / "semantics.md").read_text(encoding="utf-8")
    section = text.split("## Adding a derivation mode", 1)[1].split("\n## ", 1)[0]
    out = []
    for path, symbol, note in re.findall(r"^- `([^`:]+):([^`]+)`(.*)$", section, re.M):
        if "(a terminal word)" in note:
            modes: tuple[str, ...] = ("one-parallel",)
        elif "(a NAME word)" in note:
            modes = ("sequential",)
        else:
            modes = tuple(MODE_SPELLINGS)
        out.append((path, symbol, modes))
    return out


def _source_of(path: str, symbol: str) -> str:
    """The source of ``symbol`` (``Class.method``, a function, an assignment; in a grammar
    a rule or terminal with the comments above it) in the file ``path``."""
    text = (ROOT / path).read_text(encoding="utf-8")
    if path.endswith(".lark"):
        lines = text.splitlines()
        at = next(i for i, s in enumerate(lines) if re.match(rf"{symbol}(\.\d+)?\s*:", s))
        start = at
        while start > 0 and lines[start - 1].lstrip().startswith("//"):
            start -= 1
        return "\n".join(lines[start : at + 1])
    scope: list[ast.stmt] = ast.parse(text).body
    node: ast.stmt | None = None
    for part in symbol.split("."):
        node = next(
            n
            for n in scope
            if (isinstance(n, ast.FunctionDef | ast.ClassDef) and n.name == part)
            or (isinstance(n, ast.Assign) and any(getattr(t, "id", "") == part for t in n.targets))
            or (isinstance(n, ast.AnnAssign) and getattr(n.target, "id", "") == part)
        )
        scope = node.body if isinstance(node, ast.ClassDef) else []
    assert node is not None
    return ast.get_source_segment(text, node) or ""


def test_the_checklist_for_a_new_derivation_mode_names_every_mode_switch() -> None:
    entries = _checklist()
    assert len(entries) >= 15, entries
    for path, symbol, modes in entries:
        try:
            source = _source_of(path, symbol)
        except StopIteration:
            raise AssertionError(f"docs/semantics.md: {path}:{symbol} does not exist") from None
        for mode in modes:
            assert MODE_SPELLINGS[mode].search(source), f"{path}:{symbol} does not handle {mode}"


def test_the_checklist_test_finds_a_place_that_does_not_handle_a_mode() -> None:
    assert not MODE_SPELLINGS["one-parallel"].search(_source_of("penps/ir.py", "ENZYMATIC"))
    with pytest.raises(StopIteration):
        _source_of("penps/frontend/lower.py", "no_such_function")


# ---------------------------------------------------------------- the size of functions

LONG = 120  # lines
MOST_LONG = 2


def long_functions() -> list[tuple[int, str]]:
    """Every function of penps longer than :data:`LONG` lines, longest first."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = (node.end_lineno or node.lineno) - node.lineno + 1
                if lines > LONG:
                    out.append((lines, f"{path.relative_to(PACKAGE.parent)}:{node.name}"))
    return sorted(out, reverse=True)


def test_at_most_two_functions_are_over_120_lines() -> None:
    assert len(long_functions()) <= MOST_LONG, long_functions()


def test_the_readme_layout_names_every_module() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    layout = readme.split("## Layout", 1)[1].split("```")[1]
    missing = [
        str(path.relative_to(ROOT))
        for path in sorted(PACKAGE.rglob("*.py"))
        if path.stem not in ("__init__", "__main__") and not re.search(rf"\b{path.stem}\b", layout)
    ]
    assert missing == []
    assert "penps_sim" in layout  # sim/ installs as penps_sim
