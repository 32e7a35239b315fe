"""Figures (headless matplotlib)."""
