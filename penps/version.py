"""The package's version (a leaf, so that every module can name it)."""

__version__ = "0.1.0"
