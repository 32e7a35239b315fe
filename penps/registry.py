"""A registry: things by name, those that come with penps imported on first use.

The engines (:mod:`penps.engines.registry`) and the ``--emit`` targets
(:mod:`penps.codegen.registry`) are each one :class:`Registry`.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Generic, TypeVar

T = TypeVar("T")

__all__ = ["Registry"]


class Registry(Generic[T]):
    """Things of one kind by name: ``builtin`` maps a name to the "module:attribute" where
    the thing is (imported when it is first asked for, so that naming them imports none);
    :meth:`register` adds others. ``what`` names the kind in messages."""

    def __init__(self, what: str, builtin: Mapping[str, str]):
        self.what = what
        self.builtin = dict(builtin)
        self._added: dict[str, T] = {}

    def register(self, name: str, thing: T) -> None:
        """Add ``thing`` as ``name`` (or replace what has that name)."""
        self._added[name] = thing

    def unregister(self, name: str) -> None:
        """Remove what :meth:`register` added as ``name``."""
        del self._added[name]

    def names(self) -> tuple[str, ...]:
        """Every name, those that come with penps first."""
        return (*self.builtin, *(n for n in self._added if n not in self.builtin))

    def get(self, name: str) -> T:
        """What is called ``name`` (ValueError naming the choices if nothing is)."""
        found = self._added.get(name)
        if found is not None:
            return found
        ref = self.builtin.get(name)
        if ref is None:
            raise ValueError(
                f"unknown {self.what} {name!r} (choose from {', '.join(self.names())})"
            )
        module, _, attribute = ref.partition(":")
        thing: T = getattr(importlib.import_module(module), attribute)
        return thing
