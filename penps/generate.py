"""Generated models in the shape of the field's large ENPS systems, for benchmarks and tests.

:func:`tree_model` writes the source of a tree of membranes (``per_membrane`` programs each,
by default 40), where most membranes are enzymatic (gated and plain programs) and every
``random_every``-th is a plain random membrane. Each program reads two variables of its
membrane and shares its value between its own membrane, its parent and one of its
children, so values move through the whole tree. The productions are contractions plus a
small constant (values stay bounded over any number of steps), and some programs apply a
function, so the engines' function tables are exercised too. The text is deterministic for
given arguments.
"""

from __future__ import annotations

VARS_PER_MEMBRANE = 8

# A variable is read by about 2 * per_membrane / VARS_PER_MEMBRANE programs of an
# enzymatic membrane, each of which gets its whole value: the weights keep the sum of
# what they produce from it below half of it, so no value grows without bound.
_SHAPES = (
    "0.05*{a} + 0.025*{b} + 0.125",
    "0.03*{a} - 0.02*{b} + 1",
    "0.5*sin({a}) + 0.025*{b}",
    "min({a}, {b}) * 0.05 + 0.1",
    "0.04*{a} + 0.01*abs({b}) - 0.05",
)


def tree_model(
    programs: int,
    per_membrane: int = 40,
    branching: int = 4,
    random_every: int = 5,
    name: str = "Tree",
) -> str:
    """The source of a model with ``programs`` programs in ``ceil(programs / per_membrane)``
    membranes, a tree where membrane i's parent is ``(i - 1) // branching``."""
    if programs < 1 or per_membrane < 1 or branching < 1:
        raise ValueError("programs, per_membrane and branching must be >= 1")
    n_mem = -(-programs // per_membrane)
    children: list[list[int]] = [[] for _ in range(n_mem)]
    for i in range(1, n_mem):
        children[(i - 1) // branching].append(i)
    out: list[str] = [
        f"# {programs} programs in {n_mem} membranes (penps.generate.tree_model)",
        f"system {name} {{",
        "    param gain = 0.5;",
    ]
    left = programs

    def var(m: int, k: int) -> str:
        return f"x{m}_{k % VARS_PER_MEMBRANE}"

    def membrane(m: int, depth: int) -> None:
        nonlocal left
        ind = "    " * depth
        enzymatic = random_every <= 0 or m % random_every != random_every - 1
        out.append(f"{ind}membrane m{m}{'' if enzymatic else ' random'} {{")
        names = ", ".join(f"{var(m, k)} = {(m + k) % 7 * 0.5}" for k in range(VARS_PER_MEMBRANE))
        out.append(f"{ind}    var {names};")
        if enzymatic:
            out.append(f"{ind}    enzyme e{m}_0 = 1.5, e{m}_1 = 100;")
        count = min(per_membrane, left)
        left -= count
        parent = (m - 1) // branching if m > 0 else None
        for j in range(count):
            a, b = var(m, j), var(m, j + 3)
            prod = _SHAPES[(m + j) % len(_SHAPES)].format(a=a, b=b)
            if j % 9 == 4:
                prod = f"gain*({prod})"
            terms = [f"2|{var(m, j + 1)}"]
            if parent is not None:
                terms.append(f"1|{var(parent, j + m)}")
            if children[m]:
                terms.append(f"1|{var(children[m][j % len(children[m])], j)}")
            gate = f" [e{m}_{j % 2} ->] " if enzymatic and j % 3 != 2 else " -> "
            out.append(f"{ind}    {prod}{gate}{' + '.join(terms)};")
        for c in children[m]:
            membrane(c, depth + 1)
        out.append(f"{ind}}}")

    # an explicit stack would avoid deep recursion, but the tree's depth is log_b(n_mem)
    membrane(0, 1)
    out.append("}")
    return "\n".join(out) + "\n"
