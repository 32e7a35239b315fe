"""penps: a language and compiler for Enzymatic Numerical P systems."""

__version__ = "0.1.0"
