"""The ``--emit`` targets of ``penps compile`` by name.

Adding a target is one module with a :class:`penps.codegen.target.Target` in it and one
line in :data:`TARGETS`'s list (or ``TARGETS.register(name, target)``); ``penps compile
--emit`` then offers it.
"""

from __future__ import annotations

from ..registry import Registry
from .target import Target

__all__ = ["TARGETS"]

#: The targets, in the order ``--emit`` lists them: name -> "module:attribute" of its
#: :class:`Target`, imported on first use.
TARGETS: Registry[Target] = Registry(
    "--emit target",
    {
        "ast": "penps.codegen.text:AST",
        "ir": "penps.codegen.text:IR",
        "python": "penps.codegen.python:TARGET",
        "c": "penps.codegen.c:TARGET",
        "verilog": "penps.codegen.verilog:TARGET",
        "expanded": "penps.codegen.text:EXPANDED",
    },
)
