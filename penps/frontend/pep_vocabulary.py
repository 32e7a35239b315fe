"""PeP's vocabulary: its statement keywords and its functions, as its tokenizer reads them.

Shared by the reader (:mod:`penps.frontend.pep`) and the writer
(:func:`penps.frontend.printer.to_pep`), which refuses names PeP would read otherwise.
"""

from __future__ import annotations

__all__ = ["PEP_FUNCTIONS", "PEP_KEYWORDS", "function_prefix"]

#: Words that PeP reads as statement keywords; a name spelled like one cannot be written
#: everywhere a name goes, so :func:`penps.frontend.printer.to_pep` refuses them.
PEP_KEYWORDS = frozenset({"H", "structure", "var", "E", "var0", "E0", "pr"})

#: PeP's functions, as its tokenizer knows them (a subset of :data:`penps.functions.FUNCTIONS`),
#: with the number of arguments each takes.
PEP_FUNCTIONS = {
    **dict.fromkeys(
        "sin cos tan cot asin acos atan acot sind cosd tand cotd asind acosd atand acotd "
        "sqrt abs log log10 log2".split(),
        1,
    ),
    **dict.fromkeys(["atan2", "atan2d", "min", "max"], 2),
}


def function_prefix(name: str) -> str | None:
    """The function name that ``name`` is or starts with, as PeP's tokenizer sees it.

    PeP matches function names before identifiers, so ``cost`` reads as ``cos`` then ``t``.
    Returns the longest such function name, or None for a name PeP reads whole.
    """
    best: str | None = None
    for f in PEP_FUNCTIONS:
        if name.startswith(f) and (best is None or len(f) > len(best)):
            best = f
    return best
