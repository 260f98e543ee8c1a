"""Symbolic derivation of the five-bar robot's model (sympy only).

Nothing here is imported at run time: ``python -m derive`` (``make derive``)
turns the expressions of this package into the CasADi code of ``generated/``.
"""
