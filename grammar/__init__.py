"""The penps grammar, shipped as package data (``penps.lark``)."""
