"""Declared manifest schemas of the built-in stages, one module per stage."""
