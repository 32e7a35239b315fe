"""`penps graph`: the DOT drawing of the membrane tree."""

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from penps import ast
from penps.frontend.graph import expr_text, to_dot
from penps.frontend.syntax import parse, parse_file

EXAMPLES = Path(__file__).resolve().parent.parent / "models" / "examples"


def test_pavel_buiu_graph_has_clusters_nodes_and_edges():
    system, _ = parse_file(EXAMPLES / "pavel_buiu.penps")
    dot = to_dot(system)
    for m in ("m1", "m2", "m3"):
        assert f'subgraph "cluster_{m}"' in dot
    # m2 nests inside m1: its cluster opens before m1's closes
    assert dot.index('"cluster_m2"') > dot.index('"cluster_m1"')
    assert '"v:e_1_1" [shape=diamond' in dot
    assert '"v:x_1_1" [shape=ellipse' in dot
    # program 1 of m1 reads x_1_1 and x_2_1, is gated by e_1_1 and sends 1|x_1_2
    assert '"v:x_1_1" -> "p:1";' in dot
    assert '"v:x_2_1" -> "p:1";' in dot
    assert '"v:e_1_1" -> "p:1" [style=dashed' in dot
    assert '"p:1" -> "v:x_1_2" [label="1"];' in dot
    # the parameter k is not drawn as a variable read
    assert '"v:k"' not in dot


# names that are DOT keywords (DOT's keywords are case-insensitive) or look like the
# drawing's own node and cluster ids; penps names are identifiers, so these are the ones
# that could change a drawing's meaning if they were written unquoted
HOSTILE = ["graph", "digraph", "subgraph", "node", "edge", "strict", "Node", "cluster_v", "p_1"]


def _hostile_model(names: list[str]) -> str:
    a, b, c, d, e, f, g, h, i = names
    return f"""system {a} {{
        membrane {b} {{
            var {c} = 1, {d} = 2; enzyme {e} = 3;
            {c} + {d} [{e} ->] 1|{f} + 2|{c};
            membrane {g} random {{ var {f} = 0, {h} = 1; {h} - {f} -> 1|{h}; }}
            membrane {i} {{ var w = 0; }}
        }}
    }}"""


def _unquoted(dot: str) -> str:
    """The DOT text with every double-quoted string replaced by a placeholder."""
    return re.sub(r'"(?:[^"\\]|\\.)*"', "Q", dot)


def test_hostile_names_stay_inside_quotes():
    benign = [f"n{k}" for k in range(len(HOSTILE))]
    dot = to_dot(parse(_hostile_model(HOSTILE), "s.penps"))
    plain = to_dot(parse(_hostile_model(benign), "s.penps"))
    # renaming changes only what is inside quotes: the DOT structure is the same
    assert _unquoted(dot) == _unquoted(plain)
    for n in HOSTILE:
        assert f'"v:{n}"' in dot or f'"cluster_{n}"' in dot or f'"{n}"' in dot, n
    if shutil.which("dot"):
        out = subprocess.run(["dot", "-Tsvg"], input=dot, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        for n in ("digraph", "cluster_v", "strict", "p_1"):
            assert f">{n}<" in out.stdout  # drawn as a label


def _shape(e):
    """An expression tree without its spans, for comparing parses."""
    if isinstance(e, ast.Num):
        return e.value
    if isinstance(e, ast.Name):
        return e.name
    if isinstance(e, ast.Unary):
        return (e.op, _shape(e.operand))
    if isinstance(e, ast.Binary):
        return (e.op, _shape(e.left), _shape(e.right))
    return (e.func, tuple(_shape(a) for a in e.args))


@pytest.mark.parametrize(
    "expr",
    ["(a - b) - (a - b) * -a ^ 2 ^ b + min(a, b)", "(2 ^ a) ^ b", "-(a + b) / (a * b)", "a < b"],
)
def test_expr_text_reparses_to_the_same_tree(expr):
    def prog(text):
        src = f"system S {{ membrane m {{ var a = 1, b = 2; {text} -> 1|a; }} }}"
        return parse(src, "s.penps").skin.programs[0].production

    first = prog(expr)
    assert _shape(prog(expr_text(first))) == _shape(first)


@pytest.mark.skipif(shutil.which("dot") is None, reason="graphviz not installed")
def test_graphviz_accepts_every_example(tmp_path):
    for path in sorted(EXAMPLES.parent.rglob("*.penps")):
        system, _ = parse_file(path)
        out = subprocess.run(
            ["dot", "-Tsvg"], input=to_dot(system), capture_output=True, text=True, check=False
        )
        assert out.returncode == 0, (path, out.stderr)
        assert "<svg" in out.stdout
